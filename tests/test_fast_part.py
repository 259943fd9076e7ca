"""The fast parts of the composites: the reference shift (design model, gain, closed loop, runs)
and the SMC bound forms."""

import math
import os

import numpy as np
import pytest
from scipy.linalg import solve_continuous_are
from scipy.optimize import brentq

from srfm_cli.analysis import closed_loop_poles
from srfm_cli.controllers import Design, make_controller
from srfm_cli.controllers import layout as L
from srfm_cli.controllers import smc_lqr as S
from srfm_cli.controllers.composite import reference_weights, uncontrollable_modes
from srfm_cli.controllers.smc_lqr import smc_switching_gain
from srfm_cli.errors import ParameterError
from srfm_cli.model.robot import Model, inverse_kinematics
from srfm_cli.model.split import reference_design_model, slow_model
from srfm_cli.params import RobotParams, ScenarioParams
from srfm_cli.simulate import SHIFT_NAMES, RunConfig, simulate
from srfm_cli.trajectory import pack_quintic

from .helpers import TABLE2_TASK, without_mode


def _flexible_rows(model, qR, qF, qFd, a):
    """q_F'' of the compiled model with the slow task acceleration a prescribed and the rigid
    coordinates at rest: H_FR q_R'' + H_FF q_F'' + c_F + K q_F + D q_F' = 0, q_R'' = J_R^-1 a."""
    n = model.n
    q = np.r_[qR, qF]
    qd = np.r_[np.zeros(5), qFd]
    H, c = model.mass_bias(q, qd)
    f = model.elastic_forces(q, qd)
    JR = model.task_jacobian(np.r_[qR, np.zeros(n - 5)])[0][:, :5]
    qRdd = np.linalg.solve(JR, a)
    return -np.linalg.solve(H[5:, 5:], H[5:, :5] @ qRdd + c[5:] + f[5:])


@pytest.mark.parametrize("modes", [1, 2, 3])
def test_reference_design_model_equals_the_linearised_flexible_rows(rng, modes):
    # A, B of the design model against central differences of the compiled equations of motion
    # at random poses (with structural damping, so that the D block is tested too)
    model = Model(RobotParams(modes=modes, damping_ratio=0.02))
    nf = 2 * modes
    for _ in range(3):
        qR = inverse_kinematics(model.robot, TABLE2_TASK) + rng.uniform(-0.4, 0.4, 5)
        A, B = reference_design_model(model, np.r_[qR, np.zeros(nf)])
        x0 = np.zeros(2 * nf + 5)
        h = 1e-6
        J = np.empty((nf, 2 * nf + 5))
        for j in range(2 * nf + 5):
            dx = np.zeros_like(x0)
            dx[j] = h
            fp = _flexible_rows(model, qR, *np.split(x0 + dx, [nf, 2 * nf]))
            fm = _flexible_rows(model, qR, *np.split(x0 - dx, [nf, 2 * nf]))
            J[:, j] = (fp - fm) / (2 * h)
        expected = np.hstack([A[nf : 2 * nf, : 2 * nf], B[nf : 2 * nf]])
        assert np.max(np.abs(J - expected)) <= 1e-6 * np.max(np.abs(expected)), np.max(np.abs(J - expected))
        # the kinematic rows: q_F' and the shift's double integrators
        np.testing.assert_array_equal(A[:nf, nf : 2 * nf], np.eye(nf))
        np.testing.assert_array_equal(A[2 * nf : 2 * nf + 5, 2 * nf + 5 :], np.eye(5))
        np.testing.assert_array_equal(B[2 * nf + 5 :], np.eye(5))
        assert not np.any(B[: nf]) and not np.any(B[2 * nf : 2 * nf + 5])


def _table2(model):
    q = np.zeros(model.n)
    q[:5] = inverse_kinematics(model.robot, TABLE2_TASK)
    return q


