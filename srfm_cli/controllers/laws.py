"""Compiled control laws (numba). One function per slow law, the fast LQR term, and the
single dispatch :func:`control_law` that the integrator calls.

Adding a slow law: write its compiled function here or in its own module, give it an id in
:mod:`layout`, add one branch to :func:`control_law_hc`, and a Python controller class that
packs its parameters (see :mod:`srfm_cli.controllers.nmpc_lqr`).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ..model import kernel as k
from ..model.jit import njit_noref
from ..model.linalg import cholesky_factor, cholesky_solve_factored, spd_min_eigenvalue_ws, sym_max_eigenvalue_ws
from ..model.taskspace import (
    quasi_steady_from_rigid,
    rigid_block,
    rigid_dynamics_ws,
    slow_task_model,
    slow_views,
    slow_workspace,
    task_space_form,
)
from ..trajectory import quintic
from . import layout as L

SINGULAR_SIN = 1e-2  # |sin(theta2)| below which the task-space laws stop: within 0.57 deg of a straight or folded arm


@njit_noref
def _matvec(A, x, out):
    n, m = A.shape
    for i in range(n):
        s = 0.0
        for j in range(m):
            s += A[i, j] * x[j]
        out[i] = s


@njit(cache=True, nogil=True)
def law_workspace(n):
    """Work arrays of the control laws, allocated once per integration segment and grouped by
    shape (see :func:`srfm_cli.model.taskspace.slow_workspace`): the slow model's six first, then
    13 5-vectors (p_d, p_d', p_d'', e, e', tau, two scratch, the rigid C p_s', the switching
    gains, two eigenvalue scratch, the fast input), 5 5 x 5 matrices (a system, the rigid M,
    M^-1, the eigenvalue scratch M^T M and its copy), a 5 x 1 right-hand side, q_F_bar, the
    fast state and the controller-state rate scratch. :func:`law_views` names them."""
    nf = n - 5
    NN, NV, M5, V5, HFF, RF = slow_workspace(n)
    return (NN, NV, M5, V5, HFF, RF, np.empty((13, 5)), np.empty((5, 5, 5)), np.empty((5, 1)), np.empty(nf),
            np.empty(2 * nf), np.empty(L.SHIFT_STATES))


@njit_noref(inline="always")
def law_views(lw):
    """The named arrays of a :func:`law_workspace` ``lw`` after the slow model's (views): (p_d,
    p_d', p_d'', e, e', tau, a5, v5, A55, b51, Mr, Mr^-1, C_r p_s', kgain, MtM, eA, ed5, ee5,
    q_F_bar, fast state, fast input, controller-state rate scratch)."""
    V, Q, b51 = lw[6], lw[7], lw[8]
    return (V[0], V[1], V[2], V[3], V[4], V[5], V[6], V[7], Q[0], b51, Q[1], Q[2], V[8], V[9], Q[3], Q[4],
            V[10], V[11], lw[9], lw[10], V[12], lw[11])


@njit_noref
def nmpc_input(cp, Minv, a, e, ed, pdd, tau, w, A, b):
    """One-step-ahead NMPC, closed form of eqs 65/77 (docs/model.md):
    G = (Ts^2/2) M^-1, w = e + Ts e' - (Ts^2/2)(M^-1 C p_s' + p_d''),
    tau = -(G^T Qp G + Rp)^-1 G^T Qp w (a symmetric positive definite system, by Cholesky);
    ``a`` = M^-1 C p_s'. ``w`` [5], ``A`` [5 x 5], ``b`` [5 x 1] scratch. Returns False if singular."""
    Ts = cp[L.CP_TS]
    h = 0.5 * Ts * Ts
    for i in range(5):
        w[i] = e[i] + Ts * ed[i] - h * (a[i] + pdd[i])
    for i in range(5):
        for j in range(i, 5):
            s = 0.0
            for kk in range(5):
                s += Minv[kk, i] * cp[L.CP_QP + kk] * Minv[kk, j]
            A[i, j] = h * h * s
            A[j, i] = h * h * s
        A[i, i] += cp[L.CP_RP + i]
        s = 0.0
        for kk in range(5):
            s += Minv[kk, i] * cp[L.CP_QP + kk] * w[kk]
        b[i, 0] = -h * s
    if not cholesky_factor(A):
        return False
    cholesky_solve_factored(A, b)
    for i in range(5):
        tau[i] = b[i, 0]
    return True


