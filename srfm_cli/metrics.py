"""Summary numbers of one run and its physics audit (DESIGN 9)."""

from __future__ import annotations

import numpy as np

ERROR_CHANNELS = ("e_xb", "e_yb", "e_theta0", "e_xe", "e_ye", "e_xe_actual", "e_ye_actual", "u1_tip", "u2_tip")
SHIFT_CHANNELS = ("s_xb", "s_yb", "s_theta0", "s_xe", "s_ye")  # the reference shift of the fast part
INPUTS = ("Fx", "Fy", "tau_b", "tau_1", "tau_2")


def tail_mask(t: np.ndarray, t_from: float, tail: float) -> np.ndarray:
    """The samples of the tail window: the last ``tail`` seconds of the record after the
    blackout (t >= t_from), i.e. t >= max(t_from, t_last - tail). When the post-blackout record
    is shorter than ``tail``, the window is all of it (never a pre-impact sample)."""
    if not len(t):
        return np.zeros(0, dtype=bool)
    return (t >= t_from - 1e-12) & (t >= t[-1] - tail - 1e-12)


def channel_metrics(t: np.ndarray, columns: dict[str, np.ndarray], t_from: float, tail: float) -> dict[str, float]:
    """Summary of one run after the blackout (t >= t_from):

    - ``<ch>_max``, ``_rms``, ``_median`` of |x| and ``_final`` x for every error channel;
    - ``<ch>_tail_max``, ``_tail_rms`` over the tail window of :func:`tail_mask` (the settled
      behaviour);
    - ``<s>_max``, ``_median``, ``_tail_max`` of |s| for the reference shift's channels;
    - ``<u>_peak``, ``<u>_rms`` of every input and the control effort
      ``effort`` = int sum u_i^2 dt [N^2 s + (N m)^2 s].
    """
    out: dict[str, float] = {}
    m = t >= t_from - 1e-12
    if not np.any(m):
        return out
    tt = t[m]
    mt = tail_mask(t, t_from, tail)
    for name in SHIFT_CHANNELS:
        if name in columns:
            x = np.abs(columns[name])
            out[f"{name}_max"] = float(np.max(x[m]))
            out[f"{name}_median"] = float(np.median(x[m]))
            out[f"{name}_tail_max"] = float(np.max(x[mt]))
    for name in ERROR_CHANNELS:
        x = np.abs(columns[name][m])
        out[f"{name}_max"] = float(np.max(x))
        out[f"{name}_rms"] = float(np.sqrt(np.mean(x * x)))
        out[f"{name}_median"] = float(np.median(x))
        out[f"{name}_final"] = float(columns[name][m][-1])
        xt = np.abs(columns[name][mt])
        out[f"{name}_tail_max"] = float(np.max(xt))
        out[f"{name}_tail_rms"] = float(np.sqrt(np.mean(xt * xt)))
    effort = 0.0
    for name in INPUTS:
        u = columns[name][m]
        out[f"{name}_peak"] = float(np.max(np.abs(u)))
        out[f"{name}_rms"] = float(np.sqrt(np.mean(u * u)))
        if len(tt) > 1:
            effort += float(np.sum(0.5 * (u[1:] ** 2 + u[:-1] ** 2) * np.diff(tt)))
    out["effort"] = effort
    return out


def energy_residual(energy, energy0, work, work0, dissipated, dissipated0) -> np.ndarray:
    """E(t) - E(t0) - (W(t) - W(t0)) + (D(t) - D(t0)) [J]: zero for an exact integration."""
    return (energy - energy0) - (work - work0) + (dissipated - dissipated0)
