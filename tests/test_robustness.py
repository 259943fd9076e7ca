"""Robustness studies: plant draws that depart from the controllers' model, their sensitivity
indices and the worst case (docs/robustness.md)."""

import json
import math
import textwrap
from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from srfm_cli.controllers import make_controller
from srfm_cli.errors import StudyError
from srfm_cli.params import ImpactParams, ScenarioParams
from srfm_cli.report.grouping import _load_runs, study_settings
from srfm_cli.report.sensitivity import sensitivity_table
from srfm_cli.runner import run_study, summary_row
from srfm_cli.simulate import RunConfig, simulate
from srfm_cli.store import StudyStore
from srfm_cli.study import load_study, run_id_of

DRAWS = """
[study]
name = "draws"

[scenario]
t_end = 2.0
move = [0.0, 2.0]
record_dt = 0.05

[impact]
t = 0.8
duration = 0.2

[uncertainty]
samples = 20
sampling = "lhs"
seed = 3

[uncertainty.plant]
"robot.mb" = { dist = "uniform", low = 8.0, high = 12.0 }
"robot.EI1" = { dist = "normal", mean = 50.0, std = 5.0 }
"impact.mass" = { dist = "loguniform", low = 1.0, high = 5.0 }

[controllers.nmpc]
kind = "nmpc_lqr"

[controllers.smc]
kind = "smc_lqr"
"""


def write(tmp_path, text, name="study.toml"):
    p = tmp_path / name
    p.write_text(textwrap.dedent(text))
    return p


def test_latin_hypercube_one_draw_per_stratum_of_each_distribution(tmp_path):
    # each key's 20 draws lie one in each of the 20 equal-probability strata of its distribution
    study = load_study(write(tmp_path, DRAWS))
    runs = [r for r in study.runs if r.controller == "nmpc"]
    assert len(runs) == 20 and len(study.runs) == 40  # one run per draw and controller
    cdfs = {"robot.mb": stats.uniform(8.0, 4.0).cdf, "robot.EI1": stats.norm(50.0, 5.0).cdf,
            "impact.mass": stats.loguniform(1.0, 5.0).cdf}
    for key, cdf in cdfs.items():
        values = np.array([r.draws[key] for r in runs])
        strata = np.floor(cdf(values) * 20).astype(int)
        assert sorted(strata) == list(range(20)), key
    # both controllers see the same draws, row by row of the design
    smc = {r.sample: r.draws for r in study.runs if r.controller == "smc"}
    assert all(smc[r.sample] == r.draws for r in runs)


def test_draws_are_part_of_the_run_id_and_of_the_stored_configuration(tmp_path):
    a = load_study(write(tmp_path, DRAWS))
    again = load_study(write(tmp_path, DRAWS, "again.toml"))
    other = load_study(write(tmp_path, DRAWS.replace("seed = 3", "seed = 4"), "other.toml"))
    assert [r.run_id for r in a.runs] == [r.run_id for r in again.runs]  # the seed fixes the draws
    assert not {r.run_id for r in a.runs} & {r.run_id for r in other.runs}
    assert {r.draws["robot.mb"] for r in a.runs}.isdisjoint({r.draws["robot.mb"] for r in other.runs})
    for r in a.runs[:5]:
        assert run_id_of(r.resolved) == r.run_id
        assert json.loads(r.config_json) == r.resolved
        assert r.resolved["plant"] == r.draws  # nothing known to the controllers: every draw is the plant's
        labels = r.labels()
        assert labels["sample"] == r.sample and labels["draw.robot.mb"] == r.draws["robot.mb"]


def test_the_controllers_keep_the_study_values_unless_a_key_is_known(tmp_path):
    study = load_study(write(tmp_path, DRAWS))
    run = study.runs[0]
    robot, impact = run.config.plant_params()
    assert run.config.robot.mb == 10.0 and run.config.robot.EI1 == 50.0 and run.config.impact.mass == 2.5
    assert (robot.mb, robot.EI1, impact.mass) == (run.draws["robot.mb"], run.draws["robot.EI1"],
                                                  run.draws["impact.mass"])
    known = load_study(write(tmp_path, DRAWS.replace('seed = 3', 'seed = 3\nknown = ["impact.mass"]'), "k.toml"))
    k = known.runs[0]
    assert k.draws == run.draws and k.run_id != run.run_id
    assert k.config.impact.mass == run.draws["impact.mass"]  # the controllers know the object's mass
    assert dict(k.config.plant) == run.draws and k.config.plant_params()[1].mass == run.draws["impact.mass"]
    # a known robot draw is the plant's value under delta too (delta scales the masses not drawn),
    # and the controllers' model has it unscaled: the same value
    text = DRAWS.replace('seed = 3', 'seed = 3\ndelta = [0.1]\nknown = ["robot.mb"]')
    r = load_study(write(tmp_path, text, "kd.toml")).runs[0]
    robot, _ = r.config.plant_params()
    assert r.config.robot.mb == robot.mb == r.draws["robot.mb"] and robot.mL1 == pytest.approx(2.2)


