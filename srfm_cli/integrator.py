"""Closed-loop integration of the flexible plant: a compiled Dormand-Prince 5(4) pair with
error control, exact breakpoints and Hairer's stiffness detection, and an implicit Radau
method (scipy) driven by the compiled right-hand side and a compiled finite-difference
Jacobian for loops that are stiff.

State y = [q (n), q' (n), aux (5)] with the audit quadratures
aux = [work of the inputs, energy dissipated by modal damping, int Fx, int Fy,
int (tau_b + xb Fy - yb Fx)] [J, J, N s, N s, N m s].
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .controllers.laws import control_law
from .model import kernel as k

NAUX = 5

ST_OK = 0
ST_LAW_SINGULAR = 1
ST_INERTIA = 2
ST_BUDGET = 3
ST_UNDERFLOW = 4
ST_DIVERGED = 5
ST_STIFF = 6

STATUS_TEXT = {
    ST_OK: "ok",
    ST_LAW_SINGULAR: "the control law's task-space model is singular (arm near the straight-arm singularity)",
    ST_INERTIA: "the mass matrix lost positive definiteness (non-finite state)",
    ST_BUDGET: "the integrator ran out of its step budget (scenario.max_steps)",
    ST_UNDERFLOW: "the integrator's step size fell below round-off",
    ST_DIVERGED: "the state left the divergence bounds (scenario.divergence_bound) or became non-finite",
    ST_STIFF: (
        "the closed loop is stiff: the explicit step collapsed to its stability limit; "
        "set scenario.method = \"radau\" (or a control_period > 0)"
    ),
}


@njit(cache=True)
def rhs(t, y, pp, cp, pn, active, hold, u_hold, dy, u):
    """dy/dt of the closed loop; returns a status code (0 ok)."""
    n = (y.shape[0] - NAUX) // 2
    q = y[:n]
    qd = y[n : 2 * n]
    if active:
        if hold:
            for i in range(5):
                u[i] = u_hold[i]
        else:
            if not control_law(cp, pn, t, q, qd, u):
                return ST_LAW_SINGULAR
    else:
        u[:] = 0.0
    tau = np.zeros(n)
    for i in range(5):
        tau[i] = u[i]
    qdd = np.empty(n)
    if not k.accel(pp, q, qd, tau, qdd):
        return ST_INERTIA
    for i in range(n):
        dy[i] = qd[i]
        dy[n + i] = qdd[i]
    power = 0.0
    for i in range(5):
        power += u[i] * qd[i]
    N = (n - 5) // 2
    od = k.offsets(N)[11]
    diss = 0.0
    for j in range(2 * N):
        diss += pp[od + j] * qd[5 + j] * qd[5 + j]
    dy[2 * n] = power
    dy[2 * n + 1] = diss
    dy[2 * n + 2] = u[0]
    dy[2 * n + 3] = u[1]
    dy[2 * n + 4] = u[2] + q[0] * u[1] - q[1] * u[0]
    return ST_OK


# Dormand-Prince 5(4) tableau
A21 = 1.0 / 5.0
A31, A32 = 3.0 / 40.0, 9.0 / 40.0
A41, A42, A43 = 44.0 / 45.0, -56.0 / 15.0, 32.0 / 9.0
A51, A52, A53, A54 = 19372.0 / 6561.0, -25360.0 / 2187.0, 64448.0 / 6561.0, -212.0 / 729.0
A61, A62, A63, A64, A65 = 9017.0 / 3168.0, -355.0 / 33.0, 46732.0 / 5247.0, 49.0 / 176.0, -5103.0 / 18656.0
B1, B3, B4, B5, B6 = 35.0 / 384.0, 500.0 / 1113.0, 125.0 / 192.0, -2187.0 / 6784.0, 11.0 / 84.0
E1, E3, E4, E5, E6, E7 = 71.0 / 57600.0, -71.0 / 16695.0, 71.0 / 1920.0, -17253.0 / 339200.0, 22.0 / 525.0, -1.0 / 40.0
C2, C3, C4, C5 = 0.2, 0.3, 0.8, 8.0 / 9.0


@njit(cache=True)
def _bad(y, bound):
    for i in range(y.shape[0] - NAUX):
        v = y[i]
        if not np.isfinite(v) or abs(v) > bound:
            return True
    return False


@njit(cache=True)
def dopri_segment(pp, cp, pn, active, control_period, y0, t0, t1, rec_t, Y, U, rec_i0,
                  rtol, atol, hmax, max_steps, bound, counters):
    """Integrate the closed loop over [t0, t1] and store the state and input at every record
    time in ``rec_t`` from index ``rec_i0`` on that lies in [t0, t1).

    ``control_period`` > 0 holds the input (zero-order hold) between samples t0 + k Tc.
    counters: [rhs evaluations, accepted steps, rejected steps] (accumulated).
    Returns (status, t reached, y, next record index).
    """
    ny = y0.shape[0]
    n = (ny - NAUX) // 2
    nerr = 2 * n
    y = y0.copy()
    t = t0
    hold = control_period > 0.0
    u = np.zeros(5)
    u_hold = np.zeros(5)
    if hold and active:
        if not control_law(cp, pn, t, y[:n], y[n : 2 * n], u_hold):
            return ST_LAW_SINGULAR, t, y, rec_i0
    ns = 1
    k1 = np.empty(ny)
    k2 = np.empty(ny)
    k3 = np.empty(ny)
    k4 = np.empty(ny)
    k5 = np.empty(ny)
    k6 = np.empty(ny)
    k7 = np.empty(ny)
    yt = np.empty(ny)
    y6 = np.empty(ny)
    ynew = np.empty(ny)
    st = rhs(t, y, pp, cp, pn, active, hold, u_hold, k1, u)
    counters[0] += 1
    if st != ST_OK:
        return st, t, y, rec_i0
    ri = rec_i0
    nrec = rec_t.shape[0]
    # record the starting point if it is on the grid
    if ri < nrec and abs(rec_t[ri] - t) <= 1e-12 * max(1.0, abs(t)):
        Y[ri, :] = y
        U[ri, :] = u
        ri += 1
    h = min(hmax, 1e-4, t1 - t0)
    iasti = 0
    nonsti = 0
    steps = 0
    tiny = 1e-12 * max(1.0, abs(t1))
    while t1 - t > tiny:
        # next breakpoint
        target = t1
        if ri < nrec and rec_t[ri] < target:
            target = rec_t[ri]
        if hold:
            ts = t0 + ns * control_period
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
            yt[i] = y[i] + h * A21 * k1[i]
        st = rhs(t + C2 * h, yt, pp, cp, pn, active, hold, u_hold, k2, u)
        for i in range(ny):
            yt[i] = y[i] + h * (A31 * k1[i] + A32 * k2[i])
        st |= rhs(t + C3 * h, yt, pp, cp, pn, active, hold, u_hold, k3, u)
        for i in range(ny):
            yt[i] = y[i] + h * (A41 * k1[i] + A42 * k2[i] + A43 * k3[i])
        st |= rhs(t + C4 * h, yt, pp, cp, pn, active, hold, u_hold, k4, u)
        for i in range(ny):
            yt[i] = y[i] + h * (A51 * k1[i] + A52 * k2[i] + A53 * k3[i] + A54 * k4[i])
        st |= rhs(t + C5 * h, yt, pp, cp, pn, active, hold, u_hold, k5, u)
        for i in range(ny):
            y6[i] = y[i] + h * (A61 * k1[i] + A62 * k2[i] + A63 * k3[i] + A64 * k4[i] + A65 * k5[i])
        st |= rhs(t + h, y6, pp, cp, pn, active, hold, u_hold, k6, u)
        for i in range(ny):
            ynew[i] = y[i] + h * (B1 * k1[i] + B3 * k3[i] + B4 * k4[i] + B5 * k5[i] + B6 * k6[i])
        st |= rhs(t + h, ynew, pp, cp, pn, active, hold, u_hold, k7, u)
        counters[0] += 6
        if st != ST_OK:
            # a failed stage is treated as a too-large step first
            if h > 1e-10:
                h *= 0.25
                counters[2] += 1
                continue
            return ST_DIVERGED if _bad(ynew, bound) else ST_INERTIA, t, y, ri
        err = 0.0
        for i in range(nerr):
            sc = atol + rtol * max(abs(y[i]), abs(ynew[i]))
            d = h * (E1 * k1[i] + E3 * k3[i] + E4 * k4[i] + E5 * k5[i] + E6 * k6[i] + E7 * k7[i]) / sc
            err += d * d
        err = np.sqrt(err / nerr)
        if not np.isfinite(err):
            err = 1e10
        if err <= 1.0:
            # stiffness detection (Hairer and Wanner, DOPRI5): h * |lambda| estimate
            num = 0.0
            den = 0.0
            for i in range(nerr):
                num += (k7[i] - k6[i]) ** 2
                den += (ynew[i] - y6[i]) ** 2
            if den > 0.0:
                hlamb = h * np.sqrt(num / den)
                if hlamb > 3.25:
                    nonsti = 0
                    iasti += 1
                    if iasti >= 15:
                        return ST_STIFF, t, y, ri
                else:
                    nonsti += 1
                    if nonsti >= 6:
                        iasti = 0
            t = target if land else t + h
            for i in range(ny):
                y[i] = ynew[i]
                k1[i] = k7[i]
            counters[1] += 1
            if _bad(y, bound):
                return ST_DIVERGED, t, y, ri
            fac = 0.9 * err ** (-0.2) if err > 0.0 else 5.0
            hn = h * min(5.0, max(0.2, fac))
            if land:
                resample = False
                if hold and abs(t - (t0 + ns * control_period)) <= tiny:
                    ns += 1
                    if active and not control_law(cp, pn, t, y[:n], y[n : 2 * n], u_hold):
                        return ST_LAW_SINGULAR, t, y, ri
                    resample = True
                if ri < nrec and abs(rec_t[ri] - t) <= tiny and t1 - t > tiny:
                    st = rhs(t, y, pp, cp, pn, active, hold, u_hold, k1, u)
                    counters[0] += 1
                    Y[ri, :] = y
                    U[ri, :] = u
                    ri += 1
                elif resample:
                    st = rhs(t, y, pp, cp, pn, active, hold, u_hold, k1, u)
                    counters[0] += 1
                if st != ST_OK:
                    return st, t, y, ri
                # keep the step the error estimate allowed before the breakpoint cut it
                hn = max(hn, h_prop) if err < 1.0 else hn
            h = min(hn, hmax)
        else:
            counters[2] += 1
            h = h * max(0.2, 0.9 * err ** (-0.2))
    return ST_OK, t1, y, ri


@njit(cache=True)
def rhs_vector(t, y, pp, cp, pn, active, hold, u_hold):
    """dy/dt as a new array and the status, for scipy's implicit methods."""
    dy = np.empty(y.shape[0])
    u = np.zeros(5)
    st = rhs(t, y, pp, cp, pn, active, hold, u_hold, dy, u)
    return dy, u, st


@njit(cache=True)
def rhs_jacobian(t, y, pp, cp, pn, active, hold, u_hold):
    """Central finite-difference Jacobian of the closed-loop right-hand side."""
    ny = y.shape[0]
    J = np.zeros((ny, ny))
    dp = np.empty(ny)
    dm = np.empty(ny)
    u = np.zeros(5)
    yy = y.copy()
    for j in range(ny - NAUX):
        h = 1e-7 * max(1.0, abs(y[j]))
        yy[j] = y[j] + h
        rhs(t, yy, pp, cp, pn, active, hold, u_hold, dp, u)
        yy[j] = y[j] - h
        rhs(t, yy, pp, cp, pn, active, hold, u_hold, dm, u)
        yy[j] = y[j]
        for i in range(ny):
            J[i, j] = (dp[i] - dm[i]) / (2.0 * h)
    return J
