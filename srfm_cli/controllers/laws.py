"""The compiled framework around every slow law: the slow task-space model, the reference (the
quintic, shifted by the reference-shift fast part), the errors, the call of the law, the paper's
fast part, saturation and the checks. The law itself is a compiled function of the signature of
:data:`srfm_cli.controllers.api.LAW_SIGNATURE`, passed in as an argument (a first-class function):
the framework and the integrators are compiled once, and a new or edited law compiles alone.
"""

from __future__ import annotations

import numpy as np

from ..model import kernel as k
from ..model.jit import njit, njit_noref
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

#: what the framework returns (the integrator's status codes of the same numbers)
LAW_OK = 0
LAW_SINGULAR = 1  # the task-space model is singular (straight or folded arm, singular inertia)
LAW_FAILED = 7  # the law returned False, raised, or gave a non-finite input or state rate

#: scratch the law receives (``work``): this many 5 x 5 matrices
LAW_SCRATCH = 6


@njit(cache=True, nogil=True)
def law_workspace(n, nz):
    """Work arrays of the framework and the law, allocated once per integration segment and
    grouped by shape (see :func:`srfm_cli.model.taskspace.slow_workspace`): the slow model's six
    first, then 9 5-vectors (p_d, p_d', p_d'', e, e', tau, the rigid M_r^-1 C_r p_s', the rigid
    C_r p_s', the fast input), 4 5 x 5 matrices (the fast part's scratch, the rigid M_r, its
    scratch M_r^-1 and Cholesky factor), a 5 x 1 right-hand side, q_F_bar, the fast state, the
    controller-state rate scratch (``nz``), the law's scratch (:data:`LAW_SCRATCH` 5 x 5) and
    the measured q and q' under measurement noise (2 x n, see integrator.measured).
    :func:`law_views` names them. What a law reads only on request (M^-1, the rigid model) is
    NaN until computed."""
    nf = n - 5
    NN, NV, M5, V5, HFF, RF = slow_workspace(n)
    M5[3][:, :] = np.nan
    V = np.full((9, 5), np.nan)
    Q = np.full((4, 5, 5), np.nan)
    return (NN, NV, M5, V5, HFF, RF, V, Q, np.empty((5, 1)), np.empty(nf), np.empty(2 * nf), np.zeros(nz),
            np.zeros((LAW_SCRATCH, 5, 5)), np.empty((2, n)))


@njit_noref(inline="always")
def law_views(lw):
    """The named arrays of a :func:`law_workspace` ``lw`` after the slow model's (views): (p_d,
    p_d', p_d'', e, e', tau, a_r, C_r p_s', fast input, A55, M_r, M_r^-1, S_r, b51, q_F_bar,
    fast state, controller-state rate scratch, law scratch)."""
    V, Q = lw[6], lw[7]
    return (V[0], V[1], V[2], V[3], V[4], V[5], V[6], V[7], V[8], Q[0], Q[1], Q[2], Q[3], lw[8], lw[9], lw[10],
            lw[11], lw[12])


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
    base = L.CP_PRM + int(cp[L.CP_NPRM])
    for r in range(5):
        s = 0.0
        for c in range(2 * nf):
            s += cp[base + r * 2 * nf + c] * fs[c]
        out[r] = -s
    return True


@njit_noref
def shift_rate(cp, q, qd, z, dz):
    """The reference-shift fast part's controller states z = [s, s'] (5 + 5, the first ten of the
    controller's states) and their rates dz = [s', v] with v = s'' = -K [q_F, q_F', s, s']
    (K: 5 x (2 nf + 10), see :meth:`srfm_cli.controllers.composite.Composite.reference_gain`)."""
    nf = int(cp[L.CP_NF])
    nx = 2 * nf + L.SHIFT_STATES
    base = L.CP_PRM + int(cp[L.CP_NPRM])
    for r in range(5):
        acc = 0.0
        for c in range(nf):
            acc += cp[base + r * nx + c] * q[5 + c]
            acc += cp[base + r * nx + nf + c] * qd[5 + c]
        for c in range(L.SHIFT_STATES):
            acc += cp[base + r * nx + 2 * nf + c] * z[c]
        dz[5 + r] = -acc
        dz[r] = z[5 + r]


