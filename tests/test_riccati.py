"""The compiled LQR design (srfm_cli/controllers/riccati.py) against scipy and against what an
LQR must be: the Riccati residual, the stabilising solution, and the cases without one."""

import math

import numpy as np
import pytest
from scipy.linalg import solve_continuous_are

from srfm_cli.controllers import make_controller, riccati
from srfm_cli.controllers.composite import _lqr, reference_lqr, reference_weights, uncontrollable_modes
from srfm_cli.errors import ParameterError
from srfm_cli.model.robot import Model
from srfm_cli.model.split import reference_design_model
from srfm_cli.params import RobotParams

from .helpers import without_mode

POSES = [(0.6, 1.2), (0.3, 2.0), (1.0, 0.5), (-0.5, 1.5)]


def _design(delta, pose, tip="actual", damping=0.0):
    model = Model(RobotParams(damping_ratio=damping).scaled(delta))
    q = np.zeros(model.n)
    q[3:5] = pose
    c = make_controller("nmpc_lqr")
    A, B = reference_design_model(model, q)
    Q, R = reference_weights(model, q, c.ref_deflection, c.ref_base, math.radians(c.ref_attitude_deg),
                             c.ref_end_effector, c.ref_accel, tip)
    return A, B, Q, R


def _residual(A, B, Q, R, P):
    return np.linalg.norm(A.T @ P + P @ A - P @ B @ np.linalg.solve(R, B.T @ P) + Q) / np.linalg.norm(Q)


@pytest.mark.parametrize("tip", ["actual", "slow"])
@pytest.mark.parametrize("delta", [-0.2, 0.0, 0.2])
def test_reference_design_equals_scipy_on_the_default_tolerances(delta, tip):
    # the default tolerances put Q's diagonal across 1e2..1e12: the balanced Hamiltonian keeps
    # the residual at scipy's level (measured: gains within 1.6e-14 of scipy's, residuals
    # 4e-16-6e-15 of |Q|, scipy's 6e-15-3e-14); unbalanced it was 1e-11-1e-8
    for pose in POSES:
        A, B, Q, R = _design(delta, pose, tip)
        K, P = _lqr(A, B, Q, R)
        P0 = solve_continuous_are(A, B, Q, R)
        K0 = np.linalg.solve(R, B.T @ P0)
        assert np.max(np.abs(K - K0)) <= 1e-11 * np.max(np.abs(K0)), (pose, np.max(np.abs(K - K0)) / np.max(np.abs(K0)))
        assert _residual(A, B, Q, R, P) <= 1e-13, (pose, _residual(A, B, Q, R, P))
        np.testing.assert_array_equal(P, P.T)  # symmetric by construction
        assert np.min(np.linalg.eigvalsh(P)) > 0  # Q has a zero-weight block (s'), P stays positive definite
        assert np.max(np.linalg.eigvals(A - B @ K).real) < 0


def test_a_full_input_weight_matrix_is_honoured():
    # R not diagonal: the input is scaled by R's Cholesky factor, not its diagonal; the gain must
    # still be R^-1 B^T P of scipy's solution (a random well-conditioned problem, seeded)
    rng = np.random.default_rng(3)
    A = rng.normal(size=(6, 6))
    B = rng.normal(size=(6, 2))
    Q = np.diag(rng.uniform(0.1, 10, 6))
    R = np.array([[2.0, 0.7], [0.7, 1.0]])
    K, P = _lqr(A, B, Q, R)
    P0 = solve_continuous_are(A, B, Q, R)
    np.testing.assert_allclose(P, P0, rtol=1e-10, atol=1e-12 * np.max(np.abs(P0)))
    np.testing.assert_allclose(K, np.linalg.solve(R, B.T @ P0), rtol=1e-10, atol=1e-12)


def test_an_undamped_mode_the_input_cannot_reach_has_no_stabilising_solution():
    # x1'' = -x1 (unreached, undamped) and x2' = u: the Hamiltonian keeps +-i on the imaginary
    # axis, so it has no n stable eigenvalues; the error says so instead of returning a gain
    A = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    B = np.array([[0.0], [0.0], [1.0]])
    status, _, _ = riccati.care(A, B, np.eye(3), np.eye(1))
    assert status in (riccati.CARE_NO_SCHUR, riccati.CARE_NOT_STABILISING)
    with pytest.raises(ParameterError, match="no stabilising solution of the Riccati equation"):
        _lqr(A, B, np.eye(3), np.eye(1))
    with pytest.raises(ParameterError, match="LQR design failed"):  # R not positive definite
        _lqr(A, B, np.eye(3), -np.eye(1))


def test_a_damped_mode_the_shift_cannot_move_is_reported_with_a_stabilising_gain():
    # damped beams (zeta 0.02): a mode decoupled from the input leaves its open-loop damped
    # eigenvalue in the closed loop, so the design succeeds; the PBH test (run for damped beams
    # only) reports that mode, at its frequency
    A, B, Q, R = _design(0.0, POSES[0], damping=0.02)
    K, lost = reference_lqr(A, B, Q, R)
    assert lost == []
    B2, frequency = without_mode(A, B, 1)
    K2, lost2 = reference_lqr(A, B2, Q, R)
    assert len(lost2) == 1 and abs(lost2[0]) == pytest.approx(frequency, rel=1e-6), (lost2, frequency)
    closed = np.linalg.eigvals(A - B2 @ K2)
    assert np.max(closed.real) < 0
    assert np.min(np.abs(closed - lost2[0])) < 1e-6 * frequency  # that mode is left where it was
    assert uncontrollable_modes(A, B2, Q, R) == lost2


def test_the_design_and_the_runs_set_up_run_without_the_gil():
    # what lets two threads set up two runs at once: every compiled step of the design, the
    # capture's jump and the audit release the GIL
    from srfm_cli import simulate
    from srfm_cli.model import impact, split

    for fn in (riccati._care, riccati._pbh_lost, riccati._design_gain, riccati.reference_weights, riccati.stable_schur,
               split.design_model, impact.capture, simulate._audit_residuals, simulate._mass_linear):
        assert fn.targetoptions.get("nogil") is True, fn.__name__


def test_the_one_call_design_is_the_design_of_its_parts():
    # the design of a run (riccati.design_gain: model, weights and gain in one compiled call)
    # against the same steps called one by one from Python: equal to the bit
    from srfm_cli.controllers.composite import _unit_energy

    model = Model(RobotParams().scaled(0.1))
    q = np.zeros(model.n)
    q[3:5] = POSES[1]
    c = make_controller("smc_lqr")
    tol = (c.ref_base, math.radians(c.ref_attitude_deg), c.ref_end_effector, c.ref_accel)
    status, K, A, B, Q, R = riccati.design_gain(model.p, q, _unit_energy(model, c.ref_deflection), *tol, True)
    assert status == riccati.CARE_OK
    A1, B1 = reference_design_model(model, q)
    Q1, R1 = reference_weights(model, q, c.ref_deflection, *tol, "actual")
    K1, _ = _lqr(A1, B1, Q1, R1)
    for a, b in ((A, A1), (B, B1), (Q, Q1), (R, R1), (K, K1)):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(c.reference_gain(_pose_design(model, q))[0], K1)


def _pose_design(model, q):
    from srfm_cli.controllers import Design
    from srfm_cli.trajectory import pack_quintic

    return Design(model, q, pack_quintic(np.zeros(5), np.zeros(5), 0, 1))
