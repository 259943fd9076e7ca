"""Control laws against independent computations (issue: controllers and simulation)."""

import numpy as np
import pytest
from scipy.linalg import solve_continuous_are
from scipy.optimize import minimize

from srfm_cli.controllers import Design, make_controller
from srfm_cli.controllers.composite import lqr_gain, lqr_weights
from srfm_cli.errors import ParameterError
from srfm_cli.model.robot import Model
from srfm_cli.model.split import fast_subsystem, slow_model
from srfm_cli.params import RobotParams, ScenarioParams
from srfm_cli.trajectory import evaluate, pack_quintic

from .helpers import random_state


def _design(model, q):
    sc = ScenarioParams()
    return Design(model, q, pack_quintic(sc.start_task(), sc.goal_task(), *sc.move))


def _nmpc_cost(s, pd, pd1, pd2, Ts, Qp, Rp):
    """Cost of eq 64 with the Taylor prediction of eq 61, its gradient and Hessian."""

    def e_next(tau):
        pdd = s.Minv @ (tau - s.Cp)
        return (s.ps - pd) + Ts * (s.ps_dot - pd1) + 0.5 * Ts**2 * (pdd - pd2)

    def cost(tau):
        e = e_next(tau)
        return 0.5 * Qp * e @ e + 0.5 * Rp * tau @ tau

    def grad(tau):
        return 0.5 * Ts**2 * Qp * s.Minv.T @ e_next(tau) + Rp * tau

    H = 0.25 * Ts**4 * Qp * s.Minv.T @ s.Minv + Rp * np.eye(5)
    return cost, grad, lambda tau: H


@pytest.mark.parametrize("slow", ["rigid", "coupled"])
@pytest.mark.parametrize("rp", [1e-7, 1e-3])  # Table 3's Rp, and a heavier one where Rp matters
def test_nmpc_closed_form_equals_numerical_minimiser(rng, slow, rp):
    # eq 64: J = 1/2 e(t+Ts)^T Qp e(t+Ts) + 1/2 tau^T Rp tau with the Taylor prediction of eq 61
    model = Model(RobotParams())
    ctrl = make_controller("nmpc_lqr", lqr=False, slow_model=slow, rp=rp)
    for _ in range(5):
        q, qd = random_state(rng, 2, deflection=0.02, rate=0.2)
        design = _design(model, q)
        t = rng.uniform(0, 10)
        u = ctrl.input(design, t, q, qd)
        s = slow_model(model, q, qd, slow)
        pd, pd1, pd2 = (a[0] for a in evaluate(design.trajectory, [t]))
        cost, grad, hess = _nmpc_cost(s, pd, pd1, pd2, ctrl.horizon, ctrl.qp, ctrl.rp)
        res = minimize(cost, np.zeros(5), jac=grad, hess=hess, method="trust-exact",
                       options={"gtol": 1e-13})
        assert np.max(np.abs(u - res.x)) <= 1e-8 * np.max(np.abs(res.x)), (u, res.x)


def test_lqr_gain_solves_riccati_and_stabilises_fast_subsystem():
    model = Model(RobotParams())
    q = np.zeros(9)
    q[3], q[4] = 0.358, -0.388
    design = Design(model, q, pack_quintic(np.zeros(5), np.zeros(5), 0, 1))
    Q, R = lqr_weights(4, 1e4, 100.0, 0.1, 1.0)
    # Table 3: Q = 100 blkdiag(100 I4, I4), R = 0.1 blkdiag(I3, 10 I2)
    np.testing.assert_allclose(np.diag(Q), 100 * np.r_[np.full(4, 100.0), np.ones(4)])
    np.testing.assert_allclose(np.diag(R), 0.1 * np.r_[np.ones(3), np.full(2, 10.0)])
    K, P = lqr_gain(design, Q, R)
    A, B = fast_subsystem(model, q)
    residual = A.T @ P + P @ A - P @ B @ np.linalg.solve(R, B.T @ P) + Q
    assert np.max(np.abs(residual)) < 1e-8 * np.max(np.abs(Q))
    np.testing.assert_allclose(P, solve_continuous_are(A, B, Q, R), rtol=1e-8)
    np.testing.assert_allclose(K, np.linalg.solve(R, B.T @ P), rtol=1e-10, atol=1e-12)
    assert np.max(np.linalg.eigvals(A - B @ K).real) < 0


@pytest.mark.parametrize(("a", "q", "r"), [(0.0, 4.0, 1.0), (1.0, 1.0, 1.0), (-2.0, 3.0, 0.5)])
def test_scalar_lqr_has_the_closed_form_riccati_solution(a, q, r):
    # x' = a x + u, cost q x^2 + r u^2: the scalar Riccati equation 2 a P - P^2 / r + q = 0 has the
    # stabilising root P = r (a + sqrt(a^2 + q / r)), K = P / r, closed-loop pole -sqrt(a^2 + q / r)
    # (a = q = r = 1: P = 1 + sqrt(2); a = 0, q = 4: P = 2), through srfm's own LQR
    from srfm_cli.controllers.composite import _lqr

    K, P = _lqr(np.array([[a]]), np.array([[1.0]]), np.array([[q]]), np.array([[r]]))
    root = np.sqrt(a * a + q / r)
    assert P[0, 0] == pytest.approx(r * (a + root), rel=1e-12)
    assert K[0, 0] == pytest.approx((a + root), rel=1e-12)
    assert a - K[0, 0] == pytest.approx(-root, rel=1e-12)
    if (a, q, r) == (1.0, 1.0, 1.0):
        assert P[0, 0] == pytest.approx(1.0 + np.sqrt(2.0), rel=1e-12)