def test_reference_gain_solves_the_riccati_equation():
    model = Model(RobotParams())
    q = _table2(model)
    ctrl = make_controller("nmpc_lqr")
    K, lost = ctrl.reference_gain(Design(model, q, pack_quintic(np.zeros(5), np.zeros(5), 0, 1)))
    assert lost == []
    A, B = reference_design_model(model, q)
    Q, R = reference_weights(model, q, ctrl.ref_deflection, ctrl.ref_base, math.radians(ctrl.ref_attitude_deg),
                             ctrl.ref_end_effector, ctrl.ref_accel, ctrl.ref_tip)
    P = solve_continuous_are(A, B, Q, R)  # scipy, independently of the gain's own call path
    np.testing.assert_allclose(K, np.linalg.solve(R, B.T @ P), rtol=1e-7, atol=1e-9 * np.max(np.abs(K)))
    residual = A.T @ P + P @ A - P @ B @ np.linalg.solve(R, B.T @ P) + Q
    assert np.max(np.abs(residual)) < 1e-7 * np.max(np.abs(Q))
    # Bryson's rule: the shift of the end-effector weighs 1 / tol^2, the acceleration 1 / tol^2
    assert Q[2 * 4 + 3, 2 * 4 + 3] == pytest.approx(1.0 / ctrl.ref_end_effector**2)
    assert R[0, 0] == pytest.approx(1.0 / ctrl.ref_accel**2)


def _clamped_free_curvatures(n, xi):
    """(beta_j, phi_j(1), d^2 phi_j / d xi^2 at xi) of the analytic clamped-free modes
    phi(xi) = cosh(b xi) - cos(b xi) - s (sinh(b xi) - sin(b xi)), s = (cosh b + cos b) / (sinh b + sin b),
    b the roots of 1 + cosh b cos b = 0 (brentq, one per bracket)."""
    brackets = ((1.0, 3.0), (4.0, 6.0), (7.0, 9.0))[:n]
    beta = np.array([brentq(lambda b: 1.0 + np.cosh(b) * np.cos(b), lo, hi, xtol=1e-15) for lo, hi in brackets])
    s = (np.cosh(beta) + np.cos(beta)) / (np.sinh(beta) + np.sin(beta))
    tip = np.cosh(beta) - np.cos(beta) - s * (np.sinh(beta) - np.sin(beta))
    z = beta[:, None] * xi[None, :]
    curv = beta[:, None] ** 2 * (np.cosh(z) + np.cos(z) - s[:, None] * (np.sinh(z) + np.sin(z)))
    return beta, tip, curv


def _strain_energy(robot, dF):
    """Strain energy [J] of both beams at modal amplitudes dF = [d1_1..d1_N, d2_1..d2_N], by
    64-point Gauss-Legendre quadrature of 1/2 EI / L^3 int_0^1 (sum_j d_j phi_j'')^2 d xi."""
    x, wq = np.polynomial.legendre.leggauss(64)
    xi, wq = 0.5 * (x + 1.0), 0.5 * wq
    _, _, curv = _clamped_free_curvatures(robot.modes, xi)
    energy = 0.0
    for d, ei, length in ((dF[: robot.modes], robot.EI1, robot.L1), (dF[robot.modes :], robot.EI2, robot.L2)):
        energy += 0.5 * ei / length**3 * np.sum(wq * (d @ curv) ** 2)
    return energy


