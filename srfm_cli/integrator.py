"""Closed-loop integration of the flexible plant: the compiled right-hand side (plant and
control law together), compiled explicit embedded Runge-Kutta pairs (Dormand-Prince 8(5,3),
the default, and 5(4)) with error control, exact breakpoints and Hairer's stiffness detection,
and the finite-difference Jacobian that the compiled Radau IIA of :mod:`srfm_cli.radau` uses
for loops that are stiff.

Exogenous inputs, packed after the controller in ``cp`` (set up by :mod:`srfm_cli.simulate`):
measurement noise on the q and q' the law sees (a table of samples, interpolated linearly),
and a disturbance force and torque on the base, which acts on the plant (and in the audit's
work and impulse) but is not known to the law.

State y = [q (n), q' (n), z (nz), aux (5)]: z the controller's own states (the reference-shift
fast part's z = [s, s'] (10) when it is on, then the law's own), aux the audit quadratures
aux = [work of the inputs, energy dissipated by modal damping, int Fx, int Fy,
int (tau_b + xb Fy - yb Fx)] [J, J, N s, N s, N m s]. n = 5 + 2N comes from the packed
parameters (``p[P_N]``), nz = len(y) - 2 n - 5. Error control, stiffness detection and the
divergence check cover q, q' and z; the quadratures follow and feed nothing back.
"""

from __future__ import annotations

import numpy as np

from .controllers import layout as L
from .controllers.laws import LAW_OK, control_law_hc, control_law_ws, law_workspace, shift_rate, shifts_reference
from .model import kernel as k
from .model.jit import njit, njit_noref
from .model.taskspace import slow_factor_solve

NAUX = 5

ST_OK = 0
ST_LAW_SINGULAR = 1
ST_INERTIA = 2
ST_BUDGET = 3
ST_UNDERFLOW = 4
ST_DIVERGED = 5
ST_STIFF = 6
ST_LAW_FAILED = 7  # = laws.LAW_FAILED

STATUS_TEXT = {
    ST_OK: "ok",
    ST_LAW_SINGULAR: ("the control law's task-space model is singular (a straight or folded arm, |sin theta2| < 0.01, "
                      "or a singular inertia)"),
    ST_INERTIA: "the mass matrix lost positive definiteness (non-finite state)",
    ST_BUDGET: "the integrator ran out of its step budget (scenario.max_steps)",
    ST_UNDERFLOW: "the integrator's step size fell below round-off",
    ST_DIVERGED: "the state left the divergence bounds (scenario.divergence_bound) or became non-finite",
    ST_STIFF: (
        "the closed loop is stiff: the explicit step collapsed to its stability limit; "
        "set scenario.method = \"auto\" (the default) or \"radau\" (or a control_period > 0)"
    ),
    ST_LAW_FAILED: "the control law failed: it returned False, raised, or gave a non-finite input or state rate",
}


@njit_noref(inline="always")
def coordinates(p):
    """n = 5 + 2N, the number of generalized coordinates of the packed parameters ``p``."""
    return 5 + 2 * int(p[k.P_N])


@njit_noref(inline="always")
def measured(cp, t, q, qd, lw):
    """The q and q' the law sees at t: themselves, or with the noise of the table at
    ``o = cp[CP_NOISE]``: cp[o] the sample interval, cp[o + 1] the number of samples m, then m
    rows of 2n values (q's noise, then q''s), interpolated linearly (held past the last), into
    the laws' work array ``lw[13]``."""
    o = int(cp[L.CP_NOISE])
    if o == 0:
        return q, qd
    n = q.shape[0]
    dt, m = cp[o], int(cp[o + 1])
    x = t / dt
    i = min(max(int(np.floor(x)), 0), m - 2)
    f = min(max(x - i, 0.0), 1.0)
    a = o + 2 + i * 2 * n
    b = a + 2 * n
    qm, qdm = lw[13][0], lw[13][1]
    for j in range(n):
        qm[j] = q[j] + (1.0 - f) * cp[a + j] + f * cp[b + j]
        qdm[j] = qd[j] + (1.0 - f) * cp[a + n + j] + f * cp[b + n + j]
    return qm, qdm


