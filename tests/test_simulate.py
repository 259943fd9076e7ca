"""Closed-loop runs of the paper scenario (issue: controllers and simulation)."""

import numpy as np
import pytest

from srfm_cli.controllers import make_controller
from srfm_cli.model.robot import Model, coordinate_names
from srfm_cli.params import ImpactParams, RobotParams, ScenarioParams
from srfm_cli.simulate import RunConfig, simulate
from srfm_cli.trajectory import evaluate, pack_quintic

RIGID_CHANNELS = ("e_xb", "e_yb", "e_theta0", "e_xe", "e_ye")


def run(kind, scenario=None, impact=None, **params):
    cfg = RunConfig(controller=make_controller(kind, **params), scenario=scenario or ScenarioParams(),
                    impact=impact or ImpactParams())
    return simulate(cfg)


@pytest.fixture(scope="module")
def paper_runs():
    """The paper scenario, no uncertainty, coupled slow model without the LQR part: the
    combination that is stable and non-stiff (README: reproduction)."""
    return {k: run(k, lqr=False) for k in ("nmpc_lqr", "smc_lqr")}


def test_free_post_impact_motion_conserves_energy_and_momentum():
    sc = ScenarioParams(t_end=8.0, rtol=1e-11, atol=1e-13)
    r = run("none", scenario=sc)
    assert r.status == "ok", r.reason
    ts = r.timeseries
    post = ts[ts.t >= 5.0]
    E = post["energy"].to_numpy()
    assert np.max(np.abs(E - E[0])) < 1e-8 * E[0]
    for col in ("px", "py", "lz"):
        x = post[col].to_numpy()
        assert np.max(np.abs(x - x[0])) < 1e-8 * np.max(np.abs(post[["px", "py", "lz"]].to_numpy()))
    # the robot was at rest: after capture the total momentum is the object's
    imp = ImpactParams()
    xe, ye = ts.loc[ts.t < 5.0, ["xe", "ye"]].to_numpy()[-1]
    expected = [imp.mass * imp.velocity[0], imp.mass * imp.velocity[1],
                imp.mass * (xe * imp.velocity[1] - ye * imp.velocity[0]) + imp.inertia * imp.angular_velocity]
    np.testing.assert_allclose(post[["px", "py", "lz"]].to_numpy()[0], expected, rtol=1e-9, atol=1e-12)
    assert r.metrics["audit_energy"] < 1e-8 and r.metrics["audit_momentum"] < 1e-8


def test_audit_balances_energy_with_input_work(paper_runs):
    # controlled runs: E(t) - E(t0) equals the work of the inputs; momentum changes by the impulse
    for r in paper_runs.values():
        assert r.status == "ok", r.reason
        assert r.metrics["audit_energy"] < 1e-6
        assert r.metrics["audit_momentum"] < 1e-6
        assert r.metrics["jump_momentum_residual"] < 1e-10


def test_smc_sigma_stays_in_boundary_layer(paper_runs):
    r = paper_runs["smc_lqr"]
    ts = r.timeseries
    ctrl = make_controller("smc_lqr", lqr=False)
    sc = ScenarioParams()
    model = Model(RobotParams())
    tr = pack_quintic(sc.start_task(), sc.goal_task(), *sc.move)
    names = list(coordinate_names(2))
    q = ts[names].to_numpy()
    qd = ts[[f"{n}_dot" for n in names]].to_numpy()
    pd, pd1, _ = evaluate(tr, ts.t.to_numpy())
    sigma = np.empty((len(ts), 5))
    for i in range(len(ts)):
        qr = q[i].copy()
        qr[5:] = 0
        J, _ = model.task_jacobian(qr)
        e = ts[list(RIGID_CHANNELS)].to_numpy()[i]
        sigma[i] = (J[:, :5] @ qd[i, :5] - pd1[i]) + ctrl.lambda_ * e
    inside = np.all(np.abs(sigma) <= ctrl.boundary_layer, axis=1)
    t = ts.t.to_numpy()
    assert np.all(inside[t < 5.0])  # nominal tracking from rest: in the layer from the start
    after = t >= 5.3
    first = np.argmax(inside & after)
    assert inside[first] and t[first] < 8.0  # re-enters after the blackout within 2.7 s
    assert np.all(inside[first:])  # and stays


