"""Physics checks of the robot model (issue: physics core). Each asserts a number with a reason."""

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from srfm_cli.errors import KinematicsError, ParameterError
from srfm_cli.model import kernel as k
from srfm_cli.model.modes import (
    beam_gram,
    cantilever_roots,
    clamped_frequencies,
    modal_stiffness,
    mode_shapes,
)
from srfm_cli.model.robot import Model, initial_state, inverse_kinematics
from srfm_cli.params import RobotParams

from .helpers import TABLE2_TASK, random_state


# ---------------------------------------------------------------- modes and parameters
def test_cantilever_roots_are_the_clamped_free_eigenvalues():
    # 1 + cosh b cos b = 0: 1.8751, 4.6941, 7.8548
    np.testing.assert_allclose(cantilever_roots(3), [1.87510407, 4.69409113, 7.85475744], atol=1e-8)


def test_cantilever_roots_agree_with_brentq_to_the_last_bits():
    # the library's own bisection replaces scipy's brentq (whose import costs ~0.6 s a
    # process); on the original form 1 + cosh b cos b, brentq to 1e-15 is the reference
    from scipy.optimize import brentq

    f = lambda b: 1.0 + np.cosh(b) * np.cos(b)  # noqa: E731
    centres = (2 * np.arange(1, 11) - 1) * np.pi / 2
    reference = [brentq(f, c - 1.0, c + 1.0, xtol=1e-15, rtol=1e-15) for c in centres]
    np.testing.assert_allclose(cantilever_roots(10), reference, rtol=4e-16, atol=0)


def test_modes_are_orthonormal_and_tip_values_alternate():
    xg, wg = np.polynomial.legendre.leggauss(128)
    xi = 0.5 * (xg + 1)
    psi = mode_shapes(xi, 3)
    gram = (psi * 0.5 * wg) @ psi.T  # int_0^1 psi_i psi_j dxi
    np.testing.assert_allclose(gram, np.eye(3), atol=1e-11)
    np.testing.assert_allclose(mode_shapes(np.array([1.0]), 3)[:, 0], [2, -2, 2], atol=1e-10)


def test_modal_stiffness_matches_quadrature_and_design_values():
    # K_jj = EI int (psi'')^2 dx: 77.26 and 3034.5 N/m, eps = 0.1138
    L, EI = 2.0, 50.0
    xg, wg = np.polynomial.legendre.leggauss(128)
    xi = 0.5 * (xg + 1)
    d2 = mode_shapes(xi, 3, derivative=2) / L**2
    quad = EI * (d2 * 0.5 * L * wg) @ d2.T
    np.testing.assert_allclose(np.diag(quad), modal_stiffness(EI, L, 3), rtol=1e-11)
    assert abs(quad[0, 1]) < 1e-8 * quad[1, 1]
    K = np.diag(Model(RobotParams()).K_FF)
    np.testing.assert_allclose(K, [77.2648, 3034.49, 77.2648, 3034.49], rtol=1e-5)
    assert Model(RobotParams()).eps == pytest.approx(0.11377, abs=1e-5)


def test_gram_quadrature_is_converged():
    # 64 Gauss points reproduce the 128-point beam integrals to round-off
    a = beam_gram(2.0, 2.0, 3, points=64)
    b = beam_gram(2.0, 2.0, 3, points=128)
    assert np.max(np.abs(a - b)) < 1e-13 * np.max(np.abs(b))


@pytest.mark.parametrize(
    "field, value",
    [("mb", 0.0), ("mL1", -1.0), ("L2", 0.0), ("EI1", -5.0), ("IH", float("nan")), ("modes", 4), ("modes", 0)],
)
def test_non_physical_parameters_name_the_field(field, value):
    with pytest.raises(ParameterError, match=rf"^{field}: expected"):
        RobotParams(**{field: value})


# ---------------------------------------------------------------- mass matrix and bias
@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), modes=st.sampled_from([1, 2, 3]))
def test_mass_matrix_symmetric_positive_definite(seed, modes):
    model = Model(RobotParams(modes=modes))
    q, _ = random_state(np.random.default_rng(seed), modes, deflection=0.2)
    q[3:5] = np.random.default_rng(seed + 1).uniform(-np.pi, np.pi, 2)
    H = model.mass_matrix(q)
    assert np.max(np.abs(H - H.T)) == 0.0
    assert np.linalg.eigvalsh(H).min() > 0.0


