"""Compiled implicit Radau IIA integrator (order 5) for the stiff closed loops.

The algorithm is scipy's ``Radau`` (Hairer and Wanner, Solving ODEs II, Sec. IV.8):
three-stage collocation solved by simplified Newton iterations on the eigen-decomposed
system (one real and one complex LU of the n x n iteration matrices), the third-order
embedded error estimate, the predictive step-size controller, the Jacobian reused across
steps while Newton converges fast, and the cubic collocation polynomial as dense output.
It runs here compiled with the closed-loop right-hand side, so that one step costs its
few right-hand-side evaluations instead of scipy's ~0.5 ms of Python per step.

Differences from scipy: the error and Newton norms cover q and q' only (the audit
quadratures in the state follow them and feed nothing back), as in
:func:`srfm_cli.integrator.rk_segment`; the Jacobian is a forward difference on the state
columns (the quadrature columns are zero); the initial step is 1e-4 s.
"""

from __future__ import annotations

import numpy as np

from .controllers.laws import law_workspace
from .integrator import (
    NAUX,
    ST_BUDGET,
    ST_DIVERGED,
    ST_OK,
    ST_UNDERFLOW,
    _bad,
    coordinates,
    fd_jacobian,
    first_failure,
    hold_start,
    initial_step,
    record_between_steps,
    rhs_ws,
    segment_start,
    step_end,
)
from .model import kernel as k
from .model.jit import njit, njit_noref
from .model.linalg import lu_factor, lu_solve

S6 = 6.0**0.5
RC = np.array([(4.0 - S6) / 10.0, (4.0 + S6) / 10.0, 1.0])
RE = np.array([-13.0 - 7.0 * S6, -13.0 + 7.0 * S6, -1.0]) / 3.0
MU_REAL = 3.0 + 3.0 ** (2.0 / 3.0) - 3.0 ** (1.0 / 3.0)
MU_COMPLEX = (3.0 + 0.5 * (3.0 ** (1.0 / 3.0) - 3.0 ** (2.0 / 3.0))) - 0.5j * (3.0 ** (5.0 / 6.0) + 3.0 ** (7.0 / 6.0))
RT = np.array([
    [0.09443876248897524, -0.14125529502095421, 0.03002919410514742],
    [0.25021312296533332, 0.20412935229379994, -0.38294211275726192],
    [1.0, 1.0, 0.0]])
RTI = np.array([
    [4.17871859155190428, 0.32768282076106237, 0.52337644549944951],
    [-4.17871859155190428, -0.32768282076106237, 0.47662355450055044],
    [0.50287263494578682, -2.57192694985560522, 0.59603920482822492]])
RP = np.array([
    [13.0 / 3.0 + 7.0 * S6 / 3.0, -23.0 / 3.0 - 22.0 * S6 / 3.0, 10.0 / 3.0 + 5.0 * S6],
    [13.0 / 3.0 - 7.0 * S6 / 3.0, -23.0 / 3.0 + 22.0 * S6 / 3.0, 10.0 / 3.0 - 5.0 * S6],
    [1.0 / 3.0, -8.0 / 3.0, 10.0 / 3.0]])
NEWTON_MAXITER = 6


@njit_noref
def _iteration_matrices(J, h, LR, pr, LC, pc):
    ny = J.shape[0]
    mr = MU_REAL / h
    mc = MU_COMPLEX / h
    for i in range(ny):
        for j in range(ny):
            LR[i, j] = -J[i, j]
            LC[i, j] = -J[i, j]
        LR[i, i] += mr
        LC[i, i] += mc
    return lu_factor(LR, pr) and lu_factor(LC, pc)


@njit_noref
def _rms(x, scale, nerr):
    s = 0.0
    for i in range(nerr):
        v = x[i] / scale[i]
        s += v * v
    return s