def test_nmpc_beats_smc_on_rigid_coordinates(paper_runs):
    # the paper's ordering, without the fast part (coupled slow model). Measured SMC / NMPC
    # ratios of the medians: base x 5.0, y 3.5, attitude 2.47, end-effector x 1906, y 21063;
    # the bounds leave 15-20% (base, attitude) and 2x (end-effector) of margin
    n, s = paper_runs["nmpc_lqr"].metrics, paper_runs["smc_lqr"].metrics
    for ch, ratio in (("e_xb", 4.0), ("e_yb", 3.0), ("e_theta0", 2.0), ("e_xe", 1000.0), ("e_ye", 1e4)):
        assert n[f"{ch}_median"] * ratio < s[f"{ch}_median"], ch
    # NMPC alone holds the base to the paper's ~1e-6 m and the attitude to ~1e-4 deg over the
    # last 5 s (measured 1.9e-6 / 2.5e-6 m and 1.34e-4 deg)
    assert n["e_xb_tail_max"] < 2.5e-6 and n["e_yb_tail_max"] < 3e-6
    assert np.rad2deg(n["e_theta0_tail_max"]) < 2e-4


def test_tighter_tolerances_change_max_errors_below_one_percent(paper_runs):
    tight = ScenarioParams(rtol=1e-9, atol=1e-11, dt=0.005)
    for kind, r in paper_runs.items():
        rt = run(kind, scenario=tight, lqr=False)
        for ch in (*RIGID_CHANNELS, "u1_tip", "u2_tip"):
            a, b = r.metrics[f"{ch}_max"], rt.metrics[f"{ch}_max"]
            assert abs(a - b) < 0.01 * abs(b), (kind, ch, a, b)


def test_stiff_loop_stops_quickly_with_advice():
    # coupled NMPC + the paper's LQR: closed-loop poles near -2.6e4 1/s; the explicit method
    # chosen as such stops the run and says what to do
    r = run("nmpc_lqr", scenario=ScenarioParams(method="dop853"), fast="paper")
    assert r.status == "stiff"
    assert 'scenario.method = "auto"' in r.reason and '"radau"' in r.reason
    assert r.stats["t_reached"] < 1.0 and r.stats["rhs_evaluations"] < 10_000


def test_radau_matches_explicit_method_on_a_non_stiff_loop():
    sc = ScenarioParams(t_end=6.0)
    a = run("nmpc_lqr", scenario=sc, lqr=False)
    b = run("nmpc_lqr", scenario=ScenarioParams(t_end=6.0, method="radau"), lqr=False)
    assert a.status == b.status == "ok"
    for col in ("xb", "theta1", "d1_1", "e_xe", "Fx"):
        x, y = a.timeseries[col].to_numpy(), b.timeseries[col].to_numpy()
        assert np.max(np.abs(x - y)) < 1e-4 * max(np.max(np.abs(x)), 1e-9), col


