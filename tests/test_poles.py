"""`srfm poles`' verdicts against what the loops do: error estimates of the eigenvalues on stiff
loops, slow but real instabilities, undamped zero dynamics, and sampled loops judged by their map
over one control period, settled by simulations."""

import numpy as np
import pytest

from srfm_cli.analysis import closed_loop_poles
from srfm_cli.controllers import make_controller
from srfm_cli.params import ImpactParams, ScenarioParams
from srfm_cli.simulate import RunConfig, simulate


def _poles(kind, **params):
    return closed_loop_poles(RunConfig(controller=make_controller(kind, **params)))


def test_stiff_rigid_loops_get_the_verdict_of_their_eigenvalues():
    # the rigid slow model's Jacobian has norms of 5e7-1e10 (poles near -2e5 to -5e5 1/s): a
    # tolerance proportional to ||J|| (1e-8 ||J|| = 0.5-100 1/s) read both loops as "marginal".
    # The eigenvalues do not move with the difference step: the paper's NMPC-LQR as written
    # grows at +0.115 1/s (its deflection grows to 180 mm in a run), the rigid NMPC with the
    # default reference shift decays at -0.231 1/s.
    paper = _poles("nmpc_lqr", slow_model="rigid", fast="paper")[0]
    shift = _poles("nmpc_lqr", slow_model="rigid")[0]
    assert np.max(np.abs(paper.eigenvalues)) > 1e5  # a stiff loop
    assert paper.verdict == "unstable" and paper.max_real == pytest.approx(0.1154, abs=2e-3)
    assert shift.verdict == "stable" and shift.max_real == pytest.approx(-0.231, abs=5e-3)
    for ps in (paper, shift):
        assert ps.tolerance < 1e-5 * abs(ps.max_real), (ps.point, ps.tolerance)


def test_a_slow_growth_is_an_instability_that_scales_with_the_input_weight():
    # the coupled NMPC without a fast part: the beams are zero dynamics of the servo, and the
    # input weight Rp leaves them a growth proportional to it (1.8e-5, 1.9e-4, 2.0e-3 1/s for
    # rp = 1e-8, 1e-7, 1e-6): a real instability, however slow, not a marginal mode
    growth = []
    for rp in (1e-8, 1e-7, 1e-6):
        before = _poles("nmpc_lqr", lqr=False, rp=rp)[0]
        assert before.verdict == "unstable", (rp, before.max_real, before.tolerance)
        growth.append(before.max_real)
    assert 8.0 < growth[1] / growth[0] < 12.0 and 8.0 < growth[2] / growth[1] < 12.0, growth
    # with rp = 0 the law inverts the model exactly: the beams are undamped, within the error
    exact = _poles("nmpc_lqr", lqr=False, rp=0.0)
    assert [ps.verdict for ps in exact] == ["marginal", "marginal"], [(ps.max_real, ps.tolerance) for ps in exact]


def test_undamped_zero_dynamics_are_marginal_and_pairs_are_complex():
    # SMC without a fast part: the beams' pairs are undamped (|zeta| < 1e-3) within the estimate
    for ps in _poles("smc_lqr", lqr=False):
        assert ps.verdict == "marginal", (ps.point, ps.max_real, ps.tolerance)
        pairs = ps.flexible_pairs()
        assert len(pairs) == 4 and max(abs(m.damping_ratio) for m in pairs) < 1e-3
        assert all(m.eigenvalue.imag > 0.1 for m in pairs)  # never a real pole among the pairs


@pytest.mark.parametrize("kind", ["smc_lqr", "nmpc_lqr"])
def test_a_sampled_loop_is_judged_by_its_map_over_one_period(kind):
    # a zero-order hold of 8 ms keeps both default composites stable at the initial pose, 10 ms
    # does not (measured before the capture: SMC +1.2 1/s, NMPC +23.5 1/s). Runs that hold that
    # pose (no motion, no capture) settle it: round-off (1e-16 m) dies out under a stable loop and
    # grows under an unstable one (SMC: to 1e-13 m in 20 s; NMPC: diverged within 2 s)
    still = ScenarioParams(t_end=20.0, goal_end_effector=ScenarioParams().end_effector, move=(0.0, 0.0))
    for period, verdict in ((0.008, "stable"), (0.010, "unstable")):
        before = _poles(kind, control_period=period)[0]
        assert before.verdict == verdict, (period, before.max_real, before.tolerance)
        run = simulate(RunConfig(controller=make_controller(kind, control_period=period), scenario=still,
                                 impact=ImpactParams(enabled=False)))
        t, u = run.timeseries.t.to_numpy(), np.abs(run.timeseries.u1_tip.to_numpy())
        first, last = u[t < 5.0].max(), u[t > t[-1] - 5.0].max()
        grows = run.status == "diverged" or last > 100.0 * first
        assert grows == (verdict == "unstable") and (grows or last < first), (period, run.status, first, last)
    # the continuous loop's verdict does not apply to the sampled one
    assert _poles(kind)[0].verdict == "stable"
