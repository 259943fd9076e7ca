"""Compiled slow (rigid) task-space models of Section 4 and the quasi-steady deflection.

Both slow models return the task-space form M p_s'' + C p_s' = tau_R of eq 50 for the slow
task state p_s_bar = p_s(q_R, q_F = 0) (DESIGN 2):

* rigid (eq 50 as written): the rigid robot (q_F = 0, q_F' = 0),
  M = H_RR J_R^-1, C p_s' = c_R - H_RR J_R^-1 (dJ_R/dt) q_R'.
* coupled: the same map for the full rigid-flexible model at the current q_F, q_F'
  (eq 43 before eps -> 0): effective inertia H_eff = H_RR - H_RF H_FF^-1 H_FR and bias
  c_eff = c_R - H_RF H_FF^-1 (c_F + K q_F + D q_F').

The functions taking (H, c) let a control law evaluate the dynamics once and reuse them.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from . import kernel as k
from .linalg import lu_solve_inplace


@njit(cache=True)
def rigid_kinematics(p, q, qd, JR, kap, ps, psd):
    """Closed-form rigid two-link kinematics at q_F = 0: J_R [5 x 5], (dJ_R/dt) q_R' [5],
    p_s_bar [5] and its rate [5] (eqs 3-7 with u = 0)."""
    Lb, L1, L2 = p[k.P_LB], p[k.P_L1], p[k.P_L2]
    a0 = q[2] + p[k.P_ALPHA]
    a1 = a0 + q[3]
    a2 = a1 + q[4]
    w0 = qd[2]
    w1 = w0 + qd[3]
    w2 = w1 + qd[4]
    c0, s0, c1, s1, c2, s2 = np.cos(a0), np.sin(a0), np.cos(a1), np.sin(a1), np.cos(a2), np.sin(a2)
    JR[:] = 0.0
    JR[0, 0] = 1.0
    JR[1, 1] = 1.0
    JR[2, 2] = 1.0
    JR[3, 0] = 1.0
    JR[4, 1] = 1.0
    JR[3, 4] = -L2 * s2
    JR[4, 4] = L2 * c2
    JR[3, 3] = -L1 * s1 + JR[3, 4]
    JR[4, 3] = L1 * c1 + JR[4, 4]
    JR[3, 2] = -Lb * s0 + JR[3, 3]
    JR[4, 2] = Lb * c0 + JR[4, 3]
    kap[0] = 0.0
    kap[1] = 0.0
    kap[2] = 0.0
    kap[3] = -(Lb * c0 * w0 * w0 + L1 * c1 * w1 * w1 + L2 * c2 * w2 * w2)
    kap[4] = -(Lb * s0 * w0 * w0 + L1 * s1 * w1 * w1 + L2 * s2 * w2 * w2)
    ps[0] = q[0]
    ps[1] = q[1]
    ps[2] = q[2]
    ps[3] = q[0] + Lb * c0 + L1 * c1 + L2 * c2
    ps[4] = q[1] + Lb * s0 + L1 * s1 + L2 * s2
    for i in range(5):
        s = 0.0
        for j in range(5):
            s += JR[i, j] * qd[j]
        psd[i] = s


@njit(cache=True)
def rigid_block(p, q, qd, H, c):
    """H_RR [5 x 5] and c_R [5] of the robot at q_F = 0, q_F' = 0 in closed form (into the
    top-left block of H and the head of c): base, two uniform rods (m L^2 / 12 about their
    centres), hub and payload. Equal to the rigid rows of :func:`rigid_dynamics` (tested), at a
    fraction of its cost, for laws that need no flexible block."""
    o = k.offsets(int(p[k.P_N]))
    mL1, mL2 = p[o[0]], p[o[5]]  # M_00 of each beam's Gram matrix is its mass
    Lb, L1, L2 = p[k.P_LB], p[k.P_L1], p[k.P_L2]
    a = q[2] + p[k.P_ALPHA]
    ang = (a, a + q[3], a + q[3] + q[4])
    w = (qd[2], qd[2] + qd[3], qd[2] + qd[3] + qd[4])
    ex = (np.cos(ang[0]), np.cos(ang[1]), np.cos(ang[2]))
    ey = (np.sin(ang[0]), np.sin(ang[1]), np.sin(ang[2]))
    for i in range(5):
        c[i] = 0.0
        for j in range(5):
            H[i, j] = 0.0
    H[0, 0] = p[k.P_MB]
    H[1, 1] = p[k.P_MB]
    H[2, 2] = p[k.P_IB]
    # (mass, inertia, distances along e0, e1, e2, index of the last joint that turns the body)
    bodies = ((mL1, mL1 * L1 * L1 / 12.0, Lb, 0.5 * L1, 0.0, 3), (p[k.P_MH], p[k.P_IH], Lb, L1, 0.0, 3),
              (mL2, mL2 * L2 * L2 / 12.0, Lb, L1, 0.5 * L2, 4), (p[k.P_ME], p[k.P_IE], Lb, L1, L2, 4))
    Jx = np.empty(5)
    Jy = np.empty(5)
    for m, inertia, d0, d1, d2, last in bodies:
        d = (d0, d1, d2)
        Jx[0], Jy[0], Jx[1], Jy[1] = 1.0, 0.0, 0.0, 1.0
        for col in range(2, 5):  # d r / d theta_{col-2}: the frames from that joint outwards
            sx = 0.0
            sy = 0.0
            for f in range(col - 2, 3):
                sx -= d[f] * ey[f]
                sy += d[f] * ex[f]
            Jx[col], Jy[col] = sx, sy
        kx = 0.0
        ky = 0.0
        for f in range(3):
            kx -= d[f] * w[f] * w[f] * ex[f]
            ky -= d[f] * w[f] * w[f] * ey[f]
        for i in range(5):
            c[i] += m * (Jx[i] * kx + Jy[i] * ky)
            for j in range(5):
                H[i, j] += m * (Jx[i] * Jx[j] + Jy[i] * Jy[j])
        for i in range(2, last + 1):
            for j in range(2, last + 1):
                H[i, j] += inertia


@njit(cache=True)
def rigid_dynamics(p, q, qd, H, c):
    """H, c of the rigid robot: the full model at q_F = 0, q_F' = 0."""
    n = q.shape[0]
    qr = np.zeros(n)
    qdr = np.zeros(n)
    for i in range(5):
        qr[i] = q[i]
        qdr[i] = qd[i]
    k.mass_bias(p, qr, qdr, H, c)