def test_draws_combine_with_delta_and_sweep(tmp_path):
    text = DRAWS.replace("samples = 20", "samples = 4\ndelta = [0.0, 0.1]") + '\n[sweep]\n"impact.t" = [0.6, 0.8]\n'
    study = load_study(write(tmp_path, text))
    assert len(study.runs) == 2 * 4 * 2 * 2  # controllers x draws x deltas x sweep
    r = next(r for r in study.runs if r.delta == 0.1)
    robot, _ = r.config.plant_params()
    assert robot.mb == r.draws["robot.mb"]  # a drawn value is the plant's own
    assert robot.mL1 == pytest.approx(2.0 * 1.1)  # delta scales the masses not drawn


BAD = [
    ('"robot.mb" = { dist = "uniform", low = 8.0, high = 12.0 }', '"robot.modes" = { dist = "uniform", low = 1, high = 3 }',
     'uncertainty.plant."robot.modes": expected a numeric robot key'),
    ('"robot.mb" = { dist = "uniform", low = 8.0, high = 12.0 }', '"robot.mb" = { dist = "beta", low = 8.0, high = 12.0 }',
     'uncertainty.plant."robot.mb".dist: expected one of uniform, normal, loguniform'),
    ('"robot.mb" = { dist = "uniform", low = 8.0, high = 12.0 }', '"robot.mb" = { dist = "uniform", low = 12.0, high = 8.0 }',
     'uncertainty.plant."robot.mb": expected low < high'),
    ('"robot.EI1" = { dist = "normal", mean = 50.0, std = 5.0 }', '"robot.EI1" = { dist = "normal", mean = 50.0 }',
     'uncertainty.plant."robot.EI1".std: missing'),
    ('sampling = "lhs"', 'sampling = "sobol"', "uncertainty.samples: expected a power of 2"),
    ('sampling = "lhs"', 'sampling = "grid"', "uncertainty.sampling: expected one of random, lhs, sobol"),
    ('[impact]\n', '[impact]\nenabled = false\n', 'uncertainty.plant."impact.mass": impact.enabled = false'),
    ('seed = 3', 'seed = 3\nknown = ["robot.Ib"]', "uncertainty.known: 'robot.Ib' is not a key of [uncertainty.plant]"),
    ('seed = 3', 'seed = 3\nknown = ["impact.t"]', "uncertainty.known: 'impact.t' is not a key"),
    # a draw that takes the plant out of the model's range names the draw and its values
    ('"robot.EI1" = { dist = "normal", mean = 50.0, std = 5.0 }', '"robot.EI1" = { dist = "normal", mean = 1.0, std = 50.0 }',
     "uncertainty.plant: draw"),
]


@pytest.mark.parametrize(("old", "new", "message"), BAD)
def test_bad_dispersions_are_refused_with_the_key(tmp_path, old, new, message):
    assert old in DRAWS
    with pytest.raises(StudyError) as err:
        load_study(write(tmp_path, DRAWS.replace(old, new)))
    assert message in str(err.value)
    assert str(err.value).startswith(str(tmp_path / "study.toml"))


def test_more_refusals_name_the_draw_or_the_setting(tmp_path):
    # a known draw the controllers' model cannot take names the draw, not a key of the file
    wide = '"robot.EI1" = { dist = "normal", mean = 1.0, std = 50.0 }'
    text = DRAWS.replace("seed = 3", 'seed = 3\nknown = ["robot.EI1"]').replace(
        '"robot.EI1" = { dist = "normal", mean = 50.0, std = 5.0 }', wide)
    with pytest.raises(StudyError, match=r"uncertainty.plant: draw \d+ \(.*robot.EI1 = -.*known to the controllers: robot.EI1"):
        load_study(write(tmp_path, text))
    # one key under sobol: the Saltelli design would repeat its runs
    one = SOBOL.replace('"robot.EI1" = { dist = "uniform", low = 40.0, high = 60.0 }\n', "").replace(
        '"impact.mass" = { dist = "uniform", low = 1.0, high = 5.0 }\n', "")
    with pytest.raises(StudyError, match='uncertainty.sampling: expected at least two'):
        load_study(write(tmp_path, one, "one.toml"))


