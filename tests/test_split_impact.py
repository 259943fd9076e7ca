"""Impact jump and singular-perturbation identities (docs/model.md)."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from srfm_cli.model.impact import capture, object_state, post_impact_robot, velocity_jump
from srfm_cli.model.robot import Model
from srfm_cli.model.split import fast_subsystem, quasi_steady_deflection, slow_model, w_blocks
from srfm_cli.params import ImpactParams, RobotParams

from .helpers import random_state


@settings(max_examples=30, deadline=None)
@given(
    seed=st.integers(0, 2**31), mo=st.floats(0.1, 20.0), io=st.floats(0.0, 5.0),
    vx=st.floats(-2, 2), vy=st.floats(-2, 2), wo=st.floats(-2, 2), modes=st.sampled_from([1, 2, 3]),
)
def test_capture_conserves_linear_and_angular_momentum(seed, mo, io, vx, vy, wo, modes):
    robot = RobotParams(modes=modes)
    impact = ImpactParams(mass=mo, inertia=io, velocity=(vx, vy), angular_velocity=wo)
    q, qd = random_state(np.random.default_rng(seed), modes)
    before = Model(robot).momentum(q, qd) + _object_momentum(Model(robot), q, impact)
    qd_plus = velocity_jump(robot, impact, q, qd)
    after = Model(post_impact_robot(robot, impact)).momentum(q, qd_plus)
    assert np.max(np.abs(after - before)) < 1e-10 * max(1.0, np.max(np.abs(before)))
    # the run's own residual (compiled, from the same jump) is that difference
    post = Model(post_impact_robot(robot, impact))
    _, residual = capture(Model(robot).p, post.p, q, qd, object_state(impact))
    assert residual == pytest.approx(np.max(np.abs(after - before)), rel=1e-6, abs=1e-12)


def _object_momentum(model, q, impact):
    """[Px, Py, Lz] of the free object just before capture, its centre at the end-effector."""
    xe, ye = model.task_state(q)[3:]
    mo, (vx, vy) = impact.mass, impact.velocity
    return np.array([mo * vx, mo * vy, mo * (xe * vy - ye * vx) + impact.inertia * impact.angular_velocity])


def test_post_impact_payload_and_energy_loss(rng):
    robot = RobotParams()
    impact = ImpactParams()
    post = post_impact_robot(robot, impact)
    assert post.mE == pytest.approx(0.1 + 2.5)
    assert post.IE == pytest.approx(0.1 + 0.1)
    q, qd = random_state(rng, 2)
    qd_plus = velocity_jump(robot, impact, q, qd)
    vx, vy = impact.velocity
    e_before = sum(Model(robot).energy(q, qd)) + 0.5 * impact.mass * (vx**2 + vy**2) + 0.5 * impact.inertia * 0.04
    e_after = sum(Model(post).energy(q, qd_plus))
    assert e_after < e_before  # a perfectly plastic capture dissipates energy
    # the jump H* q'+ = H q'- + J_E^T [mo vo; Io wo], with H* assembled here independently:
    # H* = H + J_E^T diag(mo, mo, Io) J_E (the object rides on the payload from then on)
    H = Model(robot).mass_matrix(q)
    JE = Model(robot).payload_jacobian(q)
    Hstar = H + JE.T @ np.diag([impact.mass, impact.mass, impact.inertia]) @ JE
    np.testing.assert_allclose(Model(post).mass_matrix(q), Hstar, rtol=1e-12, atol=1e-12 * np.max(np.abs(Hstar)))
    rhs = H @ qd + JE.T @ np.array([impact.mass * vx, impact.mass * vy, impact.inertia * impact.angular_velocity])
    np.testing.assert_allclose(Hstar @ qd_plus, rhs, rtol=1e-10, atol=1e-10 * np.max(np.abs(rhs)))


def _task_space_inertia(model, q):
    """M* of eq 22 (task space): A_TRR = H_RR J_R^-1, A_TRF = H_RF - H_RR J_R^-1 J_F, ..."""
    H = model.mass_matrix(q)
    J, _ = model.task_jacobian(q)
    JR, JF = J[:, :5], J[:, 5:]
    JRi = np.linalg.inv(JR)
    HRR, HRF, HFR, HFF = H[:5, :5], H[:5, 5:], H[5:, :5], H[5:, 5:]
    return np.block([[HRR @ JRi, HRF - HRR @ JRi @ JF], [HFR @ JRi, HFF - HFR @ JRi @ JF]])


def test_w_blocks_match_block_inverse_formulas(rng):
    model = Model(RobotParams())
    q, _ = random_state(rng, 2)
    q[5:] = 0.0
    M = _task_space_inertia(model, q)
    MRR, MRF, MFR, MFF = M[:5, :5], M[:5, 5:], M[5:, :5], M[5:, 5:]
    inv = np.linalg.inv
    # eq 42
    WRR = inv(MRR - MRF @ inv(MFF) @ MFR)
    WFF = inv(MFF - MFR @ inv(MRR) @ MRF)
    WFR = -inv(MFF) @ MFR @ WRR
    WRF = -inv(MRR) @ MRF @ WFF
    W = inv(M)
    for a, b in ((WRR, W[:5, :5]), (WRF, W[:5, 5:]), (WFR, W[5:, :5]), (WFF, W[5:, 5:])):
        np.testing.assert_allclose(a, b, rtol=1e-8, atol=1e-10 * np.abs(b).max())
    # the W blocks the fast subsystem needs equal those of the joint-space H^-1
    _, _, jFR, jFF = w_blocks(model, q)
    np.testing.assert_allclose(WFF, jFF, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(WFR, jFR, rtol=1e-9, atol=1e-12)
    # and the slow inertia of eq 50, (W_RR - W_RF W_FF^-1 W_FR)^-1, is the rigid H_RR J_R^-1
    slow = slow_model(model, q, np.zeros(model.n), "rigid")
    np.testing.assert_allclose(inv(WRR - WRF @ inv(WFF) @ WFR), slow.M, rtol=1e-8, atol=1e-8)


def test_slow_model_predicts_rigid_task_acceleration(rng):
    # M p'' + C p' = tau on the rigid robot: p_s'' from the joint-space q_R'' of H_RR q_R'' + c_R = tau
    model = Model(RobotParams())
    q, qd = random_state(rng, 2)
    q[5:] = 0.0
    qd[5:] = 0.0
    tau = np.array([1.0, -2.0, 0.5, 3.0, -1.0])
    H, c = model.mass_bias(q, qd)
    qrdd = np.linalg.solve(H[:5, :5], tau - c[:5])
    J, kap = model.task_jacobian(q, qd)
    pdd = J[:, :5] @ qrdd + kap
    s = slow_model(model, q, qd, "rigid")
    np.testing.assert_allclose(np.linalg.solve(s.M, tau - s.Cp), pdd, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(s.Minv @ s.M, np.eye(5), atol=1e-10)


def test_coupled_slow_model_predicts_rigid_task_acceleration_of_full_model(rng):
    # with the beams deflected and moving, the coupled model's M^-1 (tau - C p') is the
    # slow task acceleration J_R q_R'' + (dJ_R/dt) q_R' of the full flexible plant
    model = Model(RobotParams())
    q, qd = random_state(rng, 2, deflection=0.05, rate=0.5)
    tau = np.array([1.0, -2.0, 0.5, 3.0, -1.0])
    qdd = model.accel(q, qd, tau)
    qr, qdr = q.copy(), qd.copy()
    qr[5:] = 0
    qdr[5:] = 0
    J, kap = model.task_jacobian(qr, qdr)
    pdd = J[:, :5] @ qdd[:5] + kap
    s = slow_model(model, q, qd, "coupled")
    np.testing.assert_allclose(np.linalg.solve(s.M, tau - s.Cp), pdd, rtol=1e-9, atol=1e-11)


def test_quasi_steady_deflection_zeroes_the_flexible_acceleration(rng):
    # eq 48: at q_F = q_F_bar, with q_F' = 0 and the rigid state, q_F'' vanishes to first order in q_F.
    # Checked on the exact identity at q_F = 0: K q_F_bar = W_FF^-1 W_FR (tau - c_R) - c_F
    model = Model(RobotParams())
    q, qd = random_state(rng, 2)
    q[5:] = 0
    qd[5:] = 0
    tau = np.array([1.0, -2.0, 0.5, 3.0, -1.0])
    qbar = quasi_steady_deflection(model, q, qd, tau)
    H, c = model.mass_bias(q, qd)
    W = np.linalg.inv(H)
    rhs = np.linalg.solve(W[5:, 5:], W[5:, :5] @ (tau - c[:5])) - c[5:]
    np.testing.assert_allclose(model.K_FF @ qbar, rhs, rtol=1e-9, atol=1e-12)


def test_fast_subsystem_shapes_and_controllability():
    model = Model(RobotParams())
    q = np.zeros(model.n)
    q[3], q[4] = 0.36, -0.39
    A, B = fast_subsystem(model, q)
    assert A.shape == (8, 8) and B.shape == (8, 5)
    ctrb = np.hstack([np.linalg.matrix_power(A, i) @ B for i in range(8)])
    assert np.linalg.matrix_rank(ctrb) == 8
    # the open-loop fast poles are +-j eps w, w^2 the eigenvalues of W_FF K_FF (the free-floating
    # flexible frequencies at q_F = 0, W = H^-1): 10.52, 20.71, 85.99 and 107.56 rad/s here
    lam = np.linalg.eigvals(A)
    assert np.max(np.abs(lam.real)) < 1e-9
    qr = q.copy()
    W = np.linalg.inv(model.mass_matrix(qr))
    w = np.sort(np.sqrt(np.linalg.eigvals(W[5:, 5:] @ model.K_FF).real))
    np.testing.assert_allclose(np.sort(lam.imag[lam.imag > 0]), model.eps * w, rtol=1e-9)
    np.testing.assert_allclose(w, [10.52, 20.71, 85.99, 107.56], rtol=1e-3)


def test_closed_form_rigid_block_equals_the_rigid_rows_of_the_full_model(rng):
    from srfm_cli.model.taskspace import rigid_block, rigid_dynamics

    for modes in (1, 2, 3):
        robot = RobotParams(modes=modes, alpha=0.2, mL1=1.7, mL2=2.3)
        p = Model(robot).p
        for _ in range(5):
            q, qd = random_state(rng, modes)
            n = robot.dof
            H, c = np.empty((n, n)), np.empty(n)
            rigid_dynamics(p, q, qd, H, c)
            Hb, cb = np.zeros((n, n)), np.zeros(n)
            rigid_block(p, q, qd, Hb, cb)
            np.testing.assert_allclose(Hb[:5, :5], H[:5, :5], rtol=1e-12, atol=1e-12)
            np.testing.assert_allclose(cb[:5], c[:5], rtol=1e-11, atol=1e-12)
