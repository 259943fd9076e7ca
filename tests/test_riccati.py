"""The compiled LQR design (srfm_cli/controllers/riccati.py) against scipy and against what an
LQR must be: the Riccati residual, the stabilising solution, and the cases without one."""

import math
import textwrap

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
# tolerances [m, m, rad, m, m/s^2] far from the shipped ones where the compiled solve's scaled
# residual (1.1e-11 of |Q| unscaled; scipy's 5.1e-13) fails its 1e-10 test (a seeded search)
REFUSED = {"delta": 0.269, "tolerances": (3.32e-4, 1.24, 9.31e-4, 2.25e-3, 2.69)}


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
    # axis: no stabilising solution exists, the compiled solve takes none (whichever of its tests
    # sees it first) and neither does scipy; the error says so instead of returning a gain
    A = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    B = np.array([[0.0], [0.0], [1.0]])
    status, _, _, _ = riccati.care(A, B, np.eye(3), np.eye(1))
    assert status != riccati.CARE_OK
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

    for fn in (riccati._care, riccati._pbh_lost, riccati._design_gain, riccati.reference_weights, riccati._stable_schur,
               split.design_model, impact.capture, simulate._audit_residuals, simulate._mass_linear):
        assert fn.targetoptions.get("nogil") is True, fn.__name__


def test_a_fresh_process_binds_lapack_before_its_first_solve():
    # the compiled solve finds LAPACK by a symbol the package gives LLVM at the first call of a
    # public entry point: in a new process (loading the cached code, nothing bound before) the
    # scalar LQR x' = x + u, q = r = 1 must come out as P = 1 + sqrt(2) (a missing binding crashes)
    import subprocess
    import sys

    code = ("import numpy as np; from srfm_cli.controllers import riccati; "
            "s, P, K, z = riccati.care(np.eye(1), np.eye(1), np.eye(1), np.eye(1)); print(s, repr(float(P[0, 0])))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    status, p = out.stdout.split()
    assert int(status) == riccati.CARE_OK and float(p) == pytest.approx(1.0 + math.sqrt(2.0), rel=1e-13)


def test_scipy_s_cython_lapack_loads_alone_and_scipy_linalg_still_imports_whole():
    # srfm_cli.lapack loads scipy's Cython BLAS and LAPACK without scipy.linalg (0.17-0.34 s); the
    # compiled code's first load does so itself (a run without the fast part, through simulate()
    # alone, imports no scipy.linalg), the routines' addresses are numba's, and a later import of
    # scipy.linalg gets both modules as its attributes and works
    import subprocess
    import sys

    code = textwrap.dedent("""
        import sys
        from srfm_cli.controllers import make_controller
        from srfm_cli.params import ScenarioParams
        from srfm_cli.simulate import RunConfig, simulate
        r = simulate(RunConfig(scenario=ScenarioParams(t_end=0.5), controller=make_controller("nmpc_lqr", {"lqr": False})))
        print(r.status, "scipy.linalg" in sys.modules, "scipy.linalg.cython_blas" in sys.modules)
        from srfm_cli import lapack
        from numba.extending import get_cython_function_address
        print(all(lapack.address(n) == get_cython_function_address(lapack.NAME, n) for n in ("dgees", "dgeev", "zgesvd")))
        import importlib.util
        import numpy as np
        importlib.util.find_spec("scipy.linalg")  # (a look-up without an import changes nothing)
        import scipy.linalg
        print(scipy.linalg.cython_lapack is sys.modules[lapack.NAME],
              scipy.linalg.cython_blas is sys.modules["scipy.linalg.cython_blas"],
              float(scipy.linalg.solve(2.0 * np.eye(2), np.ones(2))[0]))
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.split("\n")[:3] == ["ok False True", "True", "True True 0.5"], out.stdout


@pytest.mark.parametrize("eps", [1e-6, 1e-5, 1e-4])
def test_a_mode_barely_within_reach_is_reported_with_undamped_beams(eps, monkeypatch):
    # undamped beams, one mode coupled to the input only by eps of its share: the gain stabilises
    # it, barely (measured: closed-loop damping ratio 3.4e-6 at 1e-5, 3.4e-5 at 1e-4, below
    # WEAK_DAMPING), so the design's PBH test runs and the run's warning names that mode, as it
    # did when the test ran at every design; at 1e-6 the compiled solve is at the edge of its
    # accuracy: refused (the design goes the way of a failed one: scipy, then the PBH test) or,
    # with another OpenBLAS build, taken at a damping ratio of 3.4e-7 (seen with numpy 2.4 and
    # scipy 1.17): either way the PBH test runs and names the mode
    from srfm_cli.controllers import Design
    from srfm_cli.controllers import composite as C
    from srfm_cli.trajectory import pack_quintic

    A, B, Q, R = _design(0.0, POSES[0])
    B0, frequency = without_mode(A, B, 1)
    B2 = B0 + eps * (B - B0)
    status, _, K, zeta = riccati.care(A, B2, Q, R)
    weak = status == riccati.CARE_OK and zeta < 0.1 * C.WEAK_DAMPING
    assert weak if eps > 1e-6 else weak or status == riccati.CARE_INACCURATE, (status, zeta)
    lost = uncontrollable_modes(A, B2, Q, R)
    assert len(lost) == 1 and abs(lost[0]) == pytest.approx(frequency, rel=1e-6)
    # the same through a controller's design, with the design model's B replaced
    model = Model(RobotParams())
    q = np.zeros(model.n)
    q[3:5] = POSES[0]
    real = riccati.design_gain

    def weakened(*args):
        status, K, A_, B_, Q_, R_, zeta = real(*args)
        st, _, K2, z2 = riccati.care(A_, B0 + eps * (B_ - B0), Q_, R_)
        return st, K2, A_, B0 + eps * (B_ - B0), Q_, R_, z2

    C._reference_design.cache_clear()
    monkeypatch.setattr(riccati, "design_gain", weakened)
    notes = []
    make_controller("nmpc_lqr").pack(Design(model, q, pack_quintic(np.zeros(5), np.zeros(5), 0, 1)), notes)
    C._reference_design.cache_clear()
    assert len(notes) == 1 and f"{frequency:.3g} rad/s (PBH test)" in notes[0], notes


def test_a_design_the_compiled_solve_refuses_is_solved_by_scipy():
    # far from the shipped tolerances the Schur form of the generally balanced Hamiltonian can be
    # less accurate than scipy's QZ of the extended pencil, or miss the stable subspace: _lqr then
    # takes scipy's solution, so no design scipy solves is refused or solved worse
    model = Model(RobotParams().scaled(REFUSED["delta"]))
    q = np.zeros(model.n)
    q[3:5] = POSES[0]
    A, B = reference_design_model(model, q)
    Q, R = reference_weights(model, q, *REFUSED["tolerances"], "actual")
    status, *_ = riccati.care(A, B, Q, R)
    assert status != riccati.CARE_OK
    K, P = _lqr(A, B, Q, R)
    P0 = solve_continuous_are(A, B, Q, R)
    np.testing.assert_array_equal(P, P0)
    assert np.max(np.linalg.eigvals(A - B @ K).real) < 0