@njit_noref
def _collocation(t, y, h, Z, scale, tol, nerr, LR, pr, LC, pc, pp, cp, law, pn, active, hold, u_hold,
                 W, F, yt, fr, fc, u, w, lw, tau, qdd, counters):
    """Simplified Newton iterations for the collocation system (scipy's
    solve_collocation_system). Z [3 x ny] holds the initial guess and returns the solution.
    Returns (converged, iterations, rate; rate < 0 when undefined, the status of the first
    right-hand side that failed, ST_OK if none did)."""
    ny = y.shape[0]
    mr = MU_REAL / h
    mc = MU_COMPLEX / h
    for i in range(3):
        for c in range(ny):
            W[i, c] = RTI[i, 0] * Z[0, c] + RTI[i, 1] * Z[1, c] + RTI[i, 2] * Z[2, c]
    dw_old = -1.0
    rate = -1.0
    converged = False
    it = 0
    failed = ST_OK
    for it in range(NEWTON_MAXITER):
        for i in range(3):
            for c in range(ny):
                yt[c] = y[c] + Z[i, c]
            st = rhs_ws(t + h * RC[i], yt, pp, cp, law, pn, active, hold, u_hold, F[i], u, w, lw, tau, qdd)
            counters[0] += 1
            failed = first_failure(failed, st)
        if failed != ST_OK:
            break
        for c in range(ny):
            fr[c] = RTI[0, 0] * F[0, c] + RTI[0, 1] * F[1, c] + RTI[0, 2] * F[2, c] - mr * W[0, c]
            fc[c] = ((RTI[1, 0] + 1j * RTI[2, 0]) * F[0, c] + (RTI[1, 1] + 1j * RTI[2, 1]) * F[1, c]
                     + (RTI[1, 2] + 1j * RTI[2, 2]) * F[2, c] - mc * (W[1, c] + 1j * W[2, c]))
        lu_solve(LR, pr, fr)
        lu_solve(LC, pc, fc)
        s = 0.0
        for c in range(nerr):
            a = fr[c] / scale[c]
            b = fc[c].real / scale[c]
            d = fc[c].imag / scale[c]
            s += a * a + b * b + d * d
        dw = np.sqrt(s / (3 * nerr))
        if not np.isfinite(dw):
            break
        if dw_old >= 0.0:
            rate = dw / dw_old
        if rate >= 0.0 and (rate >= 1.0 or rate ** (NEWTON_MAXITER - it) / (1.0 - rate) * dw > tol):
            break
        for c in range(ny):
            W[0, c] += fr[c]
            W[1, c] += fc[c].real
            W[2, c] += fc[c].imag
        for i in range(3):
            for c in range(ny):
                Z[i, c] = RT[i, 0] * W[0, c] + RT[i, 1] * W[1, c] + RT[i, 2] * W[2, c]
        if dw == 0.0 or (rate >= 0.0 and rate / (1.0 - rate) * dw < tol):
            converged = True
            break
        dw_old = dw
    return converged, it + 1, rate, failed


@njit_noref
def _predict_factor(h, h_old, err, err_old):
    if err_old < 0.0 or h_old < 0.0 or err == 0.0:
        multiplier = 1.0
    else:
        multiplier = h / h_old * (err_old / err) ** 0.25
    if err == 0.0:
        return np.inf
    return min(1.0, multiplier) * err ** -0.25