@njit(cache=True)
def task_space_form(Heff, ceff, JR, kap, M, Minv, Cp):
    """M = Heff J_R^-1, M^-1 = J_R Heff^-1, C p_s' = ceff - M kap. Returns False if singular."""
    A = np.empty((5, 5))
    X = np.empty((5, 5))
    for i in range(5):
        for j in range(5):
            A[i, j] = JR[j, i]  # J_R^T
            X[i, j] = Heff[j, i]  # Heff^T
    ok = lu_solve_inplace(A, X)  # X = J_R^-T Heff^T = M^T
    for i in range(5):
        for j in range(5):
            M[i, j] = X[j, i]
    for i in range(5):
        s = ceff[i]
        for j in range(5):
            s -= M[i, j] * kap[j]
        Cp[i] = s
    # M^-1 = J_R Heff^-1: solve Heff^T Y = J_R^T, Y = Heff^-T J_R^T = (M^-1)^T
    for i in range(5):
        for j in range(5):
            A[i, j] = Heff[j, i]
            X[i, j] = JR[j, i]
    ok2 = lu_solve_inplace(A, X)
    for i in range(5):
        for j in range(5):
            Minv[i, j] = X[j, i]
    return ok and ok2


@njit(cache=True)
def effective_rigid(H, c, f, Heff, ceff):
    """Heff = H_RR - H_RF H_FF^-1 H_FR, ceff = c_R - H_RF H_FF^-1 (c_F + f_F). False if singular."""
    n = H.shape[0]
    nf = n - 5
    HFF = np.empty((nf, nf))
    rhs = np.empty((nf, 6))
    for i in range(nf):
        for j in range(nf):
            HFF[i, j] = H[5 + i, 5 + j]
        for j in range(5):
            rhs[i, j] = H[5 + i, j]
        rhs[i, 5] = c[5 + i] + f[5 + i]
    ok = lu_solve_inplace(HFF, rhs)
    for i in range(5):
        for j in range(5):
            s = H[i, j]
            for m in range(nf):
                s -= H[i, 5 + m] * rhs[m, j]
            Heff[i, j] = s
        s = c[i]
        for m in range(nf):
            s -= H[i, 5 + m] * rhs[m, 5]
        ceff[i] = s
    return ok


