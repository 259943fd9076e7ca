"""Summary numbers of one run and its physics audit."""

from __future__ import annotations

import numpy as np

from .model.jit import njit

ERROR_CHANNELS = ("e_xb", "e_yb", "e_theta0", "e_xe", "e_ye", "e_xe_actual", "e_ye_actual", "u1_tip", "u2_tip")
SHIFT_CHANNELS = ("s_xb", "s_yb", "s_theta0", "s_xe", "s_ye")  # the reference shift of the fast part
INPUTS = ("Fx", "Fy", "tau_b", "tau_1", "tau_2")
ERROR_STATS = ("max", "rms", "median", "final", "tail_max", "tail_rms")  # of every error channel
INPUT_STATS = ("peak", "rms", "peak_all", "rms_all")  # of every input


def metric_names() -> list[str]:
    """The metrics of :func:`channel_metrics` that every run has (the reference shift's aside)."""
    return [*(f"{c}_{s}" for c in ERROR_CHANNELS for s in ERROR_STATS),
            *(f"{u}_{s}" for u in INPUTS for s in INPUT_STATS), "effort", "effort_all"]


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
      ``effort`` = int sum u_i^2 dt [N^2 s + (N m)^2 s]; the same over the whole run (from t = 0,
      the capture's approach included) as ``<u>_peak_all``, ``<u>_rms_all``, ``effort_all``.
    """
    out: dict[str, float] = {}
    m = t >= t_from - 1e-12
    if not np.any(m):
        return out
    mt = tail_mask(t, t_from, tail)
    shifts = [name for name in SHIFT_CHANNELS if name in columns]
    channels = [*shifts, *ERROR_CHANNELS]
    stats = _abs_stats_rows(np.stack([columns[name] for name in channels]), m, mt).tolist()
    for name, (mx, _, med, _, tmx, _) in zip(shifts, stats[: len(shifts)], strict=True):
        out[f"{name}_max"], out[f"{name}_median"], out[f"{name}_tail_max"] = mx, med, tmx
    for name, row in zip(ERROR_CHANNELS, stats[len(shifts):], strict=True):
        for key, v in zip(ERROR_STATS, row, strict=True):
            out[f"{name}_{key}"] = v
    effort = effort_all = 0.0
    inputs = _input_stats_rows(np.ascontiguousarray(t), np.stack([columns[name] for name in INPUTS]), m).tolist()
    for name, (peak, rms, part, peak_all, rms_all, part_all) in zip(INPUTS, inputs, strict=True):
        out[f"{name}_peak"], out[f"{name}_rms"] = peak, rms
        effort += part
        out[f"{name}_peak_all"], out[f"{name}_rms_all"] = peak_all, rms_all
        effort_all += part_all
    out["effort"] = effort
    out["effort_all"] = effort_all
    return out


@njit(cache=True, nogil=True)
def _abs_stats_rows(X, m, mt):
    """:func:`_abs_stats` of every row of X, one row of six per channel (one compiled call for
    the run's channels: 14 calls from Python cost ~0.1 ms of the GIL per run)."""
    out = np.empty((X.shape[0], 6))
    for i in range(X.shape[0]):
        out[i, 0], out[i, 1], out[i, 2], out[i, 3], out[i, 4], out[i, 5] = _abs_stats(X[i], m, mt)
    return out


@njit(cache=True, nogil=True)
def _input_stats_rows(t, U, m):
    """:func:`_input_stats` of every row of U where m, then over every sample: (peak, rms,
    energy, peak_all, rms_all, energy_all) per input."""
    whole = np.ones(t.shape[0], dtype=np.bool_)
    out = np.empty((U.shape[0], 6))
    for i in range(U.shape[0]):
        u = U[i]
        out[i, 0], out[i, 1], out[i, 2] = _input_stats(t, u, m)
        out[i, 3], out[i, 4], out[i, 5] = _input_stats(t, u, whole)
    return out


@njit(cache=True, nogil=True)
def _abs_stats(x, m, mt):
    """(max, rms, median of |x| where m; the last x where m; max, rms of |x| where mt), compiled
    (a study's runs compute these on threads: numpy's reductions would hold the GIL)."""
    a = np.abs(x[m])
    b = np.abs(x[mt])
    return (float(np.max(a)), float(np.sqrt(np.mean(a * a))), float(np.median(a)), float(x[m][-1]),
            float(np.max(b)), float(np.sqrt(np.mean(b * b))))


@njit(cache=True, nogil=True)
def _input_stats(t, u, m):
    """(peak |u|, rms of u where m, int u^2 dt over those samples by the trapezoidal rule)."""
    tt = t[m]
    v = u[m]
    e = 0.0
    for i in range(1, v.shape[0]):
        e += 0.5 * (v[i] * v[i] + v[i - 1] * v[i - 1]) * (tt[i] - tt[i - 1])
    return float(np.max(np.abs(v))), float(np.sqrt(np.mean(v * v))), e