@pytest.mark.parametrize("modes", [1, 2, 3])
def test_bias_is_the_lagrangian_velocity_term(rng, modes):
    # c = (dH/dt) q' - dT/dq, checked by central differences of T = q'^T H q' / 2
    model = Model(RobotParams(modes=modes))
    q, qd = random_state(rng, modes)
    _, c = model.mass_bias(q, qd)
    h = 1e-6
    n = model.n
    Hdot = (model.mass_matrix(q + h * qd) - model.mass_matrix(q - h * qd)) / (2 * h)
    T = lambda qq: 0.5 * qd @ model.mass_matrix(qq) @ qd
    dTdq = np.array([(T(q + h * e) - T(q - h * e)) / (2 * h) for e in np.eye(n)])
    np.testing.assert_allclose(c, Hdot @ qd - dTdq, atol=1e-7 * max(1.0, np.abs(c).max()))



@pytest.mark.parametrize("modes", [1, 2, 3])
def test_mass_matrix_is_the_kinetic_energy_of_the_bodies(rng, modes):
    # T = q'^T H q' / 2 against the kinetic energy summed body by body from point velocities:
    # beam points by central differences of body_points along q', integrated by Simpson's
    # rule (no virtual points, no Gram matrix, no structure of A used), hub and payload as
    # points with their rotary inertias (rotation rates from the tip slopes), base rigid
    from scipy.integrate import simpson

    from srfm_cli.model.modes import mode_shapes as shapes

    robot = RobotParams(modes=modes)
    model = Model(robot)
    for _ in range(3):
        q, qd = random_state(rng, modes, deflection=0.2, rate=0.8)
        h = 1e-6
        samples = 401
        plus, minus = model.body_points(q + h * qd, samples), model.body_points(q - h * qd, samples)
        v = {key: (plus[key] - minus[key]) / (2 * h) for key in ("link1", "link2", "hub", "end_effector")}
        T = 0.5 * robot.mb * (qd[0] ** 2 + qd[1] ** 2) + 0.5 * robot.Ib * qd[2] ** 2
        for key, m, L in (("link1", robot.mL1, robot.L1), ("link2", robot.mL2, robot.L2)):
            x = np.linspace(0.0, L, samples)
            T += 0.5 * (m / L) * simpson(np.sum(v[key] ** 2, axis=1), x=x)
        slope1, slope2 = (shapes(np.array([1.0]), modes, derivative=1)[:, 0] / L for L in (robot.L1, robot.L2))
        w_hub = qd[2] + qd[3] + slope1 @ qd[5 : 5 + modes]
        w_payload = w_hub + qd[4] + slope2 @ qd[5 + modes :]
        T += 0.5 * robot.mH * np.sum(v["hub"] ** 2) + 0.5 * robot.IH * w_hub**2
        T += 0.5 * robot.mE * np.sum(v["end_effector"] ** 2) + 0.5 * robot.IE * w_payload**2
        H = model.mass_matrix(q)
        np.testing.assert_allclose(0.5 * qd @ H @ qd, T, rtol=1e-8)
def test_task_jacobian_and_its_rate_match_finite_differences(rng):
    model = Model(RobotParams(modes=3))
    q, qd = random_state(rng, 3)
    J, kap = model.task_jacobian(q, qd)
    h = 1e-6
    Jfd = np.array([(model.task_state(q + h * e) - model.task_state(q - h * e)) / (2 * h) for e in np.eye(model.n)]).T
    np.testing.assert_allclose(J, Jfd, atol=1e-8)
    h = 1e-4  # second difference along q': kappa = d^2 p_s / dt^2 with q'' = 0
    kfd = (model.task_state(q + h * qd) - 2 * model.task_state(q) + model.task_state(q - h * qd)) / h**2
    np.testing.assert_allclose(kap, kfd, atol=1e-6)