@pytest.mark.parametrize("fast", ["paper", "reference"])
def test_fast_part_gains_are_the_lqr_solution(fast):
    # What makes K the LQR gain, checked on the matrices themselves: P symmetric positive
    # definite, the continuous Riccati residual A^T P + P A - P B R^-1 B^T P + Q ~ 0 relative to
    # ||Q||, K = R^-1 B^T P and A - B K Hurwitz. The reference part with tolerances 8 decades
    # apart (base 1e-6 m, end-effector 1.1e-2 m). Measured residuals 6e-14 (paper) and 6e-15
    # (reference, cond(P) ~ 1e8) of max |Q|; the bound 1e-10. python-control's lqr (which calls
    # the same scipy solver: a check of the call, not of the solution) gives the same gains.
    import math

    import control

    from srfm_cli.controllers.composite import _lqr, reference_weights
    from srfm_cli.model.split import reference_design_model

    model = Model(RobotParams())
    q = np.zeros(9)
    q[3], q[4] = 0.358, -0.388
    design = Design(model, q, pack_quintic(np.zeros(5), np.zeros(5), 0, 1))
    if fast == "paper":
        ctrl = make_controller("nmpc_lqr", fast=fast)
        A, B = fast_subsystem(model, q)
        Q, R = lqr_weights(4, ctrl.lqr_q_deflection, ctrl.lqr_q_rate, ctrl.lqr_r_base, ctrl.lqr_r_joint)
        K, P = lqr_gain(design, Q, R)
    else:
        A, B = reference_design_model(model, q)
        Q, R = reference_weights(model, q, 2e-2, 1e-6, math.radians(1e-4), 1.1e-2, 0.2)
        K, P = _lqr(A, B, Q, R)
    assert np.max(np.abs(P - P.T)) <= 1e-12 * np.max(np.abs(P))
    np.linalg.cholesky(0.5 * (P + P.T))  # raises unless positive definite
    residual = A.T @ P + P @ A - P @ B @ np.linalg.solve(R, B.T @ P) + Q
    assert np.max(np.abs(residual)) < 1e-10 * np.max(np.abs(Q)), np.max(np.abs(residual)) / np.max(np.abs(Q))
    np.testing.assert_allclose(K, np.linalg.solve(R, B.T @ P), rtol=1e-10, atol=1e-12 * np.max(np.abs(K)))
    assert np.max(np.linalg.eigvals(A - B @ K).real) < 0
    Kc, _, _ = control.lqr(A, B, Q, R)
    np.testing.assert_allclose(K, Kc, rtol=1e-8, atol=1e-10 * np.max(np.abs(Kc)))


def test_smc_input_decouples_the_nominal_rigid_model(rng):
    # tau = M tau*: the nominal slow model's task acceleration equals tau* of eq 92
    model = Model(RobotParams())
    ctrl = make_controller("smc_lqr", lqr=False, slow_model="rigid")
    q, qd = random_state(rng, 2, deflection=0.0, rate=0.2)
    qd[5:] = 0
    design = _design(model, q)
    u = ctrl.input(design, 3.0, q, qd)
    s = slow_model(model, q, qd, "rigid")
    pdd = np.linalg.solve(s.M, u - s.Cp)
    pd, pd1, pd2 = (a[0] for a in evaluate(design.trajectory, [3.0]))
    e, ed = s.ps - pd, s.ps_dot - pd1
    sigma = ed + ctrl.lambda_ * e
    # inside the law: tau* = p_d'' - Lambda e' + M^-1 C p' - k sat(sigma/eps); p'' = tau* - M^-1 C p'
    ksat = (pd2 - ctrl.lambda_ * ed) - pdd
    sat = np.clip(sigma / ctrl.boundary_layer, -1, 1)
    k = ksat / sat
    assert np.allclose(k, k[0], rtol=1e-6) and k[0] > 0  # one common switching gain


def test_unknown_controller_and_parameter_are_named():
    with pytest.raises(ParameterError, match="kind: expected one of"):
        make_controller("mpc")
    with pytest.raises(ParameterError, match="horizn: not a parameter of controller kind 'nmpc_lqr'"):
        make_controller("nmpc_lqr", horizn=0.01)
    with pytest.raises(ParameterError, match="slow_model: expected 'coupled' or 'rigid'"):
        make_controller("smc_lqr", slow_model="exact")
    with pytest.raises(ParameterError, match="control_period"):
        make_controller("smc_lqr", control_period=-1.0)