def test_a_key_swept_and_drawn_is_refused(tmp_path):
    with pytest.raises(StudyError, match=r'uncertainty.plant."impact.mass": is swept too'):
        load_study(write(tmp_path, DRAWS + '\n[sweep]\n"impact.mass" = [1.0, 2.0]\n'))
    with pytest.raises(StudyError, match="uncertainty.seed: needs an \\[uncertainty.plant\\] table"):
        load_study(write(tmp_path, "[study]\nname = 'x'\n[uncertainty]\nseed = 1\n[controllers.a]\nkind = 'pd'\n"))


SHORT = ScenarioParams(t_end=1.6, record_dt=0.05)
IMPACT = ImpactParams(t=0.6, duration=0.2)


def test_an_unknown_object_mass_changes_the_run_only_after_the_blackout():
    # the drawn object mass is the plant's: the impact's velocity jump is the same as when the
    # controllers know it; only the controllers' model after the capture differs
    unknown = simulate(RunConfig(impact=IMPACT, scenario=SHORT, plant=(("impact.mass", 4.0),)))
    known = simulate(RunConfig(impact=ImpactParams(t=0.6, duration=0.2, mass=4.0), scenario=SHORT))
    assert unknown.status == known.status == "ok"
    tu, tk = unknown.timeseries, known.timeseries
    cols = ["xb", "yb", "theta0", "theta1", "theta2", "d1_1", "d2_1", "xb_dot", "theta0_dot", "theta2_dot"]
    before = tu["t"] <= 0.8 + 1e-9  # through the blackout: the same plant, the same (no) control
    assert np.array_equal(tu.loc[before, cols].to_numpy(), tk.loc[before, cols].to_numpy())
    after = tu["t"] > 0.9
    assert not np.allclose(tu.loc[after, cols].to_numpy(), tk.loc[after, cols].to_numpy(), rtol=0, atol=1e-9)
    # momentum is conserved by the jump with the object as drawn (the plant's mass, not the model's)
    assert unknown.metrics["jump_momentum_residual"] < 1e-9
    # a draw equal to the study's value is the nominal run, to the bit
    same = simulate(RunConfig(impact=IMPACT, scenario=SHORT, plant=(("impact.mass", 2.5), ("robot.mb", 10.0))))
    nominal = simulate(RunConfig(impact=IMPACT, scenario=SHORT))
    assert np.array_equal(same.block, nominal.block)


def ishigami(x):
    return np.sin(x[:, 0]) + 7.0 * np.sin(x[:, 1]) ** 2 + 0.1 * x[:, 2] ** 4 * np.sin(x[:, 0])


SOBOL = """
[study]
name = "ishigami"

[uncertainty]
samples = 1024
sampling = "sobol"
seed = 7

[uncertainty.plant]
"robot.mb" = { dist = "uniform", low = 8.0, high = 12.0 }
"robot.EI1" = { dist = "uniform", low = 40.0, high = 60.0 }
"impact.mass" = { dist = "uniform", low = 1.0, high = 5.0 }

[controllers.pd]
kind = "pd"
"""


def _stored_study(tmp_path, text, metric, fail=()):
    """A study whose runs are stored with ``metric(draws)`` as their e_xb_median (no simulation),
    the runs of ``fail`` (sample numbers, or a test of the draws) stored as diverged; returns (runs as the report loads
    them, the study settings)."""
    study = load_study(write(tmp_path, text))
    keys = study.plan.keys
    store = StudyStore(tmp_path / "results" / study.name)
    with store.lock():
        store.prepare(study.text, study.resolved_bytes())
        with store.batches() as writer:
            for run in study.runs:
                x = np.array([[run.draws[k] for k in keys]])
                bad = fail(run.draws) if callable(fail) else run.sample in fail
                result = SimpleNamespace(status="diverged" if bad else "ok", reason="", stats={}, warning="",
                                         traceback="", metrics={"e_xb_median": math.nan if bad else float(metric(x)[0])})
                writer.add(run.run_id, summary_row(study.name, run, result))
        store.rebuild_index()
    runs, _, _ = _load_runs(store)
    return runs, study_settings(store)


