"""What a run must not pass off as a result: a singular task model reached at run time, a
deflection beyond the small-deflection model's range, and the zero-order hold's last sample."""

import math

import numpy as np
import pytest

from srfm_cli.controllers import make_controller
from srfm_cli.params import ImpactParams, RobotParams, ScenarioParams
from srfm_cli.simulate import VALID_DEFLECTION, RunConfig, simulate


def _goal_at_fold(theta2_deg):
    """An end-effector goal on the line from joint o2 to the Table 2 start at the distance where
    the arm (L1 = L2 = 2 m) has |theta2| = theta2_deg: 4 |cos(theta2 / 2)| from o2."""
    th = math.radians(10.0)
    o2 = np.array([0.2 + 0.5 * math.cos(th), -0.2 + 0.5 * math.sin(th)])
    u = np.array([4.3941, 1.1914]) - o2
    return tuple(o2 + 4.0 * abs(math.cos(math.radians(theta2_deg) / 2.0)) * u / np.linalg.norm(u))


def test_a_run_that_reaches_a_folded_arm_stops_with_the_reason():
    # a goal 0.1 deg from a folded arm (a study refuses it up front; here the configuration is
    # built directly): the task-space laws stop at |sin theta2| < 0.01 instead of commanding
    # 1e5 N m (measured before: status ok, a 96 m end-effector error, 190 m "deflections")
    run = simulate(RunConfig(controller=make_controller("nmpc_lqr"),
                             scenario=ScenarioParams(goal_end_effector=_goal_at_fold(179.9))))
    assert run.status == "diverged" and "task-space model is singular" in run.reason, (run.status, run.reason)


# the reference shift weighing the slow end-effector (ref_tip "slow"), which rides out a capture
# beyond the small-deflection range; the default design, which holds the actual tip, does not
SLOW_TIP = {"ref_tip": "slow", "ref_deflection": 6e-3, "ref_base": 2e-3, "ref_attitude_deg": 0.5}
HARD = ImpactParams(mass=10.0, velocity=(-0.8, 0.8))


@pytest.mark.parametrize("kind", ["nmpc_lqr", "smc_lqr"])
def test_a_hard_capture_is_flagged_beyond_the_small_deflection_range_and_the_default_is_not(kind):
    # 10 kg at (-0.8, 0.8) m/s bends link 1 by ~0.52 m (26% of its 2 m): the assumed-mode model
    # is a small-deflection model, the run is flagged; the default capture (peaks 0.17-0.19 m,
    # under 10%) is not
    hard = simulate(RunConfig(controller=make_controller(kind, **SLOW_TIP), impact=HARD))
    peak1 = np.max(np.abs(hard.timeseries["u1_tip"]))
    assert hard.status == "ok" and peak1 > VALID_DEFLECTION * 2.0
    assert f"the tip deflection of link 1 reached {peak1:.3g} m" in hard.warning and "model validity" in hard.warning
    # the default design holds the tip and folds the arm under this capture: diverged, and
    # flagged for the deflection it passed on the way
    default_hard = simulate(RunConfig(controller=make_controller(kind), impact=HARD))
    assert default_hard.status == "diverged" and "model validity" in default_hard.warning, default_hard.reason
    default = simulate(RunConfig(controller=make_controller(kind)))
    assert default.status == "ok" and "model validity" not in default.warning, default.warning
    assert np.max(np.abs(default.timeseries[["u1_tip", "u2_tip"]].to_numpy())) < VALID_DEFLECTION * 2.0


def test_a_deflection_beyond_the_link_length_is_no_result():
    # the hard capture on links 50x softer, no control: link 1's tip swings 2.7 m on a 2 m link
    # (measured), which the integrator follows without complaint: no result, whatever it reads
    run = simulate(RunConfig(controller=make_controller("none"), impact=ImpactParams(mass=10.0, velocity=(-0.8, 0.8)),
                             robot=RobotParams(EI1=1.0, EI2=1.0)))
    peak = np.max(np.abs(run.timeseries["u1_tip"]))
    assert peak > 2.0 and run.status == "diverged", (peak, run.status)
    assert f"the tip deflection of link 1 reached {peak:.3g} m, more than the link's length (2 m)" in run.reason


def test_the_last_record_of_a_held_input_is_the_held_sample():
    # a hold of 2^-7 s (7.8 ms: stable) recorded every 2^-8 s to t = 1 + 2^-8 s (binary fractions,
    # so that records and samples meet exactly): the sample taken at 1 s is held to the end, so the
    # final record's input equals the record at 1 s (the law evaluated afresh at the final instant
    # differs by the motion in 3.9 ms)
    tc = 2.0**-7
    run = simulate(RunConfig(controller=make_controller("smc_lqr", control_period=tc),
                             scenario=ScenarioParams(t_end=1.0 + tc / 2, record_dt=tc / 2),
                             impact=ImpactParams(enabled=False)))
    ts = run.timeseries
    assert run.status == "ok" and ts.t.iloc[-1] == 1.0 + tc / 2 and ts.t.iloc[-2] == 1.0
    inputs = ["Fx", "Fy", "tau_b", "tau_1", "tau_2"]
    np.testing.assert_array_equal(ts[inputs].iloc[-1].to_numpy(), ts[inputs].iloc[-2].to_numpy())
    assert not np.array_equal(ts[inputs].iloc[-2].to_numpy(), ts[inputs].iloc[-3].to_numpy())  # a new sample at 1 s