@pytest.mark.parametrize("modes", [1, 2, 3])
def test_weights_count_the_beams_strain_energy_in_units_of_the_tolerance_energy(rng, modes):
    # x^T Q x at rest with the beams deflected is their strain energy over E_tol, both by
    # quadrature of the analytic cantilever modes (roots 1.8751, 4.6941, 7.8548), not from
    # srfm's modal stiffness; E_tol: link 1's first mode at tip deflection tol. Two links of
    # different EI and length so that each link's own stiffness must enter. Agreement to
    # round-off: measured 2e-14 for N = 3 (cosh - cos cancels at b = 7.85, cosh ~ 1.3e3)
    robot = RobotParams(modes=modes, EI1=50.0, EI2=80.0, L1=2.2, L2=1.9)
    model = Model(robot)
    q = _table2(model)
    tol = 5e-3
    Q, _ = reference_weights(model, q, tol, 1e-3, 1e-2, 1e-2, 0.2)
    beta, tip, _ = _clamped_free_curvatures(modes, np.array([1.0]))
    np.testing.assert_allclose(beta, [1.8751040687, 4.6940911330, 7.8547574382][:modes], rtol=1e-10)
    np.testing.assert_allclose(np.abs(tip), 2.0, rtol=1e-12)
    nf = 2 * modes
    unit = np.zeros(nf)
    unit[0] = tol / tip[0]
    e_tol = _strain_energy(robot, unit)

    def weight(dF):
        x = np.zeros(2 * nf + 10)  # [q_F, q_F', s, s']
        x[:nf] = dF
        return x @ Q @ x

    for _ in range(5):
        dF = rng.uniform(-0.05, 0.05, nf)
        assert weight(dF) == pytest.approx(_strain_energy(robot, dF) / e_tol, rel=1e-11)
    # every mode weighed alike: states of equal strain energy get equal weight, here link 1's first
    # mode at tip deflection tol (one unit) against each other mode of either link at that energy
    assert weight(unit) == pytest.approx(1.0, rel=1e-12)
    for j in range(1, nf):
        other = np.zeros(nf)
        other[j] = 1.0
        other *= np.sqrt(e_tol / _strain_energy(robot, other))
        assert _strain_energy(robot, other) == pytest.approx(e_tol, rel=1e-12)
        assert weight(other) == pytest.approx(1.0, rel=1e-11), j


@pytest.mark.parametrize("pair", [0, 2])
def test_pbh_test_finds_the_one_mode_the_input_cannot_reach(pair):
    # a constructed loss of controllability: one beam mode pair decoupled from the input by its
    # left eigenvectors, the other three still reachable; the PBH test must name that mode alone
    from srfm_cli.controllers.composite import reference_lqr

    model = Model(RobotParams())
    q = _table2(model)
    A, B = reference_design_model(model, q)
    Q, R = reference_weights(model, q, 5e-3, 2e-3, 1e-2, 1e-2, 0.2)
    assert uncontrollable_modes(A, B, Q, R) == []
    B2, frequency = without_mode(A, B, pair)
    lost = uncontrollable_modes(A, B2, Q, R)
    assert len(lost) == 1 and abs(lost[0]) == pytest.approx(frequency, rel=1e-9), (lost, frequency)
    # undamped (the default damping ratio 0), no gain can stabilise it: the error names the mode
    with pytest.raises(ParameterError, match=rf"beam mode\(s\) at {abs(lost[0]):.4g} rad/s .*not damped"):
        reference_lqr(A, B2, Q, R)


@pytest.mark.parametrize("kind", ["nmpc_lqr", "smc_lqr"])
def test_reference_closed_loop_is_stable_and_damps_every_beam_mode(kind):
    # the closed loop linearised at the Table 2 pose (before the capture) and at the capture
    # pose (robot plus object), delta = 0, defaults. Measured: largest real part -0.233 1/s
    # before and -0.436 1/s after; flexible pairs 8.6 (zeta 0.43), 15.9 (0.015) and 31.0 rad/s
    # (0.034) before, 6.2 (0.64), 15.1 (0.029) and 26.1 (0.032) after: holding the actual tip
    # leaves the 15-16 rad/s mode lightly damped, but it decays as fast as the slowest pair
    sets = closed_loop_poles(RunConfig(controller=make_controller(kind)))
    assert [s.point for s in sets] == ["before capture", "after capture"]
    for s in sets:
        assert s.verdict == "stable" and s.max_real < -0.2, (s.point, s.max_real)
        pairs = s.flexible_pairs()
        assert len(pairs) >= 3, s.point
        for m in pairs:
            assert m.damping_ratio >= 0.01 and -m.eigenvalue.real >= 0.2, (s.point, m.frequency, m.damping_ratio)


