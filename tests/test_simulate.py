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
    # the paper's ordering; measured margins (README): base ~5x, attitude ~2.5x, end-effector ~1900x
    n, s = paper_runs["nmpc_lqr"].metrics, paper_runs["smc_lqr"].metrics
    for ch in ("e_xb", "e_yb", "e_theta0"):
        assert n[f"{ch}_median"] * 2 < s[f"{ch}_median"], ch
    for ch in ("e_xe", "e_ye"):
        assert n[f"{ch}_median"] * 100 < s[f"{ch}_median"], ch
    # NMPC alone holds the base to the paper's ~1e-6 m and attitude ~1e-4 deg over the last 5 s
    assert n["e_xb_tail_max"] < 1e-5 and n["e_yb_tail_max"] < 1e-5
    assert np.rad2deg(n["e_theta0_tail_max"]) < 1e-3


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
    args = (model.p, cp, model.p, True, False, np.zeros(5))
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
        direct, u1, s1 = ig.rhs_vector(2.0, y, Model(plant).p, cp, pn, True, False, np.zeros(5))
        cp[L.CP_SHARE] = 1.0
        shared, u2, s2 = ig.rhs_vector(2.0, y, Model(plant).p, cp, pn, True, False, np.zeros(5))
        assert s1 == s2 == 0
        np.testing.assert_allclose(u2, u1, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(shared, direct, rtol=1e-9, atol=1e-9 * np.max(np.abs(direct)))