@njit_noref(inline="always")
def disturbance_at(cp, t, j):
    """The base disturbance's component ``j`` (Fx, Fy, tau_b) at t: at ``o = cp[CP_DIST]``,
    [t_start, t_stop, frequency, Fx, Fy, tau_b]; constant in [t_start, t_stop) at frequency 0,
    else times sin(2 pi f (t - t_start)); zero outside."""
    o = int(cp[L.CP_DIST])
    if o == 0 or t < cp[o] or t >= cp[o + 1]:
        return 0.0
    f = cp[o + 2]
    return cp[o + 3 + j] * (1.0 if f == 0.0 else np.sin(2.0 * np.pi * f * (t - cp[o])))


@njit(cache=True, nogil=True)
def rhs(t, y, pp, cp, law, pn, active, hold, u_hold, dy, u):
    """dy/dt of the closed loop with freshly allocated work arrays; returns a status code."""
    n = coordinates(pp)
    return rhs_ws(t, y, pp, cp, law, pn, active, hold, u_hold, dy, u, k.workspace((n - 5) // 2),
                  law_workspace(n, y.shape[0] - 2 * n - NAUX),
                  np.zeros(n), np.empty(n))


@njit_noref
def rhs_ws(t, y, pp, cp, law, pn, active, hold, u_hold, dy, u, w, lw, tau, qdd):
    """dy/dt of the closed loop; ``w`` the kernel's and ``lw`` the laws' work arrays, ``tau``
    (zeros on the flexible rows) and ``qdd`` scratch vectors. Returns a status code (0 ok)."""
    n = coordinates(pp)
    a = y.shape[0] - NAUX  # the audit quadratures
    q = y[:n]
    qd = y[n : 2 * n]
    z = y[2 * n : a]
    dz = dy[2 * n : a]
    # the base disturbance (once: the plant's forces and the audit's work and impulse)
    d0, d1, d2 = disturbance_at(cp, t, 0), disturbance_at(cp, t, 1), disturbance_at(cp, t, 2)
    if active and not hold and cp[L.CP_SHARE] != 0.0:
        # one evaluation of the dynamics serves law and plant (mass-linearity, see simulate):
        # the plant's H, c are the nominal ones when s = 1 (no uncertainty), s H and s c before
        # the capture (q'' = H^-1 (tau - s c - f) / s), and k.scale_plant's after it. In the
        # first two cases the coupled slow model has factored H already (slow_factor_solve).
        Hn, E, cn, fn, rhs_, eh, fp = w[6][0], w[6][1], w[7][0], w[7][1], w[7][2], w[7][3], w[7][4]  # kernel.workspace
        sc = pp[k.P_MB] / pn[k.P_MB]
        with_object = sc != 1.0 and (pn[k.P_MO] != 0.0 or pn[k.P_IO] != 0.0)
        k.mass_bias_ws(pn, q, qd, Hn, cn, w)
        if with_object:  # the law may evaluate other geometry in w
            k.payload_rows(w, E, eh)
        k.elastic_forces(pn, q, qd, fn)
        st = control_law_hc(cp, law, pn, t, q, qd, z, u, dz, Hn, cn, fn, True, w, lw)
        if st != LAW_OK:
            return st
        k.elastic_forces(pp, q, qd, fp)
        scale = sc
        if with_object:
            k.scale_plant(pn, sc, Hn, cn, E, eh)
            scale = 1.0
        for i in range(n):
            rhs_[i] = (u[i] if i < 5 else 0.0) - scale * cn[i] - fp[i]
        rhs_[0] += d0
        rhs_[1] += d1
        rhs_[2] += d2
        if with_object:
            if not k.cholesky_solve(Hn, rhs_, qdd):
                return ST_INERTIA
        else:
            slow_factor_solve(lw, rhs_, qdd)
            if sc != 1.0:
                for i in range(n):
                    qdd[i] /= sc
    else:
        if active:
            qm, qdm = measured(cp, t, q, qd, lw)
            if hold:  # the input is held, and the rates of the law's states; the reference shift evolves
                held_input(cp, qm, qdm, z, u_hold, u, dz)
            else:
                st = control_law_ws(cp, law, pn, t, qm, qdm, z, u, dz, w, lw)
                if st != LAW_OK:
                    return st
        else:
            u[:] = 0.0
            dz[:] = 0.0  # no control: the controller's states are frozen
        for i in range(5):
            tau[i] = u[i]
        tau[0] += d0
        tau[1] += d1
        tau[2] += d2
        if not k.accel_ws(pp, q, qd, tau, qdd, w):
            return ST_INERTIA
    for i in range(n):
        dy[i] = qd[i]
        dy[n + i] = qdd[i]
    power = d0 * qd[0] + d1 * qd[1] + d2 * qd[2]  # (the audit: the work of every external force)
    for i in range(5):
        power += u[i] * qd[i]
    N = (n - 5) // 2
    od = k.offsets(N)[11]
    diss = 0.0
    for j in range(2 * N):
        diss += pp[od + j] * qd[5 + j] * qd[5 + j]
    dy[a] = power
    dy[a + 1] = diss
    fx, fy = u[0] + d0, u[1] + d1
    dy[a + 2] = fx
    dy[a + 3] = fy
    dy[a + 4] = u[2] + d2 + q[0] * fy - q[1] * fx
    return ST_OK


@njit_noref
def held_input(cp, q, qd, z, u_hold, u, dz):
    """Under a zero-order hold: the held input u = u_hold[:5], the held rates of the law's own
    states (u_hold[5:], sampled with the input), and the reference shift's rates, which evolve
    continuously."""
    for i in range(5):
        u[i] = u_hold[i]
    nsh = 0
    if shifts_reference(cp):
        shift_rate(cp, q, qd, z, dz)
        nsh = 10
    for j in range(u_hold.shape[0] - 5):
        dz[nsh + j] = u_hold[5 + j]


@njit_noref
def input_at(t, y, cp, law, pn, active, hold, u_hold, u, w, lw):
    """The input alone at (t, y), what a record between steps stores (no plant solve; no
    evaluation at all without an active law). Returns a status code."""
    if not active:
        u[:] = 0.0
    elif hold:
        for i in range(5):
            u[i] = u_hold[i]
    else:
        return sample_law(t, y, cp, law, pn, u, w, lw)
    return ST_OK


@njit_noref
def sample_law(t, y, cp, law, pn, u, w, lw):
    """The law's input u[:5] at (t, y) alone: a record's input, or a zero-order-hold sample,
    which also takes the rates of the law's own states into u[5:] (when u has room for them).
    Returns a status code."""
    n = coordinates(pn)
    dz = lw[11]
    qm, qdm = measured(cp, t, y[:n], y[n : 2 * n], lw)
    st = control_law_ws(cp, law, pn, t, qm, qdm, y[2 * n : y.shape[0] - NAUX], u, dz, w, lw)
    if st == ST_OK and u.shape[0] > 5:
        nsh = dz.shape[0] - (u.shape[0] - 5)
        for j in range(u.shape[0] - 5):
            u[5 + j] = dz[nsh + j]
    return st


@njit_noref
def segment_start(t, y, pp, cp, law, pn, active, hold, u_hold, f, u, w, lw, tau, qdd, rec_t, Y, U, ri, counters):
    """The first evaluation of an integration segment (f, and the input u at t) and the record at
    t if one falls there. Returns (status, next record index)."""
    st = rhs_ws(t, y, pp, cp, law, pn, active, hold, u_hold, f, u, w, lw, tau, qdd)
    counters[0] += 1
    if st != ST_OK:
        return st, ri
    if ri < rec_t.shape[0] and abs(rec_t[ri] - t) <= 1e-12 * max(1.0, abs(t)):
        ri = store_record(Y, U, ri, y, u)
    return ST_OK, ri


@njit_noref(inline="always")
def first_failure(st, new):
    """``st`` unless it is ok, else ``new``: status codes are small integers, not flags (1 | 2 would
    read as 3), so of several evaluations the first failure is the one reported."""
    return st if st != ST_OK else new


@njit_noref
def hold_start(t, y, cp, law, pn, active, control_period, sample_origin, fresh, u_hold, w, lw):
    """Start (``fresh``: a new segment, whose first sample is taken at t into ``u_hold``) or
    continue (after a change of method mid-segment, ``u_hold`` as it is) a zero-order hold with
    sample instants ``sample_origin`` + k Tc. Returns (status, index of the next sample after t)."""
    if control_period <= 0.0:
        return ST_OK, 1
    nsample = int(np.floor((t - sample_origin) / control_period + 1e-9)) + 1
    if fresh and active:
        return sample_law(t, y, cp, law, pn, u_hold, w, lw), nsample
    return ST_OK, nsample


@njit_noref
def store_record(Y, U, ri, yv, u):
    """Record ri holds the state ``yv`` and the input ``u``; returns the next record index."""
    for c in range(yv.shape[0]):
        Y[ri, c] = yv[c]
    for c in range(5):
        U[ri, c] = u[c]
    return ri + 1


@njit_noref
def record_between_steps(rec_t, ri, yv, cp, law, pn, active, hold, u_hold, u, w, lw, Y, U):
    """Record ri from a step's dense output ``yv``: its input (the law alone) and the store.
    Returns (status, next record index)."""
    st = input_at(rec_t[ri], yv, cp, law, pn, active, hold, u_hold, u, w, lw)
    return st, store_record(Y, U, ri, yv, u)


@njit_noref
def step_end(t, t1, tiny, y, f, u_end, rec_t, ri, Y, U, control_period, sample_origin, nsample,
             pp, cp, law, pn, active, hold, u_hold, w, lw, tau, qdd, counters):
    """After an accepted step that ends at t with derivative ``f`` and input ``u_end``: a new
    zero-order-hold sample if t is the next sample instant (the derivative and the input at t
    then change), and the record at t if one falls there (the segment's own end is recorded by
    the next one). Returns (status, next record index, next sample index, resampled)."""
    resampled = False
    if control_period > 0.0 and abs(t - (sample_origin + nsample * control_period)) <= tiny and t1 - t > tiny:
        nsample += 1
        resampled = True
        if active:
            st = sample_law(t, y, cp, law, pn, u_hold, w, lw)
            if st != ST_OK:
                return st, ri, nsample, resampled
        st = rhs_ws(t, y, pp, cp, law, pn, active, hold, u_hold, f, u_end, w, lw, tau, qdd)
        counters[0] += 1
        if st != ST_OK:
            return st, ri, nsample, resampled
    if ri < rec_t.shape[0] and abs(rec_t[ri] - t) <= tiny and t1 - t > tiny:
        ri = store_record(Y, U, ri, y, u_end)
    return ST_OK, ri, nsample, resampled


@njit_noref(inline="always")
def initial_step(hmax, t0, t1):
    """The first step of a segment [s]: 0.1 ms, or less when dt or the segment is shorter."""
    return min(hmax, 1e-4, t1 - t0)


def _tableaus():
    """Explicit embedded pairs (A, B, C, E5, E3, step-size exponent and its stabilising beta,
    stiffness threshold, dense output, extended A, C and the interpolant's D): Dormand-Prince
    5(4) and Dormand-Prince 8(5,3) with its 7th-order dense output, scipy's coefficients
    (:mod:`srfm_cli.tableau_data`, generated from scipy.integrate);
    step-size control and beta = 0.04 as in Hairer's DOPRI5 and DOP853 codes (Hairer, Norsett
    and Wanner)."""
    from . import tableau_data as tb

    def arr(x):
        return np.ascontiguousarray(np.array(x, dtype=float))

    s5 = len(tb.DP5_B)
    dp5 = (
        arr(tb.DP5_A), arr(tb.DP5_B), arr(tb.DP5_C), arr(tb.DP5_E),
        np.zeros(s5 + 1), 0.2 - 0.75 * 0.04, 0.04, 3.25, False, np.zeros((1, 1)), np.zeros(1), np.zeros((1, 1)),
    )
    s8 = tb.DP8_STAGES
    A8, C8 = arr(tb.DP8_A), arr(tb.DP8_C)
    dp8 = (
        np.ascontiguousarray(A8[:s8, :s8]), arr(tb.DP8_B), np.ascontiguousarray(C8[:s8]), arr(tb.DP8_E5),
        arr(tb.DP8_E3), 1.0 / 8.0 - 0.2 * 0.04, 0.04, 6.1, True, A8, C8, arr(tb.DP8_D),
    )
    return {"dopri5": dp5, "dop853": dp8}


TABLEAUS = _tableaus()


@njit_noref
def _bad(y, bound):
    for i in range(y.shape[0] - NAUX):
        v = y[i]
        if not np.isfinite(v) or abs(v) > bound:
            return True
    return False


@njit_noref
def _stage_state(y, K, A, s, h, out):
    """out = y + h sum_{j < s} A[s, j] K[j]: the state at which stage s is evaluated."""
    for i in range(y.shape[0]):
        acc = 0.0
        for j in range(s):
            acc += A[s, j] * K[j, i]
        out[i] = y[i] + h * acc


@njit(cache=True, nogil=True)
def rk_segment(pp, cp, law, pn, active, control_period, sample_origin, fresh, u_hold, y0, t0, t1, rec_t, Y, U, rec_i0,
               rtol, atol, hmax, max_steps, bound, counters, A, B, C, E5, E3, expo, beta, stiff_limit,
               dense, AX, CX, D):
    """Integrate the closed loop over [t0, t1] with an explicit embedded Runge-Kutta pair and
    store the state and input at every record time in ``rec_t`` (from index ``rec_i0``) in [t0, t1).

    Error control on q, q' and the controller states (rms norm, scale atol + rtol |y|; for the
    8(5,3) pair the combined 5th/3rd-order estimate of Hairer's DOP853); the audit quadratures
    follow. ``control_period`` > 0 holds the input (zero-order hold, in ``u_hold``) between
    samples ``sample_origin`` + k Tc, the first taken at t0 when ``fresh`` (see
    :func:`hold_start`); sample instants are exact breakpoints, and so are record instants unless ``dense``: DOP853's
    7th-order interpolant then gives the recorded states (at 3 extra evaluations per step
    that holds record instants and one per record for its input), except that a step whose
    last 20%, or the next 10% beyond it, holds a record instant ends there instead (the
    state and input at the step's end are recorded as they are). Step sizes: Hairer's
    stabilised control with ``beta``, no increase right after a rejected step. Stiffness
    detection after Hairer: when h |lambda| estimated from the last two stages at c = 1 exceeds
    ``stiff_limit`` 15 times without 6 calm steps between, the run stops as stiff. Only steps
    shorter than ``hmax / 4`` that no breakpoint cut short take part: a stability limit above a
    quarter of the largest step costs at most four times the steps the run takes anyway, less
    than the implicit method would, and the test misfires there (its estimate is a Rayleigh
    quotient of the Jacobian, which for the high-gain loops is far from normal: ||J|| ~ 9e4 1/s
    against eigenvalues below 160 1/s for the reference-shift NMPC, whose steps near 0.02 s
    then read as stiff).
    ``max_steps``: the most step attempts (accepted and rejected) of this call.
    counters: [rhs evaluations, accepted steps, rejected steps] (accumulated).
    Returns (status, t reached, y, next record index).
    """
    ny = y0.shape[0]
    n = coordinates(pp)
    nerr = ny - NAUX
    ns_ = B.shape[0]
    y = y0.copy()
    t = t0
    hold = control_period > 0.0
    u = np.zeros(5)
    u_end = np.zeros(5)
    w = k.workspace((n - 5) // 2)
    lw = law_workspace(n, ny - 2 * n - NAUX)
    st, nsample = hold_start(t, y, cp, law, pn, active, control_period, sample_origin, fresh, u_hold, w, lw)
    if st != ST_OK:
        return st, t, y, rec_i0
    tau_ws = np.zeros(n)
    qdd_ws = np.empty(n)
    K = np.empty((max(ns_ + 1, AX.shape[0]), ny))
    F = np.empty((D.shape[0] + 3, ny))
    yi = np.empty(ny)
    yt = np.empty(ny)
    ylast = np.empty(ny)
    ynew = np.empty(ny)
    fk = np.empty(ny)
    st, ri = segment_start(t, y, pp, cp, law, pn, active, hold, u_hold, fk, u, w, lw, tau_ws, qdd_ws,
                           rec_t, Y, U, rec_i0, counters)
    if st != ST_OK:
        return st, t, y, rec_i0
    nrec = rec_t.shape[0]
    h = initial_step(hmax, t0, t1)
    iasti = 0
    nonsti = 0
    facold = 1e-4
    rejected = False  # the last step attempt was rejected
    steps = 0
    tiny = 1e-12 * max(1.0, abs(t1))
    while t1 - t > tiny:
        target = t1
        if ri < nrec and rec_t[ri] < target:
            d = rec_t[ri] - t
            # land on the record instant: always when there is no interpolant; with one,
            # when the instant lies in the last 20% of the step or at most 10% beyond it.
            # Break-even: a step shortened to d costs 12 evaluations per d, a full step h with
            # the interpolant 15 per h. (Landing from half the step on, as before, halved the
            # dt-capped steps of the controlled runs: 14-16% more evaluations there, 12% fewer
            # in `none`, whose steps at their accuracy limit are rejected more often.)
            if not dense or (0.8 * h <= d <= min(1.1 * h, hmax) + tiny):
                target = rec_t[ri]
                if dense and h < d:
                    h = d
        if hold:
            ts = sample_origin + nsample * control_period
            if ts < target:
                target = ts
        land = False
        h_prop = h
        if t + h >= target - tiny:
            h = target - t
            land = True
        if h < 1e-14 * max(1.0, abs(t)):
            return ST_UNDERFLOW, t, y, ri
        steps += 1
        if steps > max_steps:
            return ST_BUDGET, t, y, ri
        for i in range(ny):
            K[0, i] = fk[i]
        st = ST_OK
        for s in range(1, ns_):
            _stage_state(y, K, A, s, h, yt)
            st = first_failure(st, rhs_ws(t + C[s] * h, yt, pp, cp, law, pn, active, hold, u_hold, K[s], u, w, lw,
                                          tau_ws, qdd_ws))
            if s == ns_ - 1:
                for i in range(ny):
                    ylast[i] = yt[i]
        for i in range(ny):
            acc = 0.0
            for j in range(ns_):
                acc += B[j] * K[j, i]
            ynew[i] = y[i] + h * acc
        st = first_failure(st, rhs_ws(t + h, ynew, pp, cp, law, pn, active, hold, u_hold, K[ns_], u, w, lw, tau_ws, qdd_ws))
        counters[0] += ns_
        for i in range(5):
            u_end[i] = u[i]  # the input at the step's end (the first stage of the next step)
        if st != ST_OK:
            # a failed stage is treated as a too-large step first
            if h > 1e-10:
                h *= 0.25
                counters[2] += 1
                rejected = True
                continue
            return ST_DIVERGED if _bad(ynew, bound) else st, t, y, ri
        e5 = 0.0
        e3 = 0.0
        for i in range(nerr):
            sc = atol + rtol * max(abs(y[i]), abs(ynew[i]))
            a5 = 0.0
            a3 = 0.0
            for j in range(ns_ + 1):
                a5 += E5[j] * K[j, i]
                a3 += E3[j] * K[j, i]
            e5 += (a5 / sc) ** 2
            e3 += (a3 / sc) ** 2
        if e5 == 0.0 and e3 == 0.0:
            err = 0.0
        else:
            err = h * e5 / np.sqrt((e5 + 0.01 * e3) * nerr)
        if not np.isfinite(err):
            err = 1e10
        if err <= 1.0:
            num = 0.0
            den = 0.0
            for i in range(nerr):
                num += (K[ns_, i] - K[ns_ - 1, i]) ** 2
                den += (ynew[i] - ylast[i]) ** 2
            if den > 0.0 and not land and h < 0.25 * hmax:
                if h * np.sqrt(num / den) > stiff_limit:
                    nonsti = 0
                    iasti += 1
                    if iasti >= 15:
                        return ST_STIFF, t, y, ri
                else:
                    nonsti += 1
                    if nonsti >= 6:
                        iasti = 0
            t_new = target if land else t + h
            if dense and ri < nrec and rec_t[ri] < t_new - tiny:
                # extra stages and the interpolant of the accepted step (scipy's DOP853 layout)
                for s in range(ns_ + 1, AX.shape[0]):
                    _stage_state(y, K, AX, s, h, yt)
                    st = first_failure(st, rhs_ws(t + CX[s] * h, yt, pp, cp, law, pn, active, hold, u_hold, K[s], u, w,
                                                  lw, tau_ws, qdd_ws))
                    counters[0] += 1
                for i in range(ny):
                    dyi = ynew[i] - y[i]
                    F[0, i] = dyi
                    F[1, i] = h * K[0, i] - dyi
                    F[2, i] = 2.0 * dyi - h * (K[ns_, i] + K[0, i])
                    for r in range(D.shape[0]):
                        acc = 0.0
                        for j in range(D.shape[1]):
                            acc += D[r, j] * K[j, i]
                        F[3 + r, i] = h * acc
                while ri < nrec and rec_t[ri] < t_new - tiny:
                    x = (rec_t[ri] - t) / h
                    for i in range(ny):
                        v = 0.0
                        for m in range(F.shape[0]):
                            v += F[F.shape[0] - 1 - m, i]
                            v *= x if m % 2 == 0 else 1.0 - x
                        yi[i] = v + y[i]
                    sr, ri = record_between_steps(rec_t, ri, yi, cp, law, pn, active, hold, u_hold, u, w, lw, Y, U)
                    st = first_failure(st, sr)
                if st != ST_OK:
                    return st, t, y, ri
            t = t_new
            for i in range(ny):
                y[i] = ynew[i]
                fk[i] = K[ns_, i]
            counters[1] += 1
            if _bad(y, bound):
                return ST_DIVERGED, t, y, ri
            # stabilised (PI) step-size control of Hairer's DOPRI5/DOP853: fewer rejections
            fac = 0.9 * err ** (-expo) * facold ** beta if err > 0.0 else 5.0
            facold = max(err, 1e-4)
            hn = h * min(5.0, max(0.2, fac))
            if rejected:  # no increase right after a rejection (Hairer's DOP853)
                hn = min(hn, h)
            rejected = False
            st, ri, nsample, _ = step_end(t, t1, tiny, y, fk, u_end, rec_t, ri, Y, U, control_period, sample_origin,
                                          nsample, pp, cp, law, pn, active, hold, u_hold, w, lw, tau_ws, qdd_ws, counters)
            if st != ST_OK:
                return st, t, y, ri
            if land and err < 1.0:  # keep the step the error estimate allowed before the breakpoint cut it
                hn = max(hn, h_prop)
            h = min(hn, hmax)
        else:
            counters[2] += 1
            rejected = True
            h = h * max(0.2, 0.9 * err ** (-expo))
    return ST_OK, t1, y, ri


@njit(cache=True, nogil=True)
def rhs_vector(t, y, pp, cp, law, pn, active, hold, u_hold):
    """(dy/dt as a new array, the input, the status), for callers in Python (the record at the
    final instant; scipy's integrators in the tests)."""
    dy = np.empty(y.shape[0])
    u = np.zeros(5)
    st = rhs(t, y, pp, cp, law, pn, active, hold, u_hold, dy, u)
    return dy, u, st


@njit_noref
def fd_jacobian(t, y, f0, pp, cp, law, pn, active, hold, u_hold, J, yy, dp, u, w, lw, tau, qdd):
    """Forward-difference Jacobian of the closed-loop right-hand side into J (f0 = f(t, y));
    the quadrature columns are zero. Returns the number of evaluations."""
    ny = y.shape[0]
    for i in range(ny):
        yy[i] = y[i]
    for j in range(ny - NAUX):
        h = 1.5e-8 * max(1.0, abs(y[j]))
        yy[j] = y[j] + h
        rhs_ws(t, yy, pp, cp, law, pn, active, hold, u_hold, dp, u, w, lw, tau, qdd)
        yy[j] = y[j]
        for i in range(ny):
            J[i, j] = (dp[i] - f0[i]) / h
    for j in range(ny - NAUX, ny):
        for i in range(ny):
            J[i, j] = 0.0
    return ny - NAUX


@njit(cache=True, nogil=True)
def rhs_jacobian(t, y, pp, cp, law, pn, active, hold, u_hold, central=False):
    """Finite-difference Jacobian of the closed-loop right-hand side, for analyses from Python:
    forward differences (:func:`fd_jacobian`, what the implicit method uses) or ``central``
    ones (for eigenvalue analyses)."""
    ny = y.shape[0]
    n = coordinates(pp)
    J = np.zeros((ny, ny))
    w = k.workspace((n - 5) // 2)
    lw = law_workspace(n, y.shape[0] - 2 * n - NAUX)
    tau = np.zeros(n)
    qdd = np.empty(n)
    dp = np.empty(ny)
    dm = np.empty(ny)
    u = np.zeros(5)
    yy = y.copy()
    if not central:
        rhs_ws(t, y, pp, cp, law, pn, active, hold, u_hold, dm, u, w, lw, tau, qdd)
        fd_jacobian(t, y, dm, pp, cp, law, pn, active, hold, u_hold, J, yy, dp, u, w, lw, tau, qdd)
        return J
    for j in range(ny - NAUX):
        h = 1e-7 * max(1.0, abs(y[j]))
        yy[j] = y[j] + h
        rhs_ws(t, yy, pp, cp, law, pn, active, hold, u_hold, dp, u, w, lw, tau, qdd)
        yy[j] = y[j] - h
        rhs_ws(t, yy, pp, cp, law, pn, active, hold, u_hold, dm, u, w, lw, tau, qdd)
        yy[j] = y[j]
        for i in range(ny):
            J[i, j] = (dp[i] - dm[i]) / (2.0 * h)
    return J