def _decay(ts, t_resume=5.3):
    """Last-5-s max of |u_i| over its max in the 2 s after the blackout, per link."""
    t = ts.t.to_numpy()
    out = []
    for ch in ("u1_tip", "u2_tip"):
        x = np.abs(ts[ch].to_numpy())
        out.append(x[t >= t[-1] - 5.0].max() / x[(t >= t_resume) & (t <= t_resume + 2.0)].max())
    return out


@pytest.fixture(scope="module")
def default_runs():
    """Both composites with their defaults over delta in [-0.2, 0.2], the paper scenario."""
    return {(kind, d): simulate(RunConfig(controller=make_controller(kind), delta=d))
            for kind in ("nmpc_lqr", "smc_lqr") for d in (-0.2, -0.1, 0.0, 0.1, 0.2)}


def test_default_composites_finish_and_damp_the_beams(default_runs):
    # what the defaults were chosen for, over delta in [-0.2, 0.2] on the paper scenario: each tip
    # deflection's max over the last 5 s at most 2% of its max in the 2 s after the blackout
    # (measured 0.004-0.008; without the fast part 0.76 and 0.86: the beams ring undamped), the
    # actual end-effector within 2 mm of the desired point over the last 5 s (measured 0.6-1.6 mm),
    # NMPC-LQR's base and attitude medians after the blackout within 1e-6 m and 1e-4 deg (measured
    # ~2e-8 m, ~2e-6 deg), and no run flagged beyond the small-deflection range (peaks 0.17-0.19 m)
    for (kind, d), r in default_runs.items():
        assert r.status == "ok", (kind, d, r.reason)
        assert r.warning == ""
        ratios = _decay(r.timeseries)
        assert max(ratios) <= 0.02, (kind, d, ratios)
        ts = r.timeseries
        tail = ts.t >= ts.t.iloc[-1] - 5.0
        actual = np.hypot(ts.e_xe_actual[tail], ts.e_ye_actual[tail]).max()
        assert actual <= 2e-3, (kind, d, actual)
        if kind == "nmpc_lqr":
            m = r.metrics
            assert max(m["e_xb_median"], m["e_yb_median"]) <= 1e-6 and math.degrees(m["e_theta0_median"]) <= 1e-4
    bare = simulate(RunConfig(controller=make_controller("nmpc_lqr", lqr=False)))
    assert min(_decay(bare.timeseries)) > 0.5


