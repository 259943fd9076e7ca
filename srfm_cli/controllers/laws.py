"""Compiled control laws (numba). One function per slow law, the fast LQR term, and the
single dispatch :func:`control_law` that the integrator calls.

Adding a slow law: write its compiled function here or in its own module, give it an id in
:mod:`layout`, add one branch to :func:`slow_input`, and a Python controller class that packs
its parameters (see :mod:`srfm_cli.controllers.nmpc_lqr`).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ..model.linalg import lu_solve_inplace, symmetric_eig_extremes
from ..model.taskspace import quasi_steady_from_rigid, rigid_block, rigid_dynamics, slow_task_model, task_space_form
from ..trajectory import quintic
from . import layout as L


@njit(cache=True)
def _matvec(A, x):
    n, m = A.shape
    out = np.empty(n)
    for i in range(n):
        s = 0.0
        for j in range(m):
            s += A[i, j] * x[j]
        out[i] = s
    return out


@njit(cache=True)
def nmpc_input(cp, M, Minv, Cp, e, ed, pdd):
    """One-step-ahead NMPC, closed form of eqs 65/77 (DESIGN 5):
    G = (Ts^2/2) M^-1, w = e + Ts e' - (Ts^2/2)(M^-1 C p_s' + p_d''),
    tau = -(G^T Qp G + Rp)^-1 G^T Qp w."""
    Ts = cp[L.CP_TS]
    h = 0.5 * Ts * Ts
    a = _matvec(Minv, Cp)
    w = np.empty(5)
    for i in range(5):
        w[i] = e[i] + Ts * ed[i] - h * (a[i] + pdd[i])
    A = np.empty((5, 5))
    b = np.empty((5, 1))
    for i in range(5):
        for j in range(5):
            s = 0.0
            for k in range(5):
                s += Minv[k, i] * cp[L.CP_QP + k] * Minv[k, j]
            A[i, j] = h * h * s
        A[i, i] += cp[L.CP_RP + i]
        s = 0.0
        for k in range(5):
            s += Minv[k, i] * cp[L.CP_QP + k] * w[k]
        b[i, 0] = -h * s
    ok = lu_solve_inplace(A, b)
    return ok, b[:, 0].copy()


@njit(cache=True)
def smc_switching_gain(cp, M, Minv, Cp):
    """k_i = f* + g* + alpha_i, the bounds of eq 91 in relative (dimensionless) form:

    with tau = M_O tau*, the acceleration is p'' = tau* + f + g, f = -M^-1 C p_s' - p_d'',
    g = (M^-1 M_O - I) tau*. Stating the uncertainty as ||M_O^-1 dM|| <= pi,
    ||M^-1 M_O|| <= r2 and ||C p_s'|| <= q2 ||C_O p_s'|| gives

        f* = (q2 r2 + 1) ||M_O^-1 C_O p_s'||      (bound on |f - f_hat|)
        g* = r2 pi ||M_O^-1|| tau_max             (||tau*|| <= ||M_O^-1|| tau_max)

    (spectral norm). The paper's eq 91 multiplies absolute norms instead, which for this
    robot (cond(M_O) ~ 35 at the Table 2 pose) raises g* 35-fold to ~1500 and puts the
    boundary-layer pole near -6e3 1/s; the relative form gives g* ~ 44 at rest.
    """
    MtM = np.empty((5, 5))
    for i in range(5):
        for j in range(5):
            s = 0.0
            for k in range(5):
                s += M[k, i] * M[k, j]
            MtM[i, j] = s
    lam_min, _ = symmetric_eig_extremes(MtM)
    nMinv = 1.0 / np.sqrt(lam_min)
    a = _matvec(Minv, Cp)
    fstar = (cp[L.CP_Q2] * cp[L.CP_R2] + 1.0) * np.sqrt(np.sum(a * a))
    gstar = cp[L.CP_R2] * cp[L.CP_PI] * nMinv * cp[L.CP_TAUMAX]
    k = np.empty(5)
    for i in range(5):
        k[i] = fstar + gstar + cp[L.CP_ALPHA + i]
    return k


@njit(cache=True)
def smc_input(cp, M, Minv, Cp, e, ed, pdd, k):
    """Sliding mode with boundary layer (eqs 88-92, derived as in DESIGN 5):
    sigma = e' + Lambda e, tau* = p_d'' - Lambda e' + M^-1 C p_s' - k sat(sigma / eps_b),
    tau = M tau*, with the switching gains k of :func:`smc_switching_gain`."""
    a = _matvec(Minv, Cp)
    ts = np.empty(5)
    for i in range(5):
        lam = cp[L.CP_LAMBDA + i]
        sigma = ed[i] + lam * e[i]
        x = sigma / cp[L.CP_EPSB + i]
        sat = min(1.0, max(-1.0, x))
        ts[i] = pdd[i] - lam * ed[i] + a[i] - k[i] * sat
    return True, _matvec(M, ts)


@njit(cache=True)
def pd_input(cp, M, Minv, Cp, e, ed, pdd):
    """Computed-torque PD baseline: tau = M (p_d'' - Kd e' - Kp e) + C p_s'."""
    v = np.empty(5)
    for i in range(5):
        v[i] = pdd[i] - cp[L.CP_KD + i] * ed[i] - cp[L.CP_KP + i] * e[i]
    out = _matvec(M, v)
    for i in range(5):
        out[i] += Cp[i]
    return True, out


@njit(cache=True)
def fast_input(cp, p_nom, q, qd, Hr, cr, tau_R):
    """LQR on the fast subsystem (eqs 93-96): tau_FS = -K fs, fs1 = (q_F - q_F_bar)/eps^2,
    fs2 = q_F'/eps, q_F_bar the quasi-steady deflection of eq 49 (from the rigid H, c)."""
    nf = int(cp[L.CP_NF])
    eps = cp[L.CP_EPS]
    qbar = np.empty(nf)
    quasi_steady_from_rigid(p_nom, Hr, cr, tau_R, qbar)
    fs = np.empty(2 * nf)
    for i in range(nf):
        fs[i] = (q[5 + i] - qbar[i]) / (eps * eps)
        fs[nf + i] = qd[5 + i] / eps
    out = np.zeros(5)
    base = L.CP_KGAIN
    for r in range(5):
        s = 0.0
        for c in range(2 * nf):
            s += cp[base + r * 2 * nf + c] * fs[c]
        out[r] = -s
    return out


@njit(cache=True)
def control_law(cp, p_nom, t, q, qd, u):
    """Composite input u = tau_R_bar + tau_FS [5] on the nominal model ``p_nom``, saturated.

    Returns False when the law is singular or its input is not finite.
    """
    n = q.shape[0]
    return control_law_hc(cp, p_nom, t, q, qd, u, np.empty((n, n)), np.empty(n), np.empty(n), False)


@njit(cache=True)
def control_law_hc(cp, p_nom, t, q, qd, u, H, c, f, have_full):
    """:func:`control_law` given the nominal full dynamics H, c and elastic forces f at (q, q')
    when ``have_full`` (the integrator evaluates them once for plant and law)."""
    kind = int(cp[L.CP_SLOW])
    lqr = cp[L.CP_LQR] != 0.0
    if kind == L.SLOW_NONE and not lqr:
        u[:] = 0.0
        return True
    n = q.shape[0]
    coupled = int(cp[L.CP_MODEL]) == L.MODEL_COUPLED
    need_rigid = (not coupled) or lqr or kind == L.SLOW_SMC
    Hr = np.empty((n, n))
    cr = np.empty(n)
    if need_rigid:
        if lqr:  # the fast part needs the flexible block too
            rigid_dynamics(p_nom, q, qd, Hr, cr)
        else:
            rigid_block(p_nom, q, qd, Hr, cr)
    ok, M, Minv, Cp, JR, kap, ps, psd = slow_task_model(p_nom, q, qd, coupled, Hr, cr, H, c, f, have_full)
    if not ok:
        u[:] = 0.0
        return False
    pd = np.empty(5)
    pd_dot = np.empty(5)
    pd_ddot = np.empty(5)
    quintic(cp[L.CP_TRAJ : L.CP_TRAJ + 12], t, pd, pd_dot, pd_ddot)
    e = np.empty(5)
    ed = np.empty(5)
    for i in range(5):
        e[i] = ps[i] - pd[i]
        ed[i] = psd[i] - pd_dot[i]
    if kind == L.SLOW_NMPC:
        ok, tau = nmpc_input(cp, M, Minv, Cp, e, ed, pd_ddot)
    elif kind == L.SLOW_SMC:
        # eq 91 bounds the uncertainty of the rigid model M_ORR, C_ORR (eq 76): the gains come
        # from the rigid nominal model whatever model the law inverts (the coupled model's
        # effective inertia has a near-null direction, sigma_min ~ 4e-3 at the Table 2 pose).
        if coupled:
            Mr = np.empty((5, 5))
            Mrinv = np.empty((5, 5))
            Cpr = np.empty(5)
            cR = cr[:5].copy()
            HrRR = np.ascontiguousarray(Hr[:5, :5])
            ok = task_space_form(HrRR, cR, JR, kap, Mr, Mrinv, Cpr)
            kgain = smc_switching_gain(cp, Mr, Mrinv, Cpr)
        else:
            kgain = smc_switching_gain(cp, M, Minv, Cp)
        ok2, tau = smc_input(cp, M, Minv, Cp, e, ed, pd_ddot, kgain)
        ok = ok and ok2
    elif kind == L.SLOW_PD:
        ok, tau = pd_input(cp, M, Minv, Cp, e, ed, pd_ddot)
    else:
        tau = np.zeros(5)
    if not ok:
        u[:] = 0.0
        return False
    for i in range(5):
        u[i] = tau[i]
    if lqr:
        tf = fast_input(cp, p_nom, q, qd, Hr, cr, tau)
        for i in range(5):
            u[i] += tf[i]
    for i in range(5):
        lim = cp[L.CP_SAT + i]
        if u[i] > lim:
            u[i] = lim
        elif u[i] < -lim:
            u[i] = -lim
        if not np.isfinite(u[i]):
            return False
    return True