def _to_ishigami(x):
    # each uniform draw mapped onto [-pi, pi]
    lo, hi = np.array([8.0, 40.0, 1.0]), np.array([12.0, 60.0, 5.0])
    return ishigami(-np.pi + 2.0 * np.pi * (x - lo) / (hi - lo))


def test_sobol_indices_of_ishigami_through_the_report(tmp_path):
    runs, settings = _stored_study(tmp_path, SOBOL, _to_ishigami)
    assert settings.sampling == "sobol" and len(runs) == 1024 * 5
    table = sensitivity_table(runs, settings.sampling, outputs=(("e_xb_median", "ishigami"),))
    got = table.set_index("parameter")
    # the known indices of the Ishigami function (a = 7, b = 0.1)
    assert got.loc[["robot.mb", "robot.EI1", "impact.mass"], "S1"].to_numpy() == pytest.approx([0.314, 0.442, 0.0],
                                                                                               abs=0.04)
    assert got.loc[["robot.mb", "robot.EI1", "impact.mass"], "ST"].to_numpy() == pytest.approx([0.558, 0.442, 0.244],
                                                                                               abs=0.04)
    assert (got["runs used"] == 5120).all() and (got["runs left out"] == 0).all()


def test_a_failed_run_leaves_its_sobol_block_out_instead_of_zeroing_the_indices(tmp_path):
    # SALib returns ST = 0 for every parameter on a single NaN; a failed run drops its block of
    # D + 2 = 5 evaluations, and the indices stay those of the 1023 blocks left
    runs, settings = _stored_study(tmp_path, SOBOL, _to_ishigami, fail={17})
    every = sensitivity_table(runs, settings.sampling, outputs=(("e_xb_median", "ishigami"),))
    table = every[every.metric == "e_xb_median"].set_index("parameter")
    assert (table["runs left out"] == 5).all() and (table["runs used"] == 5115).all()
    assert table.loc["robot.mb", "ST"] == pytest.approx(0.558, abs=0.04)
    assert "1 of 1024 blocks left out" in table["note"].iloc[0]
    # a block missing from the store (a study still running) counts as left out too
    last = runs[runs["sample"] < 5115]
    cut = sensitivity_table(last, settings.sampling, outputs=(("e_xb_median", "x"),), base=settings.samples)
    assert settings.samples == 1024 and "2 of 1024 blocks left out" in cut["note"].iloc[0]
    # and the failures get an output of their own, over every run
    failures = every[every.metric == "not_ok"]
    assert len(failures) == 3 and (failures["runs used"] == 5120).all()


def test_given_data_indices_from_latin_hypercube_draws(tmp_path):
    # y = 4 (mb - 10) + (mass - 3): S1 of mb is 16 / 17 of the variance, of mass 1 / 17, of EI1 0
    text = SOBOL.replace('samples = 1024\nsampling = "sobol"', 'samples = 400\nsampling = "lhs"')
    runs, settings = _stored_study(tmp_path, text, lambda x: 4.0 * (x[:, 0] - 10.0) + (x[:, 2] - 3.0))
    table = sensitivity_table(runs, settings.sampling, outputs=(("e_xb_median", "linear"),)).set_index("parameter")
    assert table.loc[["robot.mb", "impact.mass", "robot.EI1"], "S1"].to_numpy() == pytest.approx([16 / 17, 1 / 17, 0.0],
                                                                                                 abs=0.06)
    assert table.loc["robot.mb", "rank correlation"] > 0.9 and abs(table.loc["robot.EI1", "rank correlation"]) < 0.15


def test_every_metric_a_search_offers_is_one_a_run_stores():
    from srfm_cli.metrics import metric_names

    r = simulate(RunConfig(controller=make_controller("pd"), scenario=SHORT, impact=IMPACT))
    assert r.status == "ok" and len(metric_names()) == 9 * 6 + 5 * 4 + 2 and set(metric_names()) <= set(r.metrics)