def test_the_servo_tracks_the_shifted_reference(default_runs):
    # stored errors are the slow task state against p_d; the servo itself tracks p_d + s, so
    # e - s is the servo's own error: NMPC on the coupled model holds it far below the shift
    r = default_runs[("nmpc_lqr", 0.0)]
    ts = r.timeseries
    after = ts.t >= 5.5
    # (the base and attitude shifts are ~1e-8 under their 1e-6 m and 1e-4 deg tolerances: there
    # e - s is bounded by the servo's own floor, measured below 2e-6 m and 5e-8 rad)
    for name in ("xb", "yb", "theta0", "xe", "ye"):
        e, s = ts.loc[after, f"e_{name}"].to_numpy(), ts.loc[after, f"s_{name}"].to_numpy()
        assert np.max(np.abs(e - s)) < max(1e-3 * np.max(np.abs(s)), 5e-6), name
    # the stored end-effector error is the slow (rigid) end-effector, from closed-form forward
    # kinematics of the stored joint angles (alpha = 0), against the quintic from the Table 2
    # point to the goal over scenario.move (round-off of coordinates ~4 m: 1e-12)
    robot, sc = RobotParams(), ScenarioParams()
    a1 = ts.theta0 + ts.theta1
    a2 = a1 + ts.theta2
    xe = ts.xb + robot.Lb * np.cos(ts.theta0) + robot.L1 * np.cos(a1) + robot.L2 * np.cos(a2)
    ye = ts.yb + robot.Lb * np.sin(ts.theta0) + robot.L1 * np.sin(a1) + robot.L2 * np.sin(a2)
    x = np.clip((ts.t - sc.move[0]) / (sc.move[1] - sc.move[0]), 0.0, 1.0)
    blend = 10.0 * x**3 - 15.0 * x**4 + 6.0 * x**5
    (x0, y0), (x1, y1) = sc.end_effector, sc.goal_end_effector
    np.testing.assert_allclose(ts["e_xe"], xe - (x0 + (x1 - x0) * blend), rtol=0, atol=1e-12)
    np.testing.assert_allclose(ts["e_ye"], ye - (y0 + (y1 - y0) * blend), rtol=0, atol=1e-12)
    assert r.metrics["s_xe_max"] == pytest.approx(np.max(np.abs(ts.loc[ts.t >= 5.3 - 1e-9, "s_xe"])))
    assert set(SHIFT_NAMES) <= set(ts.columns)
    bare = simulate(RunConfig(controller=make_controller("smc_lqr", lqr=False), scenario=ScenarioParams(t_end=2.0)))
    for name in SHIFT_NAMES:
        assert not np.any(bare.timeseries[name])


def _gain(bound: str):
    model = Model(RobotParams())
    q = _table2(model)
    s = slow_model(model, q, np.zeros(model.n), "rigid")
    cp = make_controller("smc_lqr", lqr=False, gain_bound=bound).pack(
        Design(model, q, pack_quintic(np.zeros(5), np.zeros(5), 0, 1)))
    kgain = np.empty(5)
    cp = np.ascontiguousarray(cp[L.CP_PRM : L.CP_PRM + int(cp[L.CP_NPRM])])  # the law's parameters
    smc_switching_gain(cp, s.M, s.Minv @ s.Cp, s.Cp, kgain, np.empty((5, 5)), np.empty((5, 5)), np.empty(5),
                       np.empty(5))
    return kgain, s, cp


def test_smc_switching_gain_in_both_bound_forms_at_rest():
    # at rest f* = 0 and k = g* + alpha; g* from numpy's spectral norms at the Table 2 pose:
    # relative: r2 pi ||M^-1|| tau_max + alpha = 43.71; printed: g* times cond(M) = 34.72, 1517.4
    rel, s, cp = _gain("relative")
    printed, _, _ = _gain("printed")
    nMinv = np.linalg.norm(np.linalg.inv(s.M), 2)
    g_rel = cp[S.P_R2] * cp[S.P_PI] * nMinv * cp[S.P_TAUMAX]
    alpha = cp[S.P_ALPHA : S.P_ALPHA + 5]
    np.testing.assert_allclose(rel, g_rel + alpha, rtol=1e-12)
    np.testing.assert_allclose(printed, g_rel * np.linalg.cond(s.M, 2) + alpha, rtol=1e-10)
    assert rel[0] == pytest.approx(43.71, abs=0.01) and printed[0] == pytest.approx(1517.4, abs=0.1)