@njit_noref
def smc_switching_gain(cp, M, a, Cp, kgain, MtM, eA, ed, ee):
    """k_i = f* + g* + alpha_i into ``kgain`` from the uncertainty bounds of eq 91, in one of two
    forms (``cp[CP_BOUND]``).

    With tau = M_O tau*, the acceleration is p'' = tau* + f + g, f = -M^-1 C p_s' - p_d'',
    g = (M^-1 M_O - I) tau*.

    * relative (the default): stating the uncertainty as ||M_O^-1 dM|| <= pi,
      ||M^-1 M_O|| <= r2 and ||C p_s'|| <= q2 ||C_O p_s'|| gives

          f* = (q2 r2 + 1) ||M_O^-1 C_O p_s'||      (bound on |f - f_hat|)
          g* = r2 pi ||M_O^-1|| tau_max             (||tau*|| <= ||M_O^-1|| tau_max)

    * printed: eq 91 multiplies absolute norms (||dM|| <= pi ||M_O||, ||M^-1|| <= r2 ||M_O^-1||,
      ||C|| <= q2 ||C_O||; the vector C_O p_s' stands for ||C_O|| ||p_s'||, and the printed g*'s
      q2 and triple M_O^-1 are read as the chain ||M^-1|| ||dM|| ||tau*||):

          f* = (q2 r2 + 1) ||M_O^-1|| ||C_O p_s'||
          g* = r2 pi ||M_O^-1|| ||M_O|| ||M_O^-1|| tau_max

      For this robot (cond(M_O) ~ 35 at the Table 2 pose) that raises g* 35-fold to ~1500 and
      puts the boundary-layer pole near -6e3 1/s; the relative form gives g* ~ 44 (pole -182).

    Spectral norms. ``a`` = M_O^-1 C_O p_s', ``Cp`` = C_O p_s'; ``MtM``, ``eA`` [5 x 5], ``ed``,
    ``ee`` [5] scratch.
    """
    for i in range(5):
        for j in range(i, 5):
            s = 0.0
            for kk in range(5):
                s += M[kk, i] * M[kk, j]
            MtM[i, j] = s
            MtM[j, i] = s
    lam_min = spd_min_eigenvalue_ws(MtM, eA, ed, ee)
    nMinv = 1.0 / np.sqrt(lam_min)
    gstar = cp[L.CP_R2] * cp[L.CP_PI] * nMinv * cp[L.CP_TAUMAX]
    na = 0.0
    if int(cp[L.CP_BOUND]) == L.BOUND_PRINTED:
        nM = np.sqrt(sym_max_eigenvalue_ws(MtM, eA, ed, ee))
        gstar *= nM * nMinv
        for i in range(5):
            na += Cp[i] * Cp[i]
        fstar = (cp[L.CP_Q2] * cp[L.CP_R2] + 1.0) * nMinv * np.sqrt(na)
    else:
        for i in range(5):
            na += a[i] * a[i]
        fstar = (cp[L.CP_Q2] * cp[L.CP_R2] + 1.0) * np.sqrt(na)
    for i in range(5):
        kgain[i] = fstar + gstar + cp[L.CP_ALPHA + i]


@njit_noref
def smc_input(cp, M, a, e, ed, pdd, kgain, tau, ts):
    """Sliding mode with boundary layer (eqs 88-92, derived as in docs/model.md):
    sigma = e' + Lambda e, tau* = p_d'' - Lambda e' + M^-1 C p_s' - k sat(sigma / eps_b),
    tau = M tau*, with the switching gains k of :func:`smc_switching_gain`; ``a`` = M^-1 C p_s'."""
    for i in range(5):
        lam = cp[L.CP_LAMBDA + i]
        sigma = ed[i] + lam * e[i]
        x = sigma / cp[L.CP_EPSB + i]
        sat = min(1.0, max(-1.0, x))
        ts[i] = pdd[i] - lam * ed[i] + a[i] - kgain[i] * sat
    _matvec(M, ts, tau)