def test_the_worst_case_search_finds_a_known_maximum():
    from srfm_cli.worst import maximise

    # a smooth bump whose maximum, 1.0, sits at (0.3, -2.0) inside the box
    def bump(x):
        return 1.0 - (x[:, 0] - 0.3) ** 2 - 0.1 * (x[:, 1] + 2.0) ** 2

    seen = []
    x, value, _ = maximise(bump, [(0.0, 1.0), (-5.0, 5.0)], generations=40, popsize=10, seed=2,
                           callback=lambda g, xb, v: seen.append(v))
    assert x == pytest.approx([0.3, -2.0], abs=0.02) and value == pytest.approx(1.0, abs=1e-3)
    assert len(seen) == 40 and all(b >= a for a, b in zip(seen, seen[1:], strict=False))  # the best never worsens
    again = maximise(bump, [(0.0, 1.0), (-5.0, 5.0)], generations=40, popsize=10, seed=2)
    assert np.array_equal(again[0], x)  # seeded: the same search

    # a failed run (inf) is the worst there is, a candidate that cannot run (-inf) never is;
    # scipy takes an infinite energy for "not evaluated yet", so they reach it finite
    def failing(x):
        y = bump(x)
        y[x[:, 1] > 4.0] = np.inf
        y[np.abs(x[:, 0] - 0.3) < 0.1] = -np.inf
        return y

    x, value, _ = maximise(failing, [(0.0, 1.0), (-5.0, 5.0)], generations=10, popsize=10, seed=2)
    assert value == math.inf and x[1] > 4.0


WORST = """
[study]
name = "worst"

[scenario]
t_end = 1.6
record_dt = 0.05

[impact]
t = 0.6
duration = 0.2

[uncertainty]
samples = 4
sampling = "random"
seed = 5

[uncertainty.plant]
"impact.mass" = { dist = "uniform", low = 1.0, high = 5.0 }

[controllers.smc]
kind = "smc_lqr"
"""


def test_srfm_worst_finds_the_heaviest_object_and_stores_every_candidate(tmp_path):
    # the capture's jump grows with the object's mass: the largest link-1 deflection after it is
    # at the box's upper edge, 5 kg
    from typer.testing import CliRunner

    from srfm_cli.cli import app

    study = write(tmp_path, WORST)
    results = tmp_path / "results"
    args = ["worst", str(study), "--metric", "u1_tip_max", "--generations", "3", "--popsize", "4", "--results",
            str(results), "-q", "--jobs", "1"]
    grid_run = CliRunner().invoke(app, ["run", str(study), "--results", str(results), "-q", "--jobs", "1"])
    assert grid_run.exit_code == 0, grid_run.output
    r = CliRunner().invoke(app, args)
    assert r.exit_code == 0, r.output
    store = StudyStore(results / "worst")
    runs = store.runs(["run_id", "search", "in_study", "status", "draw.impact.mass", "u1_tip_max"])
    found = runs[runs["search"].notna()]  # (the 4 of the grid beside them)
    # 5 candidates a generation (scipy's least population), the first one's and 3 more
    assert f"20 candidates in 3 generations, {len(found)} distinct runs" in r.output
    assert 10 <= len(found) <= 20 and not found["in_study"].any() and (found["status"] == "ok").all()
    best = found.loc[found["u1_tip_max"].idxmax()]
    assert best["draw.impact.mass"] > 4.8  # the known worst: the heaviest object
    assert f"impact.mass = {best['draw.impact.mass']:.6g}" in r.output
    assert f"srfm simulate --run {results / 'worst'} {best['run_id']}" in r.output
    # the study's own grid stays as it was: its runs in the study, the search's beside them
    grid = json.loads((results / "worst" / "resolved.json").read_text())["runs"]
    assert len(grid) == 4 and {g["run_id"] for g in grid} == set(runs.loc[runs["in_study"], "run_id"])
    assert runs.loc[runs["in_study"], "search"].isna().all()
    # the same search again computes nothing: its runs are stored
    before = {p.name for p in (results / "worst" / "runs").glob("b*.parquet")}
    again = CliRunner().invoke(app, args)
    assert again.exit_code == 0 and again.stdout == r.stdout
    assert {p.name for p in (results / "worst" / "runs").glob("b*.parquet")} == before
    # a study without draws, an unknown metric: one line each
    bad = CliRunner().invoke(app, ["worst", str(study), "--metric", "u1_tip_maxx", "--results", str(results)])
    assert bad.exit_code == 2 and "--metric: expected a run-index metric" in bad.output and "'u1_tip_maxx'" in bad.output
    plain = write(tmp_path, WORST.split("[uncertainty]")[0] + '[controllers.smc]\nkind = "smc_lqr"\n', "plain.toml")
    bad = CliRunner().invoke(app, ["worst", str(plain), "--metric", "u1_tip_max", "--results", str(results)])
    assert bad.exit_code == 2 and "the study has none" in bad.output


