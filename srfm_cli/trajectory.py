"""Desired task trajectories: fifth-degree (quintic) polynomials per task coordinate with zero
velocity and acceleration at both ends (Section 6, Khalil and Dombre), held constant outside
[t0, t1]."""

from __future__ import annotations

import numpy as np

from .model.jit import njit_noref

#: packed layout: [t0, t1, start (5), goal (5)]
TRAJ_SIZE = 12


def pack_quintic(start, goal, t0: float, t1: float) -> np.ndarray:
    out = np.empty(TRAJ_SIZE)
    out[0], out[1] = t0, t1
    out[2:7] = start
    out[7:12] = goal
    return out


@njit_noref
def quintic(tr, t, pd, pdd, pddd):
    """Fill p_d(t), p_d'(t), p_d''(t) [5 each] from the packed trajectory ``tr``."""
    t0 = tr[0]
    t1 = tr[1]
    T = t1 - t0
    if T <= 0.0:
        s, sd, sdd = (1.0 if t >= t1 else 0.0), 0.0, 0.0
    elif t <= t0:
        s, sd, sdd = 0.0, 0.0, 0.0
    elif t >= t1:
        s, sd, sdd = 1.0, 0.0, 0.0
    else:
        x = (t - t0) / T
        x2 = x * x
        x3 = x2 * x
        s = x3 * (10.0 - 15.0 * x + 6.0 * x2)
        sd = 30.0 * x2 * (1.0 - x) * (1.0 - x) / T
        sdd = 60.0 * x * (1.0 - x) * (1.0 - 2.0 * x) / (T * T)
    for i in range(5):
        d = tr[7 + i] - tr[2 + i]
        pd[i] = tr[2 + i] + d * s
        pdd[i] = d * sd
        pddd[i] = d * sdd


def evaluate(tr: np.ndarray, t) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """p_d, p_d', p_d'' at the times ``t`` (arrays of shape (len(t), 5))."""
    t = np.atleast_1d(np.asarray(t, dtype=float))
    out = np.empty((3, len(t), 5))
    for i, ti in enumerate(t):
        quintic(tr, ti, out[0, i], out[1, i], out[2, i])
    return out[0], out[1], out[2]