@njit_noref
def pd_input(cp, M, Cp, e, ed, pdd, tau, v):
    """Computed-torque PD baseline: tau = M (p_d'' - Kd e' - Kp e) + C p_s'."""
    for i in range(5):
        v[i] = pdd[i] - cp[L.CP_KD + i] * ed[i] - cp[L.CP_KP + i] * e[i]
    _matvec(M, v, tau)
    for i in range(5):
        tau[i] += Cp[i]


@njit_noref
def fast_input(cp, p_nom, q, qd, Hr, cr, tau_R, out, qbar, fs, A, b):
    """LQR on the fast subsystem (eqs 93-96): tau_FS = -K fs into ``out``, fs1 = (q_F - q_F_bar)/eps^2,
    fs2 = q_F'/eps, q_F_bar the quasi-steady deflection of eq 49 (from the rigid H, c).
    Returns False if the rigid H_RR is not positive definite."""
    nf = int(cp[L.CP_NF])
    eps = cp[L.CP_EPS]
    if not quasi_steady_from_rigid(p_nom, Hr, cr, tau_R, qbar, A, b):
        return False
    for i in range(nf):
        fs[i] = (q[5 + i] - qbar[i]) / (eps * eps)
        fs[nf + i] = qd[5 + i] / eps
    base = L.CP_KGAIN
    for r in range(5):
        s = 0.0
        for c in range(2 * nf):
            s += cp[base + r * 2 * nf + c] * fs[c]
        out[r] = -s
    return True


@njit_noref
def shift_rate(cp, q, qd, z, dz):
    """The reference-shift fast part's controller states z = [s, s'] (5 + 5) and their rates
    dz = [s', v] with v = s'' = -K [q_F, q_F', s, s'] (K: 5 x (2 nf + 10), see
    :meth:`srfm_cli.controllers.composite.Composite.reference_gain`)."""
    nf = int(cp[L.CP_NF])
    nx = 2 * nf + L.SHIFT_STATES
    base = L.CP_KGAIN
    for r in range(5):
        acc = 0.0
        for c in range(nf):
            acc += cp[base + r * nx + c] * q[5 + c]
            acc += cp[base + r * nx + nf + c] * qd[5 + c]
        for c in range(L.SHIFT_STATES):
            acc += cp[base + r * nx + 2 * nf + c] * z[c]
        dz[5 + r] = -acc
        dz[r] = z[5 + r]