FREE = ScenarioParams(t_end=4.0, record_dt=0.01, disturbance=(2.0, -1.0, 0.5), disturbance_window=(1.0, 2.5))


def test_a_base_disturbance_changes_the_momentum_by_its_impulse():
    # no control, no capture: the system's momentum changes by the disturbance's impulse alone,
    # 2 N x 1.5 s = 3 N s along x, -1.5 N s along y (an independent check of the plant's forces)
    r = simulate(RunConfig(controller=make_controller("none"), scenario=FREE, impact=ImpactParams(enabled=False)))
    ts = r.timeseries
    assert r.status == "ok"
    assert ts["px"].iloc[-1] - ts["px"].iloc[0] == pytest.approx(3.0, abs=1e-6)
    assert ts["py"].iloc[-1] - ts["py"].iloc[0] == pytest.approx(-1.5, abs=1e-6)
    # nothing acts before the window opens (its edges are not breakpoints: a step across one
    # smears the switch over the step, at the error tolerance's level)
    assert np.ptp(ts.loc[ts["t"] <= 0.98, "px"]) < 1e-12 and abs(ts.loc[ts["t"] == 1.0, "px"].iloc[0]) < 1e-6
    # the audit's balances hold with the disturbance's work and impulse counted
    assert r.metrics["audit_energy"] < 1e-6 and r.metrics["audit_momentum"] < 1e-6
    # the inputs stored are the controller's: none here
    assert np.all(ts[["Fx", "Fy", "tau_b"]].to_numpy() == 0.0)
    # under a coupled law, whose evaluation of the dynamics the plant shares, the balances hold too
    r = simulate(RunConfig(controller=make_controller("smc_lqr"), scenario=replace(FREE, disturbance_frequency=1.0),
                           impact=ImpactParams(t=1.5, duration=0.2)))
    assert r.status == "ok" and r.metrics["audit_energy"] < 1e-6 and r.metrics["audit_momentum"] < 1e-6


def test_measurement_noise_reaches_the_plant_only_through_the_controller():
    noisy = ScenarioParams(t_end=3.0, record_dt=0.05, noise_q=1e-4, noise_qd=1e-3, noise_seed=3)
    clean = ScenarioParams(t_end=3.0, record_dt=0.05)
    # without a law, the noise changes nothing, to the bit
    a = simulate(RunConfig(controller=make_controller("none"), scenario=noisy, impact=IMPACT))
    b = simulate(RunConfig(controller=make_controller("none"), scenario=clean, impact=IMPACT))
    assert np.array_equal(a.block, b.block)
    # with one, the inputs follow the noise; the same seed gives the same run, another seed another;
    # the plant's own balances hold (the audit integrates the plant, never the measured state: at
    # rtol 1e-6 SMC-LQR's energy residual is 5.5e-5 with the noise, 1.8e-10 at rtol 1e-9)
    for kind, extra in (("smc_lqr", {}), ("pd", {"control_period": 0.005})):
        ctrl = make_controller(kind, **extra)
        runs = [simulate(RunConfig(controller=ctrl, scenario=sc, impact=IMPACT))
                for sc in (noisy, noisy, clean, replace(noisy, noise_seed=4))]
        assert all(r.status == "ok" for r in runs), [r.reason for r in runs]
        assert np.array_equal(runs[0].block, runs[1].block)
        # (the noisy input's work is integrated at the step control's accuracy: a tight tolerance)
        tight = simulate(RunConfig(controller=ctrl, scenario=replace(noisy, rtol=1e-9, atol=1e-11), impact=IMPACT))
        assert tight.metrics["audit_energy"] < 1e-8 and tight.metrics["audit_momentum"] < 1e-8
        u = [r.timeseries["tau_1"].to_numpy() for r in runs]
        assert not np.allclose(u[0], u[2], rtol=0, atol=1e-9) and not np.allclose(u[0], u[3], rtol=0, atol=1e-9)