def test_compiled_radau_matches_scipy_radau_on_a_stiff_loop():
    # the rigid SMC with the paper's LQR is stiff (poles near -1e5 1/s): the compiled Radau IIA
    # against scipy's implementation of the same method on the same compiled right-hand side
    from scipy.integrate import solve_ivp

    from srfm_cli import integrator as ig
    from srfm_cli.controllers import Design

    sc = ScenarioParams(t_end=0.5, method="radau", move=(0.0, 1.0))
    r = run("smc_lqr", scenario=sc, impact=ImpactParams(enabled=False), slow_model="rigid", fast="paper")
    assert r.status == "ok", r.reason
    model = Model(RobotParams())
    ts = r.timeseries
    names = coordinate_names(model.modes)
    q0 = ts.loc[0, names].to_numpy()
    qd0 = ts.loc[0, [f"{c}_dot" for c in names]].to_numpy()
    cp = make_controller("smc_lqr", slow_model="rigid", fast="paper").pack(
        Design(model, q0, pack_quintic(sc.start_task(), sc.goal_task(), *sc.move)))
    ctrl = make_controller("smc_lqr", slow_model="rigid", fast="paper")
    args = (model.p, cp, ctrl.compiled_law(), model.p, True, False, np.zeros(5))
    sol = solve_ivp(lambda t, y: ig.rhs_vector(t, y, *args)[0], (0.0, 0.5), np.r_[q0, qd0, np.zeros(ig.NAUX)],
                    method="Radau", jac=lambda t, y: ig.rhs_jacobian(t, y, *args), rtol=1e-10,
                    atol=np.r_[np.full(2 * model.n, 1e-12), np.full(ig.NAUX, 1e-6)])
    assert sol.success
    for col in ("theta1", "theta2", "d1_1", "d2_1"):
        ref = names.index(col)
        x = ts[col].to_numpy()[-1]
        assert abs(x - sol.y[ref, -1]) < 1e-6 * max(np.max(np.abs(ts[col])), 1e-9), col


def test_zero_order_hold_under_radau():
    sc = ScenarioParams(t_end=1.0, record_dt=0.001, method="radau")
    r = run("smc_lqr", scenario=sc, lqr=False, control_period=0.002)
    assert r.status == "ok", r.reason
    u = r.timeseries["tau_1"].to_numpy()[:-1]
    np.testing.assert_array_equal(u[0::2], u[1::2])
    assert np.any(np.diff(u[0::2]) != 0)


def test_zero_order_hold_holds_inputs_between_samples():
    sc = ScenarioParams(t_end=2.0, record_dt=0.001)
    r = run("smc_lqr", scenario=sc, lqr=False, control_period=0.002)
    assert r.status == "ok", r.reason
    u = r.timeseries["tau_1"].to_numpy()[:-1]
    # record every 1 ms, sample every 2 ms: pairs of equal values
    np.testing.assert_array_equal(u[0::2], u[1::2])
    assert np.any(np.diff(u[0::2]) != 0)


def test_sampled_loop_with_slow_sampling_is_unstable_and_says_so():
    # SMC's boundary-layer pole k/eps_b ~ 182 1/s: a 20 ms hold (182 * 0.02 > 2) cannot hold it
    r = run("smc_lqr", scenario=ScenarioParams(t_end=3.0), lqr=False, control_period=0.02)
    assert r.status == "diverged" and "divergence" in r.reason


def test_saturation_limits_every_input():
    sc = ScenarioParams(t_end=8.0)
    r = run("nmpc_lqr", scenario=sc, lqr=False, saturation=50.0)
    for u in ("Fx", "Fy", "tau_b", "tau_1", "tau_2"):
        assert r.metrics[f"{u}_peak"] <= 50.0 + 1e-12
    assert max(r.metrics[f"{u}_peak"] for u in ("Fx", "Fy")) == pytest.approx(50.0)  # it did bind


def test_failures_are_statuses_not_exceptions():
    far = run("none", scenario=ScenarioParams(goal_end_effector=(9.0, 0.0)))
    assert far.status == "failed" and "out of reach" in far.reason
    loose = run("none", scenario=ScenarioParams(divergence_bound=0.3))
    assert loose.status == "diverged" and "divergence" in loose.reason
    assert loose.timeseries.t.iloc[-1] < 20.0  # what was recorded up to the divergence is kept