# ---------------------------------------------------------------- conservation laws
def _integrate(model, q, qd, torque=None, t_end=5.0):
    n = model.n
    p = model.p

    def rhs(t, y):
        tau = np.zeros(n)
        if torque is not None:
            tau[:5] = torque(t)
        out = np.empty(n)
        k.accel(p, y[:n], y[n : 2 * n], tau, out)
        return np.concatenate([y[n : 2 * n], out, [tau[:5] @ y[n : n + 5]]])

    y0 = np.concatenate([q, qd, [0.0]])
    return solve_ivp(rhs, (0, t_end), y0, method="DOP853", rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("modes", [1, 2, 3])
def test_free_motion_conserves_energy(rng, modes):
    model = Model(RobotParams(modes=modes))
    q, qd = random_state(rng, modes, deflection=0.02, rate=0.3)
    sol = _integrate(model, q, qd, t_end=5.0)
    n = model.n
    E = np.array([sum(model.energy(y[:n], y[n : 2 * n])) for y in sol.y.T])
    drift = np.max(np.abs(E - E[0])) / E[0]
    assert drift < 1e-9, f"relative energy drift {drift:.2e}"


def test_joint_torques_conserve_momentum_and_do_work(rng):
    model = Model(RobotParams(modes=2))
    q, qd = random_state(rng, 2, deflection=0.02, rate=0.3)
    torque = lambda t: np.array([0.0, 0.0, 0.0, 6.0 * np.sin(3 * t), -4.0 * np.cos(2 * t)])
    sol = _integrate(model, q, qd, torque=torque, t_end=5.0)
    n = model.n
    M0 = model.momentum(q, qd)
    dM = max(np.max(np.abs(model.momentum(y[:n], y[n : 2 * n]) - M0)) for y in sol.y.T[::50])
    assert dM < 1e-9 * np.max(np.abs(M0)), f"momentum change {dM:.2e}"
    E = np.array([sum(model.energy(y[:n], y[n : 2 * n])) - y[-1] for y in sol.y.T])
    work = np.max(np.abs(sol.y[-1]))
    assert work > 1.0  # the torques really do work
    assert np.max(np.abs(E - E[0])) < 1e-9 * (abs(E[0]) + work)


# ---------------------------------------------------------------- limits
def _rigid_two_link(robot, qr, qdr):
    """Independent rigid free-floating two-link robot: H_RR and c_R from CoM positions.

    Bodies: base (mb, Ib), uniform rods (m L^2 / 12 about their centres), hub and payload
    point masses with rotary inertias.
    """

    def bodies(qq):
        xb, yb, t0, t1, t2 = qq
        a0, a1, a2 = t0 + robot.alpha, t0 + t1 + robot.alpha, t0 + t1 + t2 + robot.alpha
        o2 = np.array([xb, yb]) + robot.Lb * np.array([np.cos(a0), np.sin(a0)])
        u1 = np.array([np.cos(a1), np.sin(a1)])
        u2 = np.array([np.cos(a2), np.sin(a2)])
        hub = o2 + robot.L1 * u1
        return [
            (robot.mb, robot.Ib, np.array([xb, yb]), t0),
            (robot.mL1, robot.mL1 * robot.L1**2 / 12, o2 + 0.5 * robot.L1 * u1, t0 + t1),
            (robot.mH, robot.IH, hub, t0 + t1),
            (robot.mL2, robot.mL2 * robot.L2**2 / 12, hub + 0.5 * robot.L2 * u2, t0 + t1 + t2),
            (robot.mE, robot.IE, hub + robot.L2 * u2, t0 + t1 + t2),
        ]

    def H_of(qq, h=1e-30):
        # body Jacobians by complex-step differentiation: exact to round-off
        H = np.zeros((5, 5))
        for i, (m, inertia, _, _) in enumerate(bodies(qq)):
            J = np.zeros((3, 5))
            for j, e in enumerate(np.eye(5)):
                b = bodies(qq + 1j * h * e)[i]
                J[:2, j] = np.imag(b[2]) / h
                J[2, j] = np.imag(b[3]) / h
            H += m * J[:2].T @ J[:2] + inertia * np.outer(J[2], J[2])
        return H

    h = 1e-5
    H = H_of(qr)
    Hdot = (H_of(qr + h * qdr) - H_of(qr - h * qdr)) / (2 * h)
    dT = np.array([(qdr @ H_of(qr + h * e) @ qdr - qdr @ H_of(qr - h * e) @ qdr) / (4 * h) for e in np.eye(5)])
    return H, Hdot @ qdr - dT


def test_stiff_beams_match_independent_rigid_robot(rng):
    robot = RobotParams(EI1=1e9, EI2=1e9, alpha=0.3)
    model = Model(robot)
    q, qd = random_state(rng, 2)
    q[5:] = 0.0
    qd[5:] = 0.0
    H, c = model.mass_bias(q, qd)
    Hr, cr = _rigid_two_link(robot, q[:5], qd[:5])
    np.testing.assert_allclose(H[:5, :5], Hr, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(c[:5], cr, atol=1e-8 * np.abs(cr).max())


def _locked_frequencies(robot, block=slice(5, None)):
    """Frequencies of the flexible coordinates in ``block`` with every other coordinate locked."""
    model = Model(robot)
    q = np.zeros(robot.dof)  # theta1 = theta2 = 0, base and joints locked: only q_F moves
    H = model.mass_matrix(q)[block, block]
    K = model.K_FF[block.start - 5 : None if block.stop is None else block.stop - 5,
                   block.start - 5 : None if block.stop is None else block.stop - 5]
    w2 = np.linalg.eigvals(np.linalg.solve(H, K))
    return np.sort(np.sqrt(w2.real))


def test_locked_frequencies_match_design_values():
    np.testing.assert_allclose(_locked_frequencies(RobotParams()), [1.3994, 8.2150, 15.933, 31.628], rtol=2e-4)


def test_locked_frequencies_tend_to_clamped_beam_values():
    # Each beam alone is a clamped-free cantilever once the masses at its tip vanish:
    # 6.215 and 38.95 rad/s. Link 2 rides on link 1's tip, so for link 1 the
    # tip load includes link 2 itself; with both beams free the coupled values stay lower.
    clamped = clamped_frequencies(50.0, 2.0, 2.0, 2)
    np.testing.assert_allclose(clamped, [6.2155, 38.952], rtol=1e-4)
    tiny = 1e-9
    link2 = _locked_frequencies(RobotParams(mE=tiny, IE=tiny), block=slice(7, 9))
    np.testing.assert_allclose(link2, clamped, rtol=1e-6)
    link1 = _locked_frequencies(RobotParams(mH=tiny, IH=tiny, mE=tiny, IE=tiny, mL2=tiny), block=slice(5, 7))
    np.testing.assert_allclose(link1, clamped, rtol=1e-6)
    # and the convergence is monotone in the tip load: halving the loads raises the first frequency
    w_heavy = _locked_frequencies(RobotParams(mE=0.1, IE=0.1), block=slice(7, 9))[0]
    w_light = _locked_frequencies(RobotParams(mE=0.05, IE=0.05), block=slice(7, 9))[0]
    assert w_heavy < w_light < clamped[0]


# ---------------------------------------------------------------- kinematics
def test_table2_inverse_kinematics_both_branches():
    robot = RobotParams()
    up = inverse_kinematics(robot, TABLE2_TASK, "up")
    down = inverse_kinematics(robot, TABLE2_TASK, "down")
    np.testing.assert_allclose(np.rad2deg(up[3:]), [20.537, -22.247], atol=1e-3)
    np.testing.assert_allclose(np.rad2deg(down[3:]), [-1.710, 22.247], atol=1e-3)
    for qr in (up, down):
        q = np.r_[qr, np.zeros(4)]
        np.testing.assert_allclose(Model(robot).task_state(q), TABLE2_TASK, atol=1e-12)


@settings(max_examples=50, deadline=None)
@given(
    x=st.floats(-3.0, 3.0), y=st.floats(-3.0, 3.0), th=st.floats(-3.0, 3.0),
    elbow=st.sampled_from(["up", "down"]), alpha=st.floats(-1.0, 1.0),
)
def test_inverse_kinematics_round_trips(x, y, th, elbow, alpha):
    robot = RobotParams(alpha=alpha)
    o2 = np.array([0.2, -0.2]) + robot.Lb * np.array([np.cos(th + alpha), np.sin(th + alpha)])
    target = o2 + np.array([x, y])
    assume(0.05 < np.hypot(x, y) < 3.95)  # within reach, away from the straight and folded arm
    task = (0.2, -0.2, th, *target)
    qr = inverse_kinematics(robot, task, elbow)
    assert (qr[4] < 0) == (elbow == "up")
    ps = Model(robot).task_state(np.r_[qr, np.zeros(4)])
    np.testing.assert_allclose(ps, task, atol=1e-10)


def test_out_of_reach_is_a_clear_error():
    with pytest.raises(KinematicsError, match="out of reach"):
        inverse_kinematics(RobotParams(), (0.0, 0.0, 0.0, 9.0, 0.0))


def test_initial_state_from_task_rates():
    robot = RobotParams()
    q, qd = initial_state(robot, TABLE2_TASK, task_rate=[0.01, 0.0, 0.02, -0.1, 0.05])
    J, _ = Model(robot).task_jacobian(q)
    np.testing.assert_allclose(J @ qd, [0.01, 0.0, 0.02, -0.1, 0.05], atol=1e-13)
