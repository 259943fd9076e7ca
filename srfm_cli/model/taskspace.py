"""Compiled slow (rigid) task-space models of Section 4 and the quasi-steady deflection.

Both slow models return the task-space form M p_s'' + C p_s' = tau_R of eq 50 for the slow
task state p_s_bar = p_s(q_R, q_F = 0) (docs/model.md):

* rigid (eq 50 as written): the rigid robot (q_F = 0, q_F' = 0),
  M = H_RR J_R^-1, C p_s' = c_R - H_RR J_R^-1 (dJ_R/dt) q_R'.
* coupled: the same map for the full rigid-flexible model at the current q_F, q_F'
  (eq 43 before eps -> 0): effective inertia H_eff = H_RR - H_RF H_FF^-1 H_FR and bias
  c_eff = c_R - H_RF H_FF^-1 (c_F + K q_F + D q_F').

The functions taking (H, c) let a control law evaluate the dynamics once and reuse them.
"""

from __future__ import annotations

import numpy as np

from . import kernel as k
from .jit import njit, njit_noref
from .linalg import cholesky_factor, cholesky_forward, cholesky_solve_factored, cholesky_solve_vector


@njit_noref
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


@njit_noref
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
    for m, inertia, d0, d1, d2, last in bodies:
        d = (d0, d1, d2)
        # d r / d theta_j: the frames from joint j outwards (tuples: no allocation)
        x4, y4 = -d2 * ey[2], d2 * ex[2]
        x3, y3 = x4 - d1 * ey[1], y4 + d1 * ex[1]
        Jx = (1.0, 0.0, x3 - d0 * ey[0], x3, x4)
        Jy = (0.0, 1.0, y3 + d0 * ex[0], y3, y4)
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


@njit_noref
def rigid_dynamics_ws(p, q, qd, H, c, w, qr, qdr):
    """H, c of the rigid robot: the full model at q_F = 0, q_F' = 0 (``w`` the kernel's work
    arrays, ``qr``, ``qdr`` [n] scratch)."""
    n = q.shape[0]
    for i in range(n):
        qr[i] = q[i] if i < 5 else 0.0
        qdr[i] = qd[i] if i < 5 else 0.0
    k.mass_bias_ws(p, qr, qdr, H, c, w)