@njit(cache=True, nogil=True)
def control_law(cp, p_nom, t, q, qd, z, u):
    """Composite input u [5] on the nominal model ``p_nom`` with controller states ``z`` (empty
    without a reference-shift fast part), saturated, with freshly allocated work arrays.
    Returns False when the law is singular or its input is not finite."""
    n = q.shape[0]
    lw = law_workspace(n)
    return control_law_ws(cp, p_nom, t, q, qd, z, u, lw[11], k.workspace((n - 5) // 2), lw)


@njit_noref
def control_law_ws(cp, p_nom, t, q, qd, z, u, dz, w, lw):
    """:func:`control_law` with the kernel's work arrays ``w`` and the laws' ``lw``; the rates of
    the controller states go to ``dz``."""
    NN, NV = lw[0], lw[1]
    return control_law_hc(cp, p_nom, t, q, qd, z, u, dz, NN[1], NV[1], NV[2], False, w, lw)


@njit_noref
def control_law_hc(cp, p_nom, t, q, qd, z, u, dz, H, c, f, have_full, w, lw):
    """:func:`control_law_ws` given the nominal full dynamics H, c and elastic forces f at (q, q')
    when ``have_full`` (the integrator evaluates them once for plant and law).

    Fast parts (``cp[CP_LQR]`` on): the paper's (``FAST_PAPER``) adds tau_FS = -K fs to the slow
    input; the reference shift (``FAST_REFERENCE``) makes the slow law track
    p_ref = p_d + s, p_ref' = p_d' + s', p_ref'' = p_d'' + v instead of p_d (:func:`shift_rate`)."""
    kind = int(cp[L.CP_SLOW])
    lqr = cp[L.CP_LQR] != 0.0
    if kind == L.SLOW_NONE and not lqr:
        u[:] = 0.0
        return True
    shift = lqr and int(cp[L.CP_FAST]) == L.FAST_REFERENCE
    paper_fast = lqr and not shift
    (Hr, cr, _H, _c, _f, qr, qdr, _Heff, _ceff, JR, kap, ps, psd, M, Minv, Cp, _S, _HFF, _RF,
     MCp) = slow_views(lw)
    (pd, pd_dot, pd_ddot, e, ed, tau, a5, v5, A55, b51, Mr, Mrinv, Cpr, kgain, MtM, eA, ed5, ee5, qbar, fs,
     tf, _dzs) = law_views(lw)
    coupled = int(cp[L.CP_MODEL]) == L.MODEL_COUPLED
    need_rigid = (not coupled) or paper_fast or kind == L.SLOW_SMC
    if need_rigid:
        if paper_fast:  # the fast part needs the flexible block too
            rigid_dynamics_ws(p_nom, q, qd, Hr, cr, w, qr, qdr)
        else:
            rigid_block(p_nom, q, qd, Hr, cr)
    if not slow_task_model(p_nom, q, qd, coupled, H, c, f, have_full, w, lw, kind == L.SLOW_NMPC):
        u[:] = 0.0
        return False
    # the arm's block of J_R has the determinant L1 L2 sin(theta2): near a straight or folded arm
    # the task-space model is singular in all but name (its inverse grows like 1 / sin(theta2))
    if abs(JR[3, 3] * JR[4, 4] - JR[3, 4] * JR[4, 3]) < SINGULAR_SIN * p_nom[k.P_L1] * p_nom[k.P_L2]:
        u[:] = 0.0
        return False
    quintic(cp[L.CP_TRAJ : L.CP_TRAJ + 12], t, pd, pd_dot, pd_ddot)
    if shift:  # the slow law tracks the shifted reference
        shift_rate(cp, q, qd, z, dz)
        for i in range(5):
            pd[i] += z[i]
            pd_dot[i] += z[5 + i]
            pd_ddot[i] += dz[5 + i]
    for i in range(5):
        e[i] = ps[i] - pd[i]
        ed[i] = psd[i] - pd_dot[i]
    ok = True
    if kind == L.SLOW_NMPC:
        ok = nmpc_input(cp, Minv, MCp, e, ed, pd_ddot, tau, v5, A55, b51)
    elif kind == L.SLOW_SMC:
        # eq 91 bounds the uncertainty of the rigid model M_ORR, C_ORR (eq 76): the gains come
        # from the rigid nominal model whatever model the law inverts (the coupled model's
        # effective inertia has a near-null direction, sigma_min ~ 4e-3 at the Table 2 pose).
        # (MtM is scratch here, so that S keeps the coupled model's factor for the plant.)
        if coupled:
            ok = task_space_form(Hr[:5, :5], cr[:5], JR, kap, Mr, Mrinv, Cpr, MtM, a5, False)
            smc_switching_gain(cp, Mr, a5, Cpr, kgain, MtM, eA, ed5, ee5)
        else:
            smc_switching_gain(cp, M, MCp, Cp, kgain, MtM, eA, ed5, ee5)
        smc_input(cp, M, MCp, e, ed, pd_ddot, kgain, tau, v5)
    elif kind == L.SLOW_PD:
        pd_input(cp, M, Cp, e, ed, pd_ddot, tau, v5)
    else:
        tau[:] = 0.0
    if not ok:
        u[:] = 0.0
        return False
    for i in range(5):
        u[i] = tau[i]
    if paper_fast:
        if not fast_input(cp, p_nom, q, qd, Hr, cr, tau, tf, qbar, fs, A55, b51):
            u[:] = 0.0
            return False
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