def test_the_noise_table_has_the_set_std_and_band():
    from srfm_cli.simulate import _exogenous

    sc = ScenarioParams(t_end=100.0, noise_q=2e-3, noise_qd=5e-2, noise_bandwidth=20.0, noise_seed=1)
    values, noise_at, dist_at = _exogenous(sc, 9)
    assert noise_at == 0 and dist_at == -1
    dt, m = values[0], int(values[1])
    assert dt == pytest.approx(1.0 / 40.0) and m == 4002  # samples every 1 / (2 bandwidth), to t_end
    table = values[2:].reshape(m, 18)
    # independent samples, their std sqrt(3/2) times the setting: linear interpolation between
    # them has 2/3 of their variance on average over time
    assert table[:, :9].std() == pytest.approx(2e-3 * math.sqrt(1.5), rel=0.02)
    assert table[:, 9:].std() == pytest.approx(5e-2 * math.sqrt(1.5), rel=0.02)
    assert abs(np.corrcoef(table[:-1, 0], table[1:, 0])[0, 1]) < 0.05
    # what the law sees (the loop's interpolation): the set std, averaged over time
    from srfm_cli.simulate import _measured_q

    seen = np.array([_measured_q((values, noise_at, dist_at), t, np.zeros(9)) for t in np.arange(0.0, 100.0, 0.003)])
    assert seen.std() == pytest.approx(2e-3, rel=0.03)


NOISY = """
[study]
name = "noisy"

[scenario]
t_end = 1.6
record_dt = 0.05
noise_q = 1e-5
noise_qd = 1e-3
noise_seed = 2
disturbance = [1.0, 0.0, 0.2]
disturbance_window = [0.9, 1.4]
disturbance_frequency = 2.0

[impact]
t = 0.6
duration = 0.2

[uncertainty]
samples = 2
sampling = "random"
seed = 1

[uncertainty.plant]
"impact.mass" = { dist = "uniform", low = 1.0, high = 5.0 }
"robot.EI2" = { dist = "normal", mean = 50.0, std = 5.0 }

[controllers.smc]
kind = "smc_lqr"

[controllers.pd]
kind = "pd"
control_period = 0.005
"""


@pytest.mark.slow
def test_noise_disturbance_and_draws_are_equal_to_the_bit_across_backends(tmp_path):
    from dask.distributed import LocalCluster

    from .test_runner import stored_frame

    study = load_study(write(tmp_path, NOISY))
    assert len(study.runs) == 4
    run_study(study, tmp_path / "one", jobs=1, progress=False)
    run_study(study, tmp_path / "two", jobs=2, progress=False)
    run_study(study, tmp_path / "loky", jobs=2, backend="loky", progress=False)
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        run_study(study, tmp_path / "dask", backend="dask", scheduler=cluster.scheduler_address, progress=False)
    base_runs, base_ts = stored_frame(tmp_path / "one" / "noisy")
    assert set(base_runs.status) == {"ok"} and len(base_ts) == 4
    for other in ("two", "loky", "dask"):
        runs, ts = stored_frame(tmp_path / other / "noisy")
        pd.testing.assert_frame_equal(runs, base_runs)
        for rid in ts:
            pd.testing.assert_frame_equal(ts[rid], base_ts[rid], check_exact=True)


def test_failures_get_their_own_index_and_map(tmp_path):
    # runs fail where the base is heavy (mb > 11 kg): the failure indicator's index names robot.mb
    # (a step at the 75th percentile of a uniform: rank correlation 0.75)
    # first, and the failure map (fig19) is drawn over it
    from srfm_cli.report.sensitivity import failure_figure, failure_tasks

    text = SOBOL.replace('samples = 1024\nsampling = "sobol"', 'samples = 200\nsampling = "lhs"')
    runs, settings = _stored_study(tmp_path, text, lambda x: x[:, 1] / 10.0, fail=lambda d: d["robot.mb"] > 11.0)
    runs["variant"] = runs["controller"]
    table = sensitivity_table(runs, settings.sampling, outputs=(("e_xb_median", "x"),))
    failures = table[table.metric == "not_ok"].set_index("parameter")
    assert failures["S1"].idxmax() == "robot.mb" and failures.loc["robot.mb", "rank correlation"] > 0.7
    assert (failures["runs used"] == 200).all()  # every run, ok or not
    tasks = failure_tasks(runs, table, tmp_path)
    assert len(tasks) == 1 and tasks[0][0] is failure_figure
    (variant, top, xy, bad), = tasks[0][1][0]
    assert top[0] == "robot.mb" and bad.sum() == 50  # a quarter of the Latin hypercube's strata
    assert failure_figure(*tasks[0][1])[0].name == "fig19_failures.png"