def test_lqr_rescheduling_changes_the_gain_only_after_the_first_update():
    sc = ScenarioParams(t_end=1.0, method="radau", move=(0.0, 1.0))
    imp = ImpactParams(enabled=False)
    fixed = run("smc_lqr", scenario=sc, impact=imp, slow_model="rigid", fast="paper")
    moving = run("smc_lqr", scenario=sc, impact=imp, slow_model="rigid", fast="paper", lqr_update=0.5)
    assert fixed.status == moving.status == "ok"
    a, b = fixed.timeseries, moving.timeseries
    early, late = a.t < 0.5 - 1e-9, a.t > 0.5 + 1e-9
    # before the update the runs differ only by the integrator's step pattern (the segment ends
    # at 0.5 s in one of them); after it the new gain changes the input far beyond that
    d_early = np.max(np.abs(a.loc[early, "tau_1"].to_numpy() - b.loc[early, "tau_1"].to_numpy()))
    d_late = np.max(np.abs(a.loc[late, "tau_1"].to_numpy() - b.loc[late, "tau_1"].to_numpy()))
    assert d_early < 1e-4 * np.max(np.abs(a["tau_1"]))
    assert d_late > 100 * d_early


@pytest.mark.parametrize("kind", ["smc_lqr", "nmpc_lqr"])
@pytest.mark.parametrize("captured", [False, True])
@pytest.mark.parametrize("delta", [0.0, 0.17])
@pytest.mark.parametrize("fast", ["off", "reference"])
def test_shared_dynamics_evaluation_equals_the_direct_plant(rng, kind, captured, delta, fast):
    # rhs evaluates the nominal dynamics once and derives the perturbed plant's by mass-linearity:
    # H_plant = s H_nom - (s - 1) H_object; it must equal the plant's own dynamics to round-off
    # (the three branches: s = 1, s != 1 before the capture, s != 1 with the object; in the
    # first two the plant solves with the factor of H that the law's coupled slow model left)
    from srfm_cli import integrator as ig
    from srfm_cli.controllers import Design
    from srfm_cli.controllers import layout as L
    from srfm_cli.model import kernel as k
    from srfm_cli.model.impact import post_impact_robot

    from .helpers import random_state

    imp = ImpactParams()
    nominal = RobotParams()
    plant = nominal.scaled(delta)
    if captured:
        nominal, plant = post_impact_robot(nominal, imp), post_impact_robot(plant, imp)
    pn = Model(nominal).p.copy()
    if captured:
        pn[k.P_MO], pn[k.P_IO] = imp.mass, imp.inertia
    ctrl = make_controller(kind, lqr=fast != "off")
    sc = ScenarioParams()
    for _ in range(5):
        q, qd = random_state(rng, 2, deflection=0.05, rate=0.3)
        cp = ctrl.pack(Design(Model(nominal), q, pack_quintic(sc.start_task(), sc.goal_task(), *sc.move)))
        z = rng.uniform(-0.01, 0.01, ctrl.state_size)  # the reference shift and its rate
        y = np.r_[q, qd, z, np.zeros(ig.NAUX)]
        law = ctrl.compiled_law()
        direct, u1, s1 = ig.rhs_vector(2.0, y, Model(plant).p, cp, law, pn, True, False, np.zeros(5))
        cp[L.CP_SHARE] = 1.0
        shared, u2, s2 = ig.rhs_vector(2.0, y, Model(plant).p, cp, law, pn, True, False, np.zeros(5))
        assert s1 == s2 == 0
        np.testing.assert_allclose(u2, u1, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(shared, direct, rtol=1e-9, atol=1e-9 * np.max(np.abs(direct)))


def test_tail_window_is_the_last_seconds_after_the_blackout():
    # Computed-torque PD (no fast part, modal damping 0.5) on a 3 s move deflects the beams; a
    # light object at rest is captured at 4 s (0.1 s blackout), which barely excites them.
    # Measured: |u1_tip| 0.233 m before the resume within the last 5 s (1-4.1 s) against 0.153 m
    # after it; |e_xb| 1.8e-3 m after the resume against 3.7e-6 m in the last 1 s (the PD's double
    # pole at -10 1/s). So with a 5 s tail a window reaching back before the resume would read
    # the larger deflection, and with a 1 s tail a window that were the whole post-blackout record
    # the larger error. The expected values come from the stored series over
    # t >= max(t_resume, t_end - tail), and the rms (to round-off) tells any sample too many or
    # too few, e.g. the blackout's own samples.
    imp = ImpactParams(t=4.0, duration=0.1, mass=0.01, inertia=0.0, velocity=(0.0, 0.0), angular_velocity=0.0)
    t_resume, t_end = imp.t + imp.duration, 6.0
    robot = RobotParams(damping_ratio=0.5)
    for tail in (5.0, 1.0):
        sc = ScenarioParams(t_end=t_end, move=(0.0, 3.0), tail=tail)
        r = simulate(RunConfig(robot=robot, controller=make_controller("pd"), scenario=sc, impact=imp))
        assert r.status == "ok", r.reason
        ts = r.timeseries
        t = ts.t.to_numpy()
        after = t >= t_resume - 1e-9
        window = after & (t >= t_end - tail - 1e-9)
        for ch in ("e_xb", "e_theta0", "e_xe", "e_xe_actual", "u1_tip", "u2_tip"):
            x = np.abs(ts[ch].to_numpy())
            assert r.metrics[f"{ch}_tail_max"] == x[window].max(), (tail, ch)
            assert r.metrics[f"{ch}_tail_rms"] == pytest.approx(np.sqrt(np.mean(x[window] ** 2)), rel=1e-12), (tail, ch)
            assert r.metrics[f"{ch}_max"] == x[after].max(), (tail, ch)
        if tail == 5.0:  # the case tells a window that reaches before the resume
            u1 = np.abs(ts["u1_tip"].to_numpy())
            assert u1[(t >= t_end - tail - 1e-9) & ~after].max() > 1.3 * u1[after].max()
        else:  # and one that ignores the tail's length
            e = np.abs(ts["e_xb"].to_numpy())
            assert e[window].max() < 0.01 * e[after].max()


@pytest.mark.parametrize("method", ["dop853", "radau"])
def test_step_budget_counts_step_attempts_under_every_method(method):
    # Radau on the paper's SMC-LQR as written (stiff: it rejects steps early on), DOP853 on the
    # default composite: both stop at 60 attempts, accepted and rejected together
    sc = ScenarioParams(t_end=1.0, method=method, max_steps=60, move=(0.0, 1.0))
    params = {"slow_model": "rigid", "fast": "paper"} if method == "radau" else {}
    r = run("smc_lqr", scenario=sc, impact=ImpactParams(enabled=False), **params)
    assert r.status == "failed" and "step budget" in r.reason
    assert r.stats["steps"] + r.stats["rejected_steps"] == 60
    if method == "radau":
        assert r.stats["rejected_steps"] > 0  # so that accepted steps alone would not have reached it


def test_underflow_is_its_own_status():
    from srfm_cli import integrator as ig

    assert ig.STATUS_TEXT[ig.ST_UNDERFLOW] and ig.ST_UNDERFLOW not in (ig.ST_OK, ig.ST_BUDGET, ig.ST_STIFF)
    # an interval shorter than the smallest step the integrators accept
    model = Model(RobotParams())
    from srfm_cli.model.robot import initial_state

    q, qd = initial_state(RobotParams(), ScenarioParams().start_task())
    y = np.r_[q, qd, np.zeros(ig.NAUX)]
    rec_t = np.array([0.0])
    Y, U = np.zeros((1, y.size)), np.zeros((1, 5))
    for method in ("dop853", "radau"):
        # at t = 1e13 s the time's resolution (1e-14 t = 0.1 s) exceeds the largest step, 1 ms
        from srfm_cli.controllers.api import no_law

        args = (model.p, np.zeros(200), no_law.handle(), model.p, False, 0.0, 0.0, True, np.zeros(5), y, 1e13,
                1e13 + 100.0, rec_t, Y, U, 1, 1e-6, 1e-8, 1e-3, 100, 1e3, np.zeros(3, np.int64))
        if method == "dop853":
            code, t_reached, y_out, ri = ig.rk_segment(*args, *ig.TABLEAUS["dop853"])
        else:
            from srfm_cli.radau import radau_segment

            code, t_reached, y_out, ri = radau_segment(*args)
        # it stops before its first step, not after a step of nothing, nor on the step budget
        assert code == ig.ST_UNDERFLOW, (method, code)
        assert t_reached == 1e13 and ri == 1 and np.array_equal(y_out, y), method
    assert ig.STATUS_TEXT[ig.ST_UNDERFLOW] == "the integrator's step size fell below round-off"


@pytest.mark.parametrize("method", [
    "dop853",
    "radau",
])
def test_a_singular_law_is_reported_as_the_first_failure(method):
    # NMPC without the fast part tracks (to 1e-7 m) a radial path to a goal 1e-6 m inside the
    # reach L1 + L2: the law stops when |sin theta2| falls below 0.01, the first thing that goes
    # wrong. The failed step is retried shorter down to 1e-10 s, so the run ends where the arm
    # crosses that bound: the desired path does at t* (brentq on the inverse kinematics), the
    # run measured 1.4e-4 s later (its 7e-8 m tracking error times d theta2 / dr ~ 1 / theta2);
    # a status that a later evaluation overwrote would be some other text or a later time
    from scipy.optimize import brentq

    from srfm_cli import integrator as ig
    from srfm_cli.model.robot import inverse_kinematics

    robot, sc0 = RobotParams(), ScenarioParams()
    th0 = np.deg2rad(sc0.theta0_deg)
    o2 = np.array(sc0.base) + robot.Lb * np.array([np.cos(th0), np.sin(th0)])
    radial = (np.array(sc0.end_effector) - o2) / np.linalg.norm(np.array(sc0.end_effector) - o2)
    goal = o2 + (robot.L1 + robot.L2 - 1e-6) * radial
    sc = ScenarioParams(t_end=3.0, move=(0.0, 2.0), goal_end_effector=tuple(goal), method=method)
    r = run("nmpc_lqr", scenario=sc, impact=ImpactParams(enabled=False), lqr=False)
    t_stop = r.stats["t_reached"]
    assert r.status == "diverged"
    assert r.reason == f"t = {t_stop:.4f} s: {ig.STATUS_TEXT[ig.ST_LAW_SINGULAR]}", r.reason
    traj = pack_quintic(sc.start_task(), sc.goal_task(), *sc.move)
    t_star = brentq(lambda t: abs(np.sin(inverse_kinematics(robot, evaluate(traj, [t])[0][0])[4])) - 0.01,
                    0.5, 2.0, xtol=1e-12)
    assert abs(t_stop - t_star) < 1e-3, (t_stop, t_star)
    assert np.all(np.abs(np.sin(r.timeseries["theta2"])) > 0.01)  # every recorded sample is before it
    # a failed evaluation returns before the plant and leaves its stage derivative as it was, so a
    # run cannot show a law failure followed by an inertia failure in one step: the rule that
    # combines them is checked on its own (codes are small integers: 1 | 2 would read as 3, budget)
    assert ig.first_failure(ig.ST_LAW_SINGULAR, ig.ST_INERTIA) == ig.ST_LAW_SINGULAR
    assert ig.first_failure(ig.ST_OK, ig.ST_INERTIA) == ig.ST_INERTIA


def test_an_unexpected_exception_is_status_error_with_its_traceback(monkeypatch):
    from srfm_cli import simulate as sim

    def broken(*args):
        raise ZeroDivisionError("a defect")

    monkeypatch.setattr(sim, "_derive", broken)
    monkeypatch.setenv(sim.RAISE_ENV, "1")
    with pytest.raises(ZeroDivisionError):
        sim.simulate(RunConfig(scenario=ScenarioParams(t_end=0.1)))
    monkeypatch.delenv(sim.RAISE_ENV)
    r = sim.simulate(RunConfig(scenario=ScenarioParams(t_end=0.1)))
    assert r.status == "error" and r.reason == "ZeroDivisionError: a defect"
    assert "Traceback" in r.traceback and "broken" in r.traceback
    # an SrfmError is an ordinary failed run
    far = sim.simulate(RunConfig(scenario=ScenarioParams(goal_end_effector=(9.0, 0.0))))
    assert far.status == "failed" and far.traceback == ""


def test_pd_and_dopri5_and_the_elbow_down_branch_run_the_paper_scenario():
    # computed-torque PD on the coupled model, no fast part: the slow error obeys
    # e'' + 20 e' + 100 e = 0 after the blackout (a double pole at -10 1/s): from 1.3 cm at
    # t = 3.3 s it is below 1e-9 m at 8 s (measured 4e-16)
    pd_run = run("pd", scenario=ScenarioParams(t_end=8.0, move=(0.0, 6.0)), impact=ImpactParams(t=3.0))
    assert pd_run.status == "ok" and pd_run.metrics["e_xe_max"] > 1e-2
    assert abs(pd_run.metrics["e_xe_final"]) < 1e-9 and abs(pd_run.metrics["e_xb_final"]) < 1e-9
    a = run("smc_lqr", scenario=ScenarioParams(t_end=6.0, method="dopri5"), lqr=False)
    b = run("smc_lqr", scenario=ScenarioParams(t_end=6.0, method="dop853"), lqr=False)
    assert a.status == b.status == "ok" and a.stats["rhs_evaluations"] != b.stats["rhs_evaluations"]
    for ch in ("e_xb_max", "u1_tip_max"):  # two methods, one solution
        assert a.metrics[ch] == pytest.approx(b.metrics[ch], rel=1e-3), ch
    down = run("nmpc_lqr", scenario=ScenarioParams(t_end=6.0, elbow="down"))
    assert down.status == "ok" and down.timeseries["theta2"].iloc[0] > 0
    assert down.timeseries["theta2"].iloc[0] == pytest.approx(np.deg2rad(22.247), abs=1e-5)


def _peak_decay_rate(t, u):
    """Slope [1/s] of a straight-line fit of log |u| at its local maxima (the log decrement per
    unit time of a free vibration)."""
    a = np.abs(u)
    peak = (a[1:-1] > a[:-2]) & (a[1:-1] >= a[2:])
    return np.polyfit(t[1:-1][peak], np.log(a[1:-1][peak]), 1)[0]


def test_modal_damping_decays_a_clamped_beam_at_zeta_omega():
    # Computed-torque PD on the coupled model holds the rigid coordinates to round-off once a
    # 1 s move has ended (measured rigid rates ~1e-8 after 1.5 s): link 1 is then a cantilever
    # clamped at the joint, and with the hub, payload and link 2 vanishing (1e-9, 1e-6 kg) it is
    # the bare clamped-free beam, whose first mode (w1 = 1.8751^2 sqrt(EI / (m L^3)) = 6.2155
    # rad/s) with modal damping ratio zeta decays as exp(-zeta w1 t): 0.12431 1/s at zeta = 0.02.
    # Measured from the peaks of u1 over 2-12 s: 0.124310 1/s (4e-6 relative; a 1e-5 kg link 2
    # on link 1's tip lowers it by 7e-5, 1e-4 kg by 8e-4: the bound 1e-3 admits that much and
    # no zeta or frequency off by more), and |rate| < 7e-6 1/s undamped. Link 2's frequency is
    # twice link 1's (EI2 = 1e-4 N m^2) so that link 1 does not drive it at resonance.
    sc = ScenarioParams(t_end=12.0, move=(0.0, 1.0), goal_end_effector=(4.2, 1.4), record_dt=0.002)
    rates = {}
    for zeta in (0.0, 0.02):
        robot = RobotParams(mH=1e-9, IH=1e-12, mE=1e-9, IE=1e-12, mL2=1e-6, EI2=1e-4, damping_ratio=zeta)
        r = simulate(RunConfig(robot=robot, controller=make_controller("pd"), scenario=sc,
                               impact=ImpactParams(enabled=False)))
        assert r.status == "ok", r.reason
        ts = r.timeseries
        # the energy lost is the dissipated work (the audit balances input work and dissipation)
        assert r.metrics["audit_energy"] < 1e-6
        assert (ts["dissipated"].iloc[-1] > 0.0) == (zeta > 0.0)
        late = ts.t >= 2.0
        rates[zeta] = _peak_decay_rate(ts.t[late].to_numpy(), ts.u1_tip[late].to_numpy())
    w1 = 1.8751040687**2 * np.sqrt(50.0 / (2.0 * 2.0**3))
    assert abs(rates[0.0]) < 1e-4, rates
    assert rates[0.02] == pytest.approx(-0.02 * w1, rel=1e-3), rates


def _rigid_end_effector(robot, xb, yb, th0, th1, th2):
    """Closed-form end-effector of the rigid arm: joint o2 at Lb from the base centre at the mount
    angle alpha in the base frame, theta1 measured from that mount line, theta2 from link 1."""
    a0 = th0 + robot.alpha
    a1 = a0 + th1
    a2 = a1 + th2
    return (xb + robot.Lb * np.cos(a0) + robot.L1 * np.cos(a1) + robot.L2 * np.cos(a2),
            yb + robot.Lb * np.sin(a0) + robot.L1 * np.sin(a1) + robot.L2 * np.sin(a2))


def _quintic(t, t0, t1, start, goal):
    """start + (goal - start) (10 s^3 - 15 s^4 + 6 s^5), s = (t - t0) / (t1 - t0) clipped to [0, 1]."""
    s = np.clip((np.asarray(t) - t0) / (t1 - t0), 0.0, 1.0)
    return start + (goal - start) * s**3 * (10.0 - 15.0 * s + 6.0 * s**2)


def test_mount_angle_and_a_moving_base_goal():
    # NMPC alone (no fast part, whose reference shift would move the base by its own tolerance)
    robot = RobotParams(alpha=np.deg2rad(5.0))
    sc = ScenarioParams(t_end=8.0, move=(0.0, 6.0), goal_base=(0.3, -0.1), goal_theta0_deg=15.0)
    r = simulate(RunConfig(robot=robot, controller=make_controller("nmpc_lqr", lqr=False), scenario=sc,
                           impact=ImpactParams(t=3.0)))
    assert r.status == "ok", r.reason
    ts = r.timeseries
    t = ts.t.to_numpy()
    q = {c: ts[c].to_numpy() for c in ("xb", "yb", "theta0", "theta1", "theta2")}
    xe, ye = _rigid_end_effector(robot, *q.values())
    # the initial joint angles (inverse kinematics with alpha) put the end-effector at the Table 2
    # point, the base at its pose; the stored slow end-effector is the closed form throughout
    assert (q["xb"][0], q["yb"][0]) == sc.base and q["theta0"][0] == pytest.approx(np.deg2rad(sc.theta0_deg))
    np.testing.assert_allclose([xe[0], ye[0]], sc.end_effector, rtol=0, atol=1e-12)
    np.testing.assert_allclose(ts.xe_rigid, xe, rtol=0, atol=1e-12)
    np.testing.assert_allclose(ts.ye_rigid, ye, rtol=0, atol=1e-12)
    # the desired base path is the quintic from the initial pose to the goal over 0-6 s
    goal = (0.3, -0.1, np.deg2rad(15.0))
    for col, a, b in zip(("xb_d", "yb_d", "theta0_d"), (*sc.base, np.deg2rad(sc.theta0_deg)), goal, strict=True):
        np.testing.assert_allclose(ts[col], _quintic(t, 0.0, 6.0, a, b), rtol=0, atol=1e-14, err_msg=col)
    # the stored base pose reaches the goal and stays there once the path has ended: within NMPC's
    # own floor after the capture (measured over 6-8 s: 1.8e-6 m, 2.4e-6 m, 2.5e-6 rad; the paper
    # scenario's 1.9e-6 m, 2.5e-6 m), bounded at 1e-5
    late = t >= 6.0
    for c, g in zip(("xb", "yb", "theta0"), goal, strict=True):
        assert np.max(np.abs(q[c][late] - g)) < 1e-5, (c, np.max(np.abs(q[c][late] - g)))