@njit_noref(inline="always")
def shifts_reference(cp):
    """Whether the fast part is the reference shift (whose ten states come first in z)."""
    return cp[L.CP_LQR] != 0.0 and int(cp[L.CP_FAST]) == L.FAST_REFERENCE


@njit(cache=True, nogil=True)
def control_law(cp, law, p_nom, t, q, qd, z, u):
    """Composite input u [5] on the nominal model ``p_nom`` with controller states ``z``, saturated,
    with freshly allocated work arrays. Returns a status (:data:`LAW_OK`, :data:`LAW_SINGULAR`,
    :data:`LAW_FAILED`)."""
    n = q.shape[0]
    lw = law_workspace(n, z.shape[0])
    return control_law_ws(cp, law, p_nom, t, q, qd, z, u, lw[11], k.workspace((n - 5) // 2), lw)


@njit(cache=True, nogil=True)
def law_arguments(cp, p_nom, t, q, qd, z):
    """What the framework hands the law at (t, q, q', z), freshly allocated, for a call of the law
    from Python (``srfm validate``'s smoke call): (status, M, M^-1, C p_s', a, J_R, M_r, C_r p_s',
    a_r, e, e', p_ref'', the law's own states)."""
    n = q.shape[0]
    lw = law_workspace(n, z.shape[0])
    dz = lw[11]
    st = framework_prelude(cp, p_nom, t, q, qd, z, dz, lw[0][1], lw[1][1], lw[1][2], False,
                           k.workspace((n - 5) // 2), lw)
    (_Hr, _cr, _H, _c, _f, _qr, _qdr, _Heff, _ceff, JR, _kap, _ps, _psd, M, Minv, Cp, _S, _HFF, _RF,
     MCp) = slow_views(lw)
    (_pd, _pd_dot, pd_ddot, e, ed, _tau, ar, Cpr, _tf, _A55, Mr, _Mrinv, _Sr, _b51, _qbar, _fs, _dzs,
     _W) = law_views(lw)
    rigid = int(cp[L.CP_MODEL]) == L.MODEL_RIGID
    nsh = L.SHIFT_STATES if shifts_reference(cp) else 0
    zl = z[nsh : nsh + int(cp[L.CP_NZL])].copy()
    return (st, M.copy(), Minv.copy(), Cp.copy(), MCp.copy(), JR.copy(), (M if rigid else Mr).copy(),
            (Cp if rigid else Cpr).copy(), (MCp if rigid else ar).copy(), e.copy(), ed.copy(), pd_ddot.copy(), zl)


@njit_noref
def control_law_ws(cp, law, p_nom, t, q, qd, z, u, dz, w, lw):
    """:func:`control_law` with the kernel's work arrays ``w`` and the laws' ``lw``; the rates of
    the controller states go to ``dz``."""
    NN, NV = lw[0], lw[1]
    return control_law_hc(cp, law, p_nom, t, q, qd, z, u, dz, NN[1], NV[1], NV[2], False, w, lw)


@njit_noref(inline="always")  # (a call level that passes the work arrays costs ~5% of a run)
def framework_prelude(cp, p_nom, t, q, qd, z, dz, H, c, f, have_full, w, lw):
    """Everything before the law: the rigid model where needed, the slow task model (M, C p_s',
    a = M^-1 C p_s', J_R; M^-1 on request), the singularity check, the reference p_d (+ the shift
    s and its rates into ``dz``), the errors e, e'. Returns a status."""
    lqr = cp[L.CP_LQR] != 0.0
    shift = shifts_reference(cp)
    paper_fast = lqr and not shift
    (Hr, cr, _H, _c, _f, qr, qdr, _Heff, _ceff, JR, kap, ps, psd, M, Minv, Cp, _S, _HFF, _RF,
     MCp) = slow_views(lw)
    (pd, pd_dot, pd_ddot, e, ed, _tau, ar, Cpr, _tf, _A55, Mr, Mrinv, Sr, _b51, _qbar, _fs, _dzs,
     _W) = law_views(lw)
    coupled = int(cp[L.CP_MODEL]) == L.MODEL_COUPLED
    rigid_law = coupled and cp[L.CP_RIGID] != 0.0
    need_rigid = (not coupled) or paper_fast or rigid_law
    if need_rigid:
        if paper_fast:  # the fast part needs the flexible block too
            rigid_dynamics_ws(p_nom, q, qd, Hr, cr, w, qr, qdr)
        else:
            rigid_block(p_nom, q, qd, Hr, cr)
    if not slow_task_model(p_nom, q, qd, coupled, H, c, f, have_full, w, lw, cp[L.CP_INVERSE] != 0.0):
        return LAW_SINGULAR
    # the arm's block of J_R has the determinant L1 L2 sin(theta2): near a straight or folded arm
    # the task-space model is singular in all but name (its inverse grows like 1 / sin(theta2))
    if abs(JR[3, 3] * JR[4, 4] - JR[3, 4] * JR[4, 3]) < SINGULAR_SIN * p_nom[k.P_L1] * p_nom[k.P_L2]:
        return LAW_SINGULAR
    if rigid_law:  # the rigid nominal model of the same pose, for a law that asks for it
        if not task_space_form(Hr[:5, :5], cr[:5], JR, kap, Mr, Mrinv, Cpr, Sr, ar, False):
            return LAW_SINGULAR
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
    return LAW_OK


@njit_noref
def control_law_hc(cp, law, p_nom, t, q, qd, z, u, dz, H, c, f, have_full, w, lw):
    """:func:`control_law_ws` given the nominal full dynamics H, c and elastic forces f at (q, q')
    when ``have_full`` (the integrator evaluates them once for plant and law).

    Fast parts (``cp[CP_LQR]`` on): the paper's (``FAST_PAPER``) adds tau_FS = -K fs to the slow
    input; the reference shift (``FAST_REFERENCE``) makes the slow law track
    p_ref = p_d + s, p_ref' = p_d' + s', p_ref'' = p_d'' + v instead of p_d (:func:`shift_rate`).
    Controller states z = [s, s' (10, with the reference shift)] + the law's own."""
    has_law = cp[L.CP_LAW] != 0.0
    lqr = cp[L.CP_LQR] != 0.0
    if not has_law and not lqr:
        u[:] = 0.0
        return LAW_OK
    st = framework_prelude(cp, p_nom, t, q, qd, z, dz, H, c, f, have_full, w, lw)
    if st != LAW_OK:
        u[:] = 0.0
        return st
    shift = shifts_reference(cp)
    (Hr, cr, _H, _c, _f, _qr, _qdr, _Heff, _ceff, JR, _kap, _ps, _psd, M, Minv, Cp, _S, _HFF, _RF,
     MCp) = slow_views(lw)
    (_pd, _pd_dot, pd_ddot, e, ed, tau, ar, Cpr, tf, A55, Mr, _Mrinv, _Sr, b51, qbar, fs, _dzs,
     W) = law_views(lw)
    if has_law:
        nsh = L.SHIFT_STATES if shift else 0
        nzl = int(cp[L.CP_NZL])
        prm = cp[L.CP_PRM : L.CP_PRM + int(cp[L.CP_NPRM])]
        zl = z[nsh : nsh + nzl]
        dzl = dz[nsh : nsh + nzl]
        if int(cp[L.CP_MODEL]) == L.MODEL_RIGID:
            ok = law(t, q, qd, zl, M, Minv, Cp, MCp, JR, M, Cp, MCp, e, ed, pd_ddot, prm, tau, dzl, W)
        else:
            ok = law(t, q, qd, zl, M, Minv, Cp, MCp, JR, Mr, Cpr, ar, e, ed, pd_ddot, prm, tau, dzl, W)
        if not ok:
            u[:] = 0.0
            return LAW_FAILED
        for j in range(nzl):
            if not np.isfinite(dzl[j]):
                u[:] = 0.0
                return LAW_FAILED
    else:
        tau[:] = 0.0
    for i in range(5):
        u[i] = tau[i]
    if lqr and not shift:
        if not fast_input(cp, p_nom, q, qd, Hr, cr, tau, tf, qbar, fs, A55, b51):
            u[:] = 0.0
            return LAW_SINGULAR
        for i in range(5):
            u[i] += tf[i]
    for i in range(5):
        lim = cp[L.CP_SAT + i]
        if u[i] > lim:
            u[i] = lim
        elif u[i] < -lim:
            u[i] = -lim
        if not np.isfinite(u[i]):  # (an infinite input under a limit is the limit)
            u[:] = 0.0
            return LAW_FAILED
    return LAW_OK