@njit(cache=True)
def slow_task_model(p, q, qd, coupled, Hr, cr, H, c, f, have_full):
    """The slow model in task space at (q, q'): (ok, M, M^-1, C p_s', J_R, (dJ_R/dt) q_R',
    p_s_bar, p_s_bar'). ``Hr, cr`` are the rigid dynamics (:func:`rigid_dynamics`), used when
    not ``coupled``; the coupled model uses the full dynamics ``H, c`` and elastic forces ``f``
    at (q, q'), evaluated here unless ``have_full``."""
    Heff = np.empty((5, 5))
    ceff = np.empty(5)
    ok = True
    if coupled:
        if not have_full:
            k.mass_bias(p, q, qd, H, c)
            k.elastic_forces(p, q, qd, f)
        ok = effective_rigid(H, c, f, Heff, ceff)
    else:
        for i in range(5):
            ceff[i] = cr[i]
            for j in range(5):
                Heff[i, j] = Hr[i, j]
    JR = np.empty((5, 5))
    kap = np.empty(5)
    ps = np.empty(5)
    psd = np.empty(5)
    rigid_kinematics(p, q, qd, JR, kap, ps, psd)
    M = np.empty((5, 5))
    Minv = np.empty((5, 5))
    Cp = np.empty(5)
    ok = task_space_form(Heff, ceff, JR, kap, M, Minv, Cp) and ok
    return ok, M, Minv, Cp, JR, kap, ps, psd


@njit(cache=True)
def _slow_model(p, q, qd, coupled):
    n = q.shape[0]
    Hr = np.empty((n, n))
    cr = np.empty(n)
    if not coupled:
        rigid_dynamics(p, q, qd, Hr, cr)
    ok, M, Minv, Cp, JR, kap, ps, psd = slow_task_model(
        p, q, qd, coupled, Hr, cr, np.empty((n, n)), np.empty(n), np.empty(n), False
    )
    return ok, M, Minv, Cp, ps, psd


@njit(cache=True)
def rigid_slow_model(p, q, qd):
    """(ok, M, M^-1, C p_s', p_s_bar, p_s_bar') of eq 50 as written (q_F = 0)."""
    return _slow_model(p, q, qd, False)


@njit(cache=True)
def coupled_slow_model(p, q, qd):
    """(ok, M, M^-1, C p_s', p_s_bar, p_s_bar') of the full model at the current q_F, q_F'."""
    return _slow_model(p, q, qd, True)


@njit(cache=True)
def quasi_steady_from_rigid(p, Hr, cr, tau_R, out):
    """q_F_bar of eq 49 from the rigid H, c: K q_F_bar = -H_FR a_R - c_F, a_R = H_RR^-1 (tau_R - c_R)
    (W_FF^-1 W_FR = -H_FR H_RR^-1 by the block-inverse identities of eq 42)."""
    n = Hr.shape[0]
    N = (n - 5) // 2
    A = np.empty((5, 5))
    b = np.empty((5, 1))
    for i in range(5):
        for j in range(5):
            A[i, j] = Hr[i, j]
        b[i, 0] = tau_R[i] - cr[i]
    lu_solve_inplace(A, b)
    ko = k.offsets(N)[10]
    for i in range(n - 5):
        t = cr[5 + i]
        for j in range(5):
            t += Hr[5 + i, j] * b[j, 0]
        out[i] = -t / p[ko + i]


@njit(cache=True)
def quasi_steady_deflection(p, q, qd, tau_R):
    """q_F_bar of eq 49 for the slow input tau_R, at the rigid state of (q, q')."""
    n = q.shape[0]
    H = np.empty((n, n))
    c = np.empty(n)
    rigid_dynamics(p, q, qd, H, c)
    out = np.empty(n - 5)
    quasi_steady_from_rigid(p, H, c, tau_R, out)
    return out