@njit(cache=True, nogil=True)
def rigid_dynamics(p, q, qd, H, c):
    """H, c of the rigid robot: the full model at q_F = 0, q_F' = 0."""
    n = q.shape[0]
    rigid_dynamics_ws(p, q, qd, H, c, k.workspace((n - 5) // 2), np.empty(n), np.empty(n))


@njit_noref
def task_space_form(Heff, ceff, JR, kap, M, Minv, Cp, S, a, inverse):
    """M = Heff J_R^-1, C p_s' = ceff - M kap and a = M^-1 C p_s' for a symmetric positive
    definite Heff [5 x 5], and M^-1 = J_R Heff^-1 itself only when ``inverse`` (what NMPC needs;
    SMC and PD need only the vector a); ``S`` [5 x 5] receives Heff's Cholesky factor (the layout
    of :func:`cholesky_factor`). J_R = [[I, 0], [A, B]] with B the 2 x 2 arm block, so
    J_R^-1 = [[I, 0], [-B^-1 A, B^-1]] in closed form; Heff^-1 by Cholesky.
    Returns False if J_R is singular (straight arm) or Heff not positive definite."""
    det = JR[3, 3] * JR[4, 4] - JR[3, 4] * JR[4, 3]
    if not abs(det) > 1e-300:
        return False
    i00, i01, i10, i11 = JR[4, 4] / det, -JR[3, 4] / det, -JR[4, 3] / det, JR[3, 3] / det
    for r in range(5):
        m3 = Heff[r, 3] * i00 + Heff[r, 4] * i10
        m4 = Heff[r, 3] * i01 + Heff[r, 4] * i11
        M[r, 3] = m3
        M[r, 4] = m4
        for j in range(3):
            M[r, j] = Heff[r, j] - (m3 * JR[3, j] + m4 * JR[4, j])
        s = ceff[r]
        for j in range(5):
            s -= M[r, j] * kap[j]
        Cp[r] = s
    for i in range(5):
        for j in range(5):
            S[i, j] = Heff[i, j]
    if not cholesky_factor(S):
        return False
    if inverse:
        for i in range(5):
            for j in range(5):
                Minv[i, j] = 1.0 if i == j else 0.0
        cholesky_solve_factored(S, Minv)  # Minv = Heff^-1 for now
        _arm_rows(JR, Minv)
        for i in range(5):
            s = 0.0
            for j in range(5):
                s += Minv[i, j] * Cp[j]
            a[i] = s
    else:
        cholesky_solve_vector(S, Cp, a)  # Heff^-1 C p_s', then J_R times it
        _arm_rows(JR, a.reshape((5, 1)))
    return True


@njit_noref
def _arm_rows(JR, X):
    """X <- J_R X in place [5 x m]: rows 0-2 of J_R are the identity's, rows 3, 4 are dense (each
    column of X reads only itself)."""
    for j in range(X.shape[1]):
        a3 = 0.0
        a4 = 0.0
        for m in range(5):
            a3 += JR[3, m] * X[m, j]
            a4 += JR[4, m] * X[m, j]
        X[3, j] = a3
        X[4, j] = a4


@njit_noref
def effective_rigid(H, c, f, Heff, ceff, HFF, RF):
    """Heff = H_RR - H_RF H_FF^-1 H_FR, ceff = c_R - H_RF H_FF^-1 (c_F + f_F), as
    Heff = H_RR - Z^T Z and ceff = c_R - Z^T z with [Z | z] = L_FF^-1 [H_FR | c_F + f_F] and
    H_FF = L_FF L_FF^T. ``HFF`` [nf x nf] keeps L_FF (layout of :func:`cholesky_factor`),
    ``RF`` [nf x 6] keeps [Z | z]: with Heff's factor from :func:`task_space_form` they are the
    Cholesky factor of the whole H in the order (q_F, q_R), see :func:`effective_solve`.
    False if H_FF is not positive definite."""
    n = H.shape[0]
    nf = n - 5
    for i in range(nf):
        for j in range(i + 1):  # the lower triangle: all the factorisation reads
            HFF[i, j] = H[5 + i, 5 + j]
        for j in range(5):
            RF[i, j] = H[5 + i, j]
        RF[i, 5] = c[5 + i] + f[5 + i]
    if not cholesky_factor(HFF):
        return False
    cholesky_forward(HFF, RF)
    for i in range(5):
        for j in range(i, 5):
            s = H[i, j]
            for m in range(nf):
                s -= RF[m, i] * RF[m, j]
            Heff[i, j] = s
            Heff[j, i] = s
        s = c[i]
        for m in range(nf):
            s -= RF[m, i] * RF[m, 5]
        ceff[i] = s
    return True


@njit_noref
def effective_solve(LFF, RF, Le, b, x):
    """Solve H x = b for the full H whose coupled slow model :func:`slow_task_model` has just
    formed, with the factor it left in its work arrays (``LFF``, ``RF``, ``Le``: L_FF, [Z | z] and
    L_eff of :func:`slow_views`): in the order (q_F, q_R),
    H = [[L_FF, 0], [Z^T, L_eff]] [[L_FF^T, Z], [0, L_eff^T]] (L_FF and Z from
    :func:`effective_rigid`, L_eff from :func:`task_space_form`), so the plant's solve costs two
    triangular passes and no factorisation of its own."""
    n = b.shape[0]
    nf = n - 5
    for i in range(nf):  # y_F = L_FF^-1 b_F
        t = b[5 + i]
        for m in range(i):
            t -= LFF[i, m] * x[5 + m]
        x[5 + i] = t * LFF[i, i]
    for i in range(5):  # y_R = L_eff^-1 (b_R - Z^T y_F)
        t = b[i]
        for m in range(nf):
            t -= RF[m, i] * x[5 + m]
        for m in range(i):
            t -= Le[i, m] * x[m]
        x[i] = t * Le[i, i]
    for i in range(4, -1, -1):  # x_R = L_eff^-T y_R
        t = x[i]
        for m in range(i + 1, 5):
            t -= Le[m, i] * x[m]
        x[i] = t * Le[i, i]
    for i in range(nf - 1, -1, -1):  # x_F = L_FF^-T (y_F - Z x_R)
        t = x[5 + i]
        for m in range(5):
            t -= RF[i, m] * x[m]
        for m in range(i + 1, nf):
            t -= LFF[m, i] * x[5 + m]
        x[5 + i] = t * LFF[i, i]


@njit_noref(inline="always")
def slow_factor_solve(sw, b, x):
    """:func:`effective_solve` with the factor in the work arrays ``sw`` of a coupled slow model
    (inlined, so that the call passes its three arrays and not the whole workspace)."""
    effective_solve(sw[4], sw[5], sw[2][4], b, x)


@njit(cache=True, nogil=True)
def slow_workspace(n):
    """Work arrays of :func:`slow_task_model`, allocated once per integration segment (at this
    size allocation costs as much as the arithmetic), grouped by shape into six arrays: numba
    passes each array of a tuple argument as its 7-11 words on the stack, and with the laws' 41
    separate work arrays a call of the right-hand side or of the law pushed ~4.5 kB (grouped:
    NMPC runs took 0.88 of the time, see README "Speed"). :func:`slow_views` names the pieces."""
    nf = n - 5
    return (np.empty((2, n, n)), np.empty((5, n)), np.empty((5, 5, 5)), np.empty((6, 5)), np.empty((nf, nf)),
            np.empty((nf, 6)))


@njit_noref(inline="always")
def slow_views(sw):
    """The named arrays of a :func:`slow_workspace` ``sw`` (or a tuple that starts with one), as
    views: (Hr, cr, H, c, f, qr, qdr, Heff, ceff, J_R, kappa, p_s, p_s', M, M^-1, C p_s', L_eff,
    L_FF, [Z | z], M^-1 C p_s')."""
    NN, NV, M5, V5 = sw[0], sw[1], sw[2], sw[3]
    return (NN[0], NV[0], NN[1], NV[1], NV[2], NV[3], NV[4], M5[0], V5[0], M5[1], V5[1], V5[2], V5[3],
            M5[2], M5[3], V5[4], M5[4], sw[4], sw[5], V5[5])


@njit_noref
def slow_task_model(p, q, qd, coupled, H, c, f, have_full, w, sw, inverse):
    """The slow model in task space at (q, q'), written into the work arrays ``sw`` of
    :func:`slow_workspace` (or a tuple that starts with them): M, M^-1 (only when ``inverse``),
    C p_s', M^-1 C p_s', J_R, (dJ_R/dt) q_R', p_s_bar, p_s_bar'. The rigid model uses the rigid H_RR, c_R that the
    caller has put in sw's Hr, cr; the coupled model the full dynamics ``H, c`` and elastic
    forces ``f`` at (q, q'), evaluated here (with the kernel's work arrays ``w``) unless
    ``have_full``; it leaves the Cholesky factor of that H in sw for :func:`effective_solve`.
    Returns False if singular."""
    (Hr, cr, _H, _c, _f, _qr, _qdr, Heff, ceff, JR, kap, ps, psd, M, Minv, Cp, S, HFF, RF,
     MCp) = slow_views(sw)
    ok = True
    if coupled:
        if not have_full:
            k.mass_bias_ws(p, q, qd, H, c, w)
            k.elastic_forces(p, q, qd, f)
        ok = effective_rigid(H, c, f, Heff, ceff, HFF, RF)
    else:
        for i in range(5):
            ceff[i] = cr[i]
            for j in range(5):
                Heff[i, j] = Hr[i, j]
    rigid_kinematics(p, q, qd, JR, kap, ps, psd)
    return task_space_form(Heff, ceff, JR, kap, M, Minv, Cp, S, MCp, inverse) and ok


@njit(cache=True, nogil=True)
def _slow_model(p, q, qd, coupled):
    n = q.shape[0]
    w = k.workspace((n - 5) // 2)
    sw = slow_workspace(n)
    Hr, cr, H, c, f, qr, qdr, _Heff, _ceff, _JR, _kap, ps, psd, M, Minv, Cp, _S, _HFF, _RF, _MCp = slow_views(sw)
    if not coupled:
        rigid_dynamics_ws(p, q, qd, Hr, cr, w, qr, qdr)
    ok = slow_task_model(p, q, qd, coupled, H, c, f, False, w, sw, True)
    return ok, M.copy(), Minv.copy(), Cp.copy(), ps.copy(), psd.copy()


@njit(cache=True, nogil=True)
def rigid_slow_model(p, q, qd):
    """(ok, M, M^-1, C p_s', p_s_bar, p_s_bar') of eq 50 as written (q_F = 0)."""
    return _slow_model(p, q, qd, False)


@njit(cache=True, nogil=True)
def coupled_slow_model(p, q, qd):
    """(ok, M, M^-1, C p_s', p_s_bar, p_s_bar') of the full model at the current q_F, q_F'."""
    return _slow_model(p, q, qd, True)


@njit_noref
def quasi_steady_from_rigid(p, Hr, cr, tau_R, out, A, b):
    """q_F_bar of eq 49 from the rigid H, c: K q_F_bar = -H_FR a_R - c_F, a_R = H_RR^-1 (tau_R - c_R)
    (W_FF^-1 W_FR = -H_FR H_RR^-1 by the block-inverse identities of eq 42); ``A`` [5 x 5] and
    ``b`` [5 x 1] scratch. Returns False if H_RR is not positive definite."""
    n = Hr.shape[0]
    N = (n - 5) // 2
    for i in range(5):
        for j in range(5):
            A[i, j] = Hr[i, j]
        b[i, 0] = tau_R[i] - cr[i]
    if not cholesky_factor(A):
        return False
    cholesky_solve_factored(A, b)
    ko = k.offsets(N)[10]
    for i in range(n - 5):
        t = cr[5 + i]
        for j in range(5):
            t += Hr[5 + i, j] * b[j, 0]
        out[i] = -t / p[ko + i]
    return True


@njit(cache=True, nogil=True)
def quasi_steady_deflection(p, q, qd, tau_R):
    """q_F_bar of eq 49 for the slow input tau_R, at the rigid state of (q, q')."""
    n = q.shape[0]
    H = np.empty((n, n))
    c = np.empty(n)
    rigid_dynamics(p, q, qd, H, c)
    out = np.empty(n - 5)
    quasi_steady_from_rigid(p, H, c, tau_R, out, np.empty((5, 5)), np.empty((5, 1)))
    return out