@njit(cache=True, nogil=True)
def radau_segment(pp, cp, law, pn, active, control_period, sample_origin, fresh, u_hold, y0, t0, t1, rec_t, Y, U, rec_i0,
                  rtol, atol, hmax, max_steps, bound, counters):
    """Integrate the closed loop over [t0, t1] with Radau IIA; same contract as
    :func:`srfm_cli.integrator.rk_segment` (zero-order-hold sample instants are breakpoints,
    records come from the dense output, ``max_steps`` bounds the step attempts, accepted and
    rejected). Returns (status, t reached, y, next record index)."""
    ny = y0.shape[0]
    n = coordinates(pp)
    nerr = ny - NAUX
    hold = control_period > 0.0
    w = k.workspace((n - 5) // 2)
    lw = law_workspace(n, y0.shape[0] - 2 * n - NAUX)
    tau = np.zeros(n)
    qdd = np.empty(n)
    u = np.zeros(5)
    u_end = np.zeros(5)
    y = y0.copy()
    t = t0
    st, nsample = hold_start(t, y, cp, law, pn, active, control_period, sample_origin, fresh, u_hold, w, lw)
    if st != ST_OK:
        return st, t, y, rec_i0
    f = np.empty(ny)
    st, ri = segment_start(t, y, pp, cp, law, pn, active, hold, u_hold, f, u_end, w, lw, tau, qdd,
                           rec_t, Y, U, rec_i0, counters)
    if st != ST_OK:
        return st, t, y, rec_i0
    nrec = rec_t.shape[0]
    J = np.empty((ny, ny))
    LR = np.empty((ny, ny))
    LC = np.empty((ny, ny), dtype=np.complex128)
    pr = np.empty(ny, dtype=np.int64)
    pc = np.empty(ny, dtype=np.int64)
    Z = np.empty((3, ny))
    Z0 = np.empty((3, ny))
    y_prev = np.empty(ny)
    W = np.empty((3, ny))
    F = np.empty((3, ny))
    Q = np.empty((ny, 3))
    yt = np.empty(ny)
    yy = np.empty(ny)
    dp = np.empty(ny)
    ynew = np.empty(ny)
    fnew = np.empty(ny)
    err = np.empty(ny)
    ze = np.empty(ny)
    scale = np.empty(ny)
    fr = np.empty(ny)
    fc = np.empty(ny, dtype=np.complex128)
    counters[0] += fd_jacobian(t, y, f, pp, cp, law, pn, active, hold, u_hold, J, yy, dp, u, w, lw, tau, qdd)
    current_jac = True
    lu_ok = False
    lu_h = 0.0
    newton_tol = max(10.0 * 2.220446049250313e-16 / rtol, min(0.03, rtol**0.5))
    h = initial_step(hmax, t0, t1)
    h_old = -1.0
    err_old = -1.0
    have_sol = False
    t_prev = t0
    h_prev = 1.0
    steps = 0
    tiny = 1e-12 * max(1.0, abs(t1))
    while t1 - t > tiny:
        target = t1
        if hold:
            ts = sample_origin + nsample * control_period
            if ts < target:
                target = ts
        if h > hmax:
            h = hmax
            h_old = -1.0
            err_old = -1.0
        accepted = False
        step_failure = ST_OK  # the first right-hand side that failed in this step's attempts
        rejected = False
        n_iter = 0
        rate = -1.0
        err_norm = 0.0
        safety = 0.9
        hh = h
        t_new = t
        while not accepted:
            if h < 1e-14 * max(1.0, abs(t)):
                # a step that shrank to round-off because its right-hand side failed reports that
                return (step_failure if step_failure != ST_OK else ST_UNDERFLOW), t, y, ri
            steps += 1
            if steps > max_steps:
                return ST_BUDGET, t, y, ri
            t_new = t + h
            if t_new >= target - tiny:
                t_new = target
            hh = t_new - t
            for i in range(3):  # initial guess: the last step's collocation polynomial
                x = (t + hh * RC[i] - t_prev) / h_prev
                for c in range(ny):
                    Z0[i, c] = y_prev[c] + x * (Q[c, 0] + x * (Q[c, 1] + x * Q[c, 2])) - y[c] if have_sol else 0.0
            for c in range(ny):
                scale[c] = atol + abs(y[c]) * rtol
            converged = False
            while not converged:
                if not lu_ok or lu_h != hh:
                    lu_ok = _iteration_matrices(J, hh, LR, pr, LC, pc)
                    lu_h = hh
                    if not lu_ok:
                        break
                for i in range(3):
                    for c in range(ny):
                        Z[i, c] = Z0[i, c]
                converged, n_iter, rate, failed = _collocation(
                    t, y, hh, Z, scale, newton_tol, nerr, LR, pr, LC, pc, pp, cp, law, pn, active, hold, u_hold,
                    W, F, yt, fr, fc, u, w, lw, tau, qdd, counters)
                step_failure = first_failure(step_failure, failed)
                if not converged:
                    if current_jac:
                        break
                    counters[0] += fd_jacobian(t, y, f, pp, cp, law, pn, active, hold, u_hold, J, yy, dp, u, w, lw, tau, qdd)
                    current_jac = True
                    lu_ok = False
            if not converged:
                h = 0.5 * hh
                lu_ok = False
                counters[2] += 1
                continue
            for c in range(ny):
                ynew[c] = y[c] + Z[2, c]
                ze[c] = (Z[0, c] * RE[0] + Z[1, c] * RE[1] + Z[2, c] * RE[2]) / hh
                err[c] = f[c] + ze[c]
            lu_solve(LR, pr, err)
            for c in range(ny):
                scale[c] = atol + max(abs(y[c]), abs(ynew[c])) * rtol
            err_norm = np.sqrt(_rms(err, scale, nerr) / nerr)
            safety = 0.9 * (2 * NEWTON_MAXITER + 1) / (2 * NEWTON_MAXITER + n_iter)
            if rejected and err_norm > 1.0:
                for c in range(ny):
                    yt[c] = y[c] + err[c]
                rhs_ws(t, yt, pp, cp, law, pn, active, hold, u_hold, dp, u, w, lw, tau, qdd)
                counters[0] += 1
                for c in range(ny):
                    err[c] = dp[c] + ze[c]
                lu_solve(LR, pr, err)
                err_norm = np.sqrt(_rms(err, scale, nerr) / nerr)
            if not np.isfinite(err_norm):
                err_norm = 1e10
            if err_norm > 1.0:
                factor = _predict_factor(hh, h_old, err_norm, err_old)
                h = hh * max(0.2, safety * factor)
                lu_ok = False
                rejected = True
                counters[2] += 1
            else:
                accepted = True
        recompute_jac = n_iter > 2 and rate > 1e-3
        factor = min(10.0, safety * _predict_factor(hh, h_old, err_norm, err_old))
        if not recompute_jac and factor < 1.2:
            factor = 1.0
        else:
            lu_ok = False
        st = rhs_ws(t_new, ynew, pp, cp, law, pn, active, hold, u_hold, fnew, u_end, w, lw, tau, qdd)
        counters[0] += 1
        if st != ST_OK:
            return st, t, y, ri
        # dense output of the accepted step: y(t + x h) = y + Q [x, x^2, x^3]
        for c in range(ny):
            for j in range(3):
                Q[c, j] = Z[0, c] * RP[0, j] + Z[1, c] * RP[1, j] + Z[2, c] * RP[2, j]
        while ri < nrec and rec_t[ri] < t_new - tiny:
            x = (rec_t[ri] - t) / hh
            for c in range(ny):
                yt[c] = y[c] + x * (Q[c, 0] + x * (Q[c, 1] + x * Q[c, 2]))
            sr, ri = record_between_steps(rec_t, ri, yt, cp, law, pn, active, hold, u_hold, u, w, lw, Y, U)
            if sr != ST_OK:
                return sr, t, y, ri
        h_old = hh
        err_old = err_norm
        h = hh * factor
        t_prev = t
        h_prev = hh
        for c in range(ny):
            y_prev[c] = y[c]  # the dense output's origin
        have_sol = True
        t = t_new
        for c in range(ny):
            y[c] = ynew[c]
            f[c] = fnew[c]
        counters[1] += 1
        if _bad(y, bound):
            return ST_DIVERGED, t, y, ri
        if recompute_jac:
            counters[0] += fd_jacobian(t, y, f, pp, cp, law, pn, active, hold, u_hold, J, yy, dp, u, w, lw, tau, qdd)
            current_jac = True
        else:
            current_jac = False
        st, ri, nsample, resampled = step_end(t, t1, tiny, y, f, u_end, rec_t, ri, Y, U, control_period,
                                              sample_origin, nsample, pp, cp, law, pn, active, hold, u_hold, w, lw,
                                              tau, qdd, counters)
        if st != ST_OK:
            return st, t, y, ri
        if resampled:  # the right-hand side jumped: the old dense output no longer predicts
            have_sol = False
    return ST_OK, t1, y, ri
