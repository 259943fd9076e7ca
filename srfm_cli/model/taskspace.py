"""Compiled slow (rigid) task-space models of Section 4 and the quasi-steady deflection.

Both return the task-space form M p_s'' + C p_s' = tau_R of eq 50 for the slow task
state p_s_bar = p_s(q_R, q_F = 0) (DESIGN 2):

* ``rigid_slow_model``: eq 50 as written, the rigid robot (q_F = 0, q_F' = 0):
  M = H_RR J_R^-1, C p_s' = c_R - H_RR J_R^-1 (dJ_R/dt) q_R'.
* ``coupled_slow_model``: the same map for the full rigid-flexible model at the
  current q_F, q_F' (eq 43 before eps -> 0): effective inertia
  H_eff = H_RR - H_RF H_FF^-1 H_FR and bias c_eff = c_R - H_RF H_FF^-1 (c_F + K q_F + D q_F').
"""

from __future__ import annotations

import numpy as np
from numba import njit

from . import kernel as k
from .linalg import inverse, lu_solve_inplace


@njit(cache=True)
def _rigid_kinematics(p, q, qd):
    """J_R, (dJ_R/dt) q_R', p_s_bar, p_s_bar' at q_F = 0, q_F' = 0."""
    n = q.shape[0]
    qr = np.zeros(n)
    qdr = np.zeros(n)
    qr[:5] = q[:5]
    qdr[:5] = qd[:5]
    J = np.empty((5, n))
    kap = np.empty(5)
    xe, ye = k.task_jacobian(p, qr, qdr, J, kap)
    JR = np.ascontiguousarray(J[:, :5])
    ps = np.empty(5)
    ps[0], ps[1], ps[2], ps[3], ps[4] = q[0], q[1], q[2], xe, ye
    psd = JR @ qd[:5]
    return JR, kap, ps, psd


@njit(cache=True)
def _to_task_space(Heff, ceff, JR, kap):
    """M = Heff JR^-1 and Cp = ceff - M kap; also M^-1 = JR Heff^-1."""
    # M^T = JR^-T Heff^T  ->  solve JR^T X = Heff^T
    A = JR.T.copy()
    X = Heff.T.copy()
    ok = lu_solve_inplace(A, X)
    M = X.T.copy()
    Cp = ceff - M @ kap
    ok2, Hinv = inverse(Heff)
    Minv = JR @ Hinv
    return ok and ok2, M, Minv, Cp


@njit(cache=True)
def rigid_slow_model(p, q, qd):
    """(ok, M, M^-1, C p_s', p_s_bar, p_s_bar') of eq 50 as written (q_F = 0)."""
    n = q.shape[0]
    qr = np.zeros(n)
    qdr = np.zeros(n)
    qr[:5] = q[:5]
    qdr[:5] = qd[:5]
    H = np.empty((n, n))
    c = np.empty(n)
    k.mass_bias(p, qr, qdr, H, c)
    JR, kap, ps, psd = _rigid_kinematics(p, q, qd)
    Heff = np.ascontiguousarray(H[:5, :5])
    ceff = c[:5].copy()
    ok, M, Minv, Cp = _to_task_space(Heff, ceff, JR, kap)
    return ok, M, Minv, Cp, ps, psd


@njit(cache=True)
def coupled_slow_model(p, q, qd):
    """(ok, M, M^-1, C p_s', p_s_bar, p_s_bar') of the full model at the current q_F, q_F'."""
    n = q.shape[0]
    nf = n - 5
    H = np.empty((n, n))
    c = np.empty(n)
    f = np.empty(n)
    k.mass_bias(p, q, qd, H, c)
    k.elastic_forces(p, q, qd, f)
    HFF = np.ascontiguousarray(H[5:, 5:])
    rhs = np.empty((nf, 6))
    for i in range(nf):
        for j in range(5):
            rhs[i, j] = H[5 + i, j]
        rhs[i, 5] = c[5 + i] + f[5 + i]
    ok1 = lu_solve_inplace(HFF, rhs)  # [H_FF^-1 H_FR, H_FF^-1 (c_F + K q_F + D q_F')]
    HRF = np.ascontiguousarray(H[:5, 5:])
    Heff = np.ascontiguousarray(H[:5, :5]) - HRF @ np.ascontiguousarray(rhs[:, :5])
    ceff = c[:5] - HRF @ np.ascontiguousarray(rhs[:, 5])
    JR, kap, ps, psd = _rigid_kinematics(p, q, qd)
    ok, M, Minv, Cp = _to_task_space(Heff, ceff, JR, kap)
    return ok and ok1, M, Minv, Cp, ps, psd


@njit(cache=True)
def quasi_steady_deflection(p, q, qd, tau_R):
    """q_F_bar of eq 49 for the slow input tau_R [m-modal]: the beams' static response
    K q_F_bar = -H_FR a_R - c_F, a_R = H_RR^-1 (tau_R - c_R), all at q_F = 0, q_F' = 0
    (W_FF^-1 W_FR = -H_FR H_RR^-1 by the block-inverse identities of eq 42)."""
    n = q.shape[0]
    N = (n - 5) // 2
    qr = np.zeros(n)
    qdr = np.zeros(n)
    qr[:5] = q[:5]
    qdr[:5] = qd[:5]
    H = np.empty((n, n))
    c = np.empty(n)
    k.mass_bias(p, qr, qdr, H, c)
    A = np.ascontiguousarray(H[:5, :5])
    b = np.empty((5, 1))
    for i in range(5):
        b[i, 0] = tau_R[i] - c[i]
    lu_solve_inplace(A, b)
    out = np.empty(n - 5)
    o = k.offsets(N)
    for i in range(n - 5):
        t = c[5 + i]
        for j in range(5):
            t += H[5 + i, j] * b[j, 0]
        out[i] = -t / p[o[10] + i]
    return out
