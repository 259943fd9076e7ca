"""The example plug-in laws (examples/controllers) against independent closed loops that we
construct with known answers: the adaptive law's estimates converge to the true parameters; the
super-twisting law's sliding variable reaches zero in finite time and its integral state then
cancels the disturbance exactly."""

from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from srfm_cli.controllers.laws import LAW_SCRATCH
from srfm_cli.controllers.plugins import controller_class

EXAMPLES = Path(__file__).resolve().parents[1] / "examples" / "controllers"


def _law_call(law, t, z, M, Cp, J, e, ed, pdd, prm, nz):
    """One call of a law with a constructed task-space model (the arguments the framework passes)."""
    tau, dz = np.zeros(5), np.zeros(nz)
    nan = np.full((5, 5), np.nan)
    a = np.linalg.solve(M, Cp)
    ok = law(t, np.zeros(13), np.zeros(13), z, M, nan, Cp, a, J, M, Cp, a, e, ed, pdd, prm, tau, dz,
             np.zeros((LAW_SCRATCH, 5, 5)))
    assert ok
    return tau, dz


def _reference(t):
    """A persistently exciting desired motion: two sines per axis, distinct frequencies."""
    w1 = np.array([0.7, 1.1, 1.3, 0.9, 1.7])
    w2 = np.array([2.3, 1.9, 2.9, 3.1, 2.6])
    p = 0.1 * np.sin(w1 * t) + 0.05 * np.sin(w2 * t)
    v = 0.1 * w1 * np.cos(w1 * t) + 0.05 * w2 * np.cos(w2 * t)
    acc = -0.1 * w1**2 * np.sin(w1 * t) - 0.05 * w2**2 * np.sin(w2 * t)
    return p, v, acc


def test_adaptive_estimates_converge_to_the_true_inertia_scale_and_payload_mass(rng):
    # a constructed task-space plant tau = M_true p'' with M_true = (1 + s*) M0 + m* J_e^T [0 I]
    # (M0 = H J^-1 for a symmetric positive definite H and an arm-like J = [[I, 0], [A, B]]): with
    # a persistently exciting reference the estimates must reach (s*, m*) = (0.3, 2.0)
    cls = controller_class(str(EXAMPLES / "adaptive.py") + ":AdaptiveComputedTorque")
    ctrl = cls(lambda_=2.0, k=3.0, gamma=(20.0, 20.0))
    prm = ctrl.law_parameters(None)
    X = rng.normal(size=(5, 5))
    H = X @ X.T + 2.0 * np.eye(5)
    J = np.eye(5)
    J[3:5, :3] = rng.normal(scale=0.5, size=(2, 3))
    J[3:5, 3:5] = np.array([[1.2, 0.3], [-0.4, 0.9]])
    M0 = H @ np.linalg.inv(J)
    Mm = np.zeros((5, 5))
    Mm[:, 3:5] = J[3:5, :].T
    s_true, m_true = 0.3, 2.0
    M_true = (1.0 + s_true) * M0 + m_true * Mm
    law = cls.law

    def rhs(t, x):
        p, v, th = x[:5], x[5:10], x[10:]
        pd, vd, ad = _reference(t)
        tau, dz = _law_call(law, t, th.copy(), M0, np.zeros(5), J, p - pd, v - vd, ad, prm, 2)
        return np.r_[v, np.linalg.solve(M_true, tau), dz]

    sol = solve_ivp(rhs, (0.0, 80.0), np.zeros(12), rtol=1e-8, atol=1e-10, t_eval=[40.0, 80.0])
    assert sol.success
    est = sol.y[10:, -1]
    assert est[0] == pytest.approx(s_true, abs=2e-3) and est[1] == pytest.approx(m_true, abs=2e-2), est
    # and it converges, not wanders: closer at 80 s than at 40 s
    assert np.linalg.norm(est - [s_true, m_true]) < np.linalg.norm(sol.y[10:, 0] - [s_true, m_true])


def test_super_twisting_reaches_the_sliding_surface_in_finite_time_and_cancels_the_disturbance():
    # per axis p'' = tau + d(t), M = I, C p' = 0, d = 0.3 sin(2 t) (|d'| <= 0.6 = L): with
    # k2 = 1.0 > L and k1 = 1.5 >= 1.5 sqrt(L) the exact-sign law (boundary 0) drives
    # sigma = e' + Lambda e to zero in finite time and holds it there: then w = -d exactly.
    # Integrated with fixed steps h (the discrete algorithm's accuracy is O(h^2))
    cls = controller_class(str(EXAMPLES / "super_twisting.py") + ":SuperTwisting")
    ctrl = cls(lambda_=1.0, k1=(1.5,) * 5, k2=(1.0,) * 5, boundary=0.0)
    prm = ctrl.law_parameters(None)
    h, T = 1e-4, 8.0
    p, v, w = np.zeros(5), np.ones(5), np.zeros(5)  # sigma(0) = 1 on every axis
    eye = np.eye(5)
    sig = []
    for i in range(int(T / h)):
        t = i * h
        d = 0.3 * np.sin(2.0 * t)
        tau, dz = _law_call(cls.law, t, w, eye, np.zeros(5), eye, p, v, np.zeros(5), prm, 5)
        acc = tau + d
        p, v, w = p + h * v, v + h * acc, w + h * dz
        sig.append(np.max(np.abs(v + p)))
    sig = np.array(sig)
    t = np.arange(len(sig)) * h
    reached = t[np.nonzero(sig >= 1e-5)[0][-1]]  # from here on |sigma| < 1e-5 on every axis
    assert sig[0] > 0.5 and 0.5 < reached < 5.0, reached  # a finite reaching time ...
    assert np.max(sig[t >= reached + 1.0]) < 1e-7  # ... then on the surface to the accuracy O(h^2)
    d_end = 0.3 * np.sin(2.0 * T)
    np.testing.assert_allclose(w, -d_end * np.ones(5), atol=2e-3)