@pytest.mark.parametrize("kind", ["nmpc_lqr", "smc_lqr"])
def test_the_servo_bandwidth_leaves_the_designed_poles_in_place(kind):
    # the design model takes the slow task acceleration as commanded (an ideal inner loop);
    # every eigenvalue of A - B K reappears in the full closed loop (plant, servo, shift states)
    # within 2e-3 relative (measured under NMPC's 141 rad/s servo: 1.4e-3 for the fastest designed
    # pole, -43 1/s, and below 4e-4 for the others; under SMC 1e-8), so
    # the servo's error dynamics need not enter the design: the designed poles stay below
    # 45 rad/s (43 before the capture, 30 after)
    from srfm_cli.controllers.composite import _lqr
    from srfm_cli.model.impact import post_impact_robot
    from srfm_cli.params import ImpactParams
    from srfm_cli.trajectory import evaluate

    ctrl = make_controller(kind)
    sc, robot = ScenarioParams(), RobotParams()
    traj = pack_quintic(sc.start_task(), sc.goal_task(), *sc.move)
    sets = closed_loop_poles(RunConfig(controller=ctrl))
    for ps, (t, rb) in zip(sets, [(0.0, robot), (5.0, post_impact_robot(robot, ImpactParams()))], strict=True):
        q = np.zeros(9)
        q[:5] = inverse_kinematics(robot, evaluate(traj, [t])[0][0])
        model = Model(rb)
        A, B = reference_design_model(model, q)
        Q, R = reference_weights(model, q, ctrl.ref_deflection, ctrl.ref_base, math.radians(ctrl.ref_attitude_deg),
                                 ctrl.ref_end_effector, ctrl.ref_accel, ctrl.ref_tip)
        K, _ = _lqr(A, B, Q, R)
        designed = np.linalg.eigvals(A - B @ K)
        # the base and attitude shifts are double integrators with Bryson weights 1/tol^2 and
        # 1/accel^2, nearly decoupled from the beams: poles at sqrt(accel / tol) with zeta = 0.707
        # (447 rad/s for 1e-6 m, 339 rad/s for 1e-4 deg), above every servo; they shift nothing
        # measurable (~1e-8 m), and the servo leaves them where it cannot follow
        fast = np.sqrt(ctrl.ref_accel / np.array([ctrl.ref_base, math.radians(ctrl.ref_attitude_deg)]))
        for w in fast:
            assert np.sum(np.isclose(np.abs(designed), w, rtol=1e-4)) >= 2, (w, np.sort(np.abs(designed)))
        slow = designed[np.abs(designed) < 100.0]
        assert len(slow) == len(designed) - 6 and np.max(np.abs(slow)) < 45.0
        for lam in slow:
            assert np.min(np.abs(ps.eigenvalues - lam)) <= 2e-3 * abs(lam), (ps.point, lam)


def test_a_run_is_the_same_to_the_bit_whatever_blas_threads_the_caller_allows():
    # LAPACK's results depend on its thread count in the last bits, and the design at the
    # capture pose changes the run's steps: a library caller whose BLAS may use two threads
    # gets the run `srfm run` (one thread) stores
    # (on a machine whose LAPACK runs these small matrices on one thread anyway, the blocks agree
    # whatever the limit: what the design itself runs on is what the test asserts)
    from threadpoolctl import threadpool_info, threadpool_limits

    from srfm_cli.controllers import composite, riccati
    from srfm_cli.params import ImpactParams

    def blas_threads():
        return max((p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas"), default=1)

    real, seen = riccati.design_gain, []

    def spy(*args):
        seen.append(blas_threads())
        return real(*args)

    blocks, allowed = {}, {}
    for threads in (2, 1):
        composite._reference_design.cache_clear()  # both designs made anew, under each limit
        with threadpool_limits(limits=threads, user_api="blas"):
            allowed[threads] = blas_threads()
            riccati.design_gain = spy
            try:
                r = simulate(RunConfig(controller=make_controller("smc_lqr"), delta=0.1, impact=ImpactParams(t=0.5),
                                       scenario=ScenarioParams(t_end=2.0, record_dt=0.05)))
            finally:
                riccati.design_gain = real
        assert r.status == "ok", r.reason
        blocks[threads] = r.block
    assert np.array_equal(blocks[1], blocks[2])
    assert len(seen) == 4 and set(seen) == {1}  # two designs a run (start and capture pose), each on one thread
    assert allowed[2] == 2 or os.cpu_count() == 1  # what the caller allowed (where BLAS can have two)
