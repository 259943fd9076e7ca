"""The engine: studies refused before any run, arguments checked before the store is touched,
the thread backend (interrupt, lock), the integrator choice "auto", the compile notice."""

import os
import signal
import subprocess
import textwrap
import time

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from srfm_cli.cli import app
from srfm_cli.controllers import make_controller
from srfm_cli.errors import StoreError
from srfm_cli.params import ImpactParams, ScenarioParams
from srfm_cli.runner import run_study
from srfm_cli.simulate import RunConfig, simulate
from srfm_cli.store import StudyStore
from srfm_cli.study import load_study

from .test_runner import batch_names, logged_runs, srfm_command, tiny_study

BASE = """
[study]
name = "bad"
[controllers.n]
kind = "nmpc_lqr"
"""


def _refused(tmp_path, text: str):
    """`srfm validate` and `srfm run` of a study: both exit 2 with one line; nothing written."""
    path = tmp_path / "bad.toml"
    path.write_text(textwrap.dedent(text))
    results = tmp_path / "results"
    cli = CliRunner()
    v = cli.invoke(app, ["validate", str(path)])
    r = cli.invoke(app, ["run", str(path), "--results", str(results), "-q"])
    assert v.exit_code == 2 and r.exit_code == 2, (v.output, r.output)
    assert len(r.stderr.strip().splitlines()) == 1 and r.stderr == v.stderr
    assert not results.exists()
    return r.stderr.strip()


@pytest.mark.parametrize("text, expected", [
    (BASE + "[scenario]\nend_effector = [9.0, 0.0]\n", "bad.toml: scenario.end_effector: end-effector (9, 0) m is"),
    (BASE + "[scenario]\ngoal_end_effector = [0.0, 5.0]\n", "scenario.goal_end_effector: end-effector (0, 5) m"),
    (BASE + '[sweep]\n"scenario.goal_end_effector" = [[3.9, 1.9], [0.0, 5.0]]\n',
     'sweep."scenario.goal_end_effector" = [0, 5]: end-effector (0, 5) m is 5.16 m from joint o2, out of reach'),
    (BASE + '[robot]\nL1 = 1.5\n[sweep]\n"robot.L2" = [2.0, 1.0]\n',
     "scenario.end_effector (sweep cell: robot.L2 = 2): end-effector (4.394, 1.191) m"),
    # the goal at exactly full reach (joint o2 at (0.5, 0), links of 2 m): a straight arm, the
    # task Jacobian singular there
    (BASE + "[scenario]\nbase = [0.0, 0.0]\ntheta0_deg = 0.0\nend_effector = [3.5, 1.0]\ngoal_end_effector = [4.5, 0.0]\n",
     "scenario.goal_end_effector: end-effector (4.5, 0) m needs a straight or folded arm"),
    # links of 2.5 and 1.5 m reach an annulus of radii 1 and 4 m around joint o2; the straight
    # path between two reachable points on opposite sides crosses its hole
    (BASE + "[robot]\nL1 = 2.5\nL2 = 1.5\n[scenario]\nend_effector = [3.5, -0.1]\ngoal_end_effector = [-2.0, -0.2]\n",
     "scenario.goal_end_effector: the desired path from the initial to the goal task state leaves the arm's reach"),
    (BASE + "[impact]\nt = 25.0\n", "impact.t: expected an impact before scenario.t_end = 20 s, got 25 s"),
    (BASE + "[impact]\nt = 19.9\nduration = 0.3\n", "impact.duration: the blackout lasts to t = 20.2 s"),
    (BASE + "[scenario]\nt_end = 2.0\nrecord_dt = 5.0\n[impact]\nt = 1.0\n", "scenario.record_dt: expected at most"),
])
def test_statically_wrong_studies_are_refused_before_any_run(tmp_path, text, expected):
    assert expected in _refused(tmp_path, text)


def test_a_quintic_ending_after_t_end_is_accepted(tmp_path):
    path = tmp_path / "ok.toml"
    path.write_text(BASE + "[scenario]\nt_end = 6.0\nmove = [0.0, 10.0]\n")
    assert len(load_study(path).runs) == 1


@pytest.mark.parametrize("args, expected", [
    (["--backend", "dask"], "--backend dask needs --scheduler"),
    (["--backend", "dask", "--scheduler", "tcp://127.0.0.1:1"], "--scheduler tcp://127.0.0.1:1: cannot connect"),
    (["--backend", "loky", "--scheduler", "tcp://127.0.0.1:8786"], "--scheduler is for --backend dask only"),
    (["--backend", "threads", "--scheduler", "tcp://127.0.0.1:8786"], "--scheduler is for --backend dask only"),
    (["--backend", "mpi"], "--backend: expected one of threads, loky, dask, got 'mpi'"),
    (["--jobs", "-1"], "--jobs: expected 0 (every core) or a positive number, got -1"),
])
def test_bad_arguments_leave_no_trace_in_the_store(tmp_path, args, expected):
    results = tmp_path / "results"
    r = CliRunner().invoke(app, ["run", str(tiny_study(tmp_path)), "--results", str(results), "-q", *args])
    assert r.exit_code == 2, r.output
    assert r.stderr.strip().splitlines() == [f"srfm: {r.stderr.strip()[6:]}"] and expected in r.stderr
    assert not results.exists()


def test_bad_results_roots_give_one_line(tmp_path):
    afile = tmp_path / "afile"
    afile.write_text("x")
    cli = CliRunner()
    for argv in (["run", str(tiny_study(tmp_path)), "--results", str(afile), "-q"], ["list", "--results", str(afile)],
                 ["report", "--results", str(afile), "-q"]):
        r = cli.invoke(app, argv)
        assert r.exit_code == 2, (argv, r.output)
        assert len(r.stderr.strip().splitlines()) == 1 and "is a file, not a folder" in r.stderr, r.stderr
        assert r.exception is None or isinstance(r.exception, SystemExit)
    # a root below a file cannot be created, whoever runs it (root included)
    r = cli.invoke(app, ["run", str(tiny_study(tmp_path)), "--results", str(afile / "sub"), "-q"])
    assert r.exit_code == 2 and len(r.stderr.strip().splitlines()) == 1
    assert "cannot write the study folder" in r.stderr, r.stderr


def test_a_second_writer_of_a_study_is_refused(tmp_path):
    study = load_study(tiny_study(tmp_path))
    store = StudyStore(tmp_path / "r" / "tiny")
    with store.lock():
        with pytest.raises(StoreError, match=r"another `srfm run` of this study is writing it \(pid \d+, since"):
            run_study(study, tmp_path / "r", jobs=1, progress=False)
        assert not (store.folder / "runs.parquet").exists()  # the refused run wrote nothing
    report = run_study(study, tmp_path / "r", jobs=1, progress=False)  # released: it runs
    assert report.computed == 6


def test_two_concurrent_runs_never_compute_a_run_twice(tmp_path):
    # a second `srfm run` of a study that another process is running is refused at once, and
    # the first completes every run once (both log every run they compute)
    extra = "\n[sweep]\n'impact.mass' = [1.0, 1.5, 2.0, 2.5]\n"
    path = tiny_study(tmp_path, extra)
    path.write_text(path.read_text().replace("t_end = 2.0", "t_end = 20.0"))  # 24 runs of ~0.1 s: seconds
    results = tmp_path / "results"
    env = {**os.environ, "SRFM_RESULTS": str(results)}
    log = tmp_path / "computed.log"
    first = subprocess.Popen(srfm_command("run", path, "--jobs", "1", "-q", log=log), env=env,
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    while time.time() < deadline and not logged_runs(log):  # the first has finished a run
        time.sleep(0.02)
    assert first.poll() is None and len(logged_runs(log)) < 24, "the second must start while the first runs"
    second = subprocess.run(srfm_command("run", path, "-q", log=log), env=env, capture_output=True, text=True)
    assert first.wait(timeout=300) == 0
    assert second.returncode == 2 and "another `srfm run` of this study is writing it" in second.stderr
    runs = pd.read_parquet(results / "tiny" / "runs.parquet")
    assert len(runs) == runs.run_id.nunique() == 24
    assert sorted(logged_runs(log)) == sorted(runs.run_id)  # each computed once, by the first


def test_ctrl_c_stops_a_threaded_study_promptly_and_keeps_what_finished(tmp_path):
    extra = "\n[sweep]\n'impact.mass' = [1.0, 1.25, 1.5, 1.75, 2.0, 2.25, 2.5, 2.75]\n"  # 48 runs
    path = tiny_study(tmp_path, extra)
    results = tmp_path / "results"
    env = {**os.environ, "SRFM_RESULTS": str(results)}
    log = tmp_path / "computed.log"  # a line per run computed
    proc = subprocess.Popen(srfm_command("run", path, "--jobs", "2", "--backend", "threads", "-q", log=log), env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    folder = results / "tiny"
    deadline = time.time() + 120
    while time.time() < deadline and len(logged_runs(log)) < 6:
        time.sleep(0.01)
    finished = len(logged_runs(log))
    # nothing stored yet: 48 runs are less than a batch (100), so what the interrupt keeps is the
    # batch pending in memory, written as the study stops
    assert not list((folder / "runs").glob("*.parquet"))
    t0 = time.time()
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=30)
    stopped = time.time() - t0
    done = len(StudyStore(folder).stored_ids())
    assert proc.returncode == 130, (out, err)
    assert stopped < 3.0, stopped
    assert "interrupted" in err and "Traceback" not in err
    # every run that had finished is kept, and the ones under way finish and are kept too (each
    # run's thread hands its run to the batch writer, which the interrupt does not stop)
    assert 6 <= finished <= done < 48, ("the interrupt must land mid-study", finished, done)
    summaries, series = batch_names(folder)
    assert summaries == series and len(summaries) == 1, (summaries, series)  # the pending batch, whole
    for p in (folder / "timeseries").glob("*.parquet"):
        pq.read_table(p)  # every stored file readable
    assert len(pd.read_parquet(folder / "runs.parquet")) == done
    report = run_study(load_study(path), results, jobs=2, progress=False)
    assert report.skipped == done and report.computed == 48 - done and report.statuses == {"ok": 48}


def test_auto_equals_dop853_bit_for_bit_on_a_non_stiff_loop():
    sc = dict(t_end=8.0, move=(0.0, 6.0))
    imp = ImpactParams(t=3.0)
    a = simulate(RunConfig(controller=make_controller("smc_lqr"), scenario=ScenarioParams(method="auto", **sc),
                           impact=imp))
    b = simulate(RunConfig(controller=make_controller("smc_lqr"), scenario=ScenarioParams(method="dop853", **sc),
                           impact=imp))
    assert a.status == b.status == "ok"
    assert np.isnan(a.stats["method_switch_t"]) and a.stats["steps_implicit"] == 0
    pd.testing.assert_frame_equal(a.timeseries, b.timeseries, check_exact=True)
    assert a.stats["rhs_evaluations"] == b.stats["rhs_evaluations"]


def test_auto_switches_to_radau_where_the_loop_turns_stiff():
    # the coupled NMPC with the paper's LQR torque: closed-loop poles near -2.6e4 1/s
    ctrl = make_controller("nmpc_lqr", fast="paper")
    imp = ImpactParams(enabled=False)
    kw = dict(t_end=1.0, move=(0.0, 1.0))
    explicit = simulate(RunConfig(controller=ctrl, impact=imp, scenario=ScenarioParams(method="dop853", **kw)))
    assert explicit.status == "stiff"
    auto = simulate(RunConfig(controller=ctrl, impact=imp, scenario=ScenarioParams(method="auto", **kw)))
    radau = simulate(RunConfig(controller=ctrl, impact=imp, scenario=ScenarioParams(method="radau", **kw)))
    assert auto.status == radau.status == "ok"
    ts = auto.stats["method_switch_t"]
    assert ts == pytest.approx(explicit.stats["t_reached"], abs=1e-12) and 0 < ts < 0.1
    assert auto.stats["steps_explicit"] > 0 and auto.stats["steps_implicit"] > 0
    # before the switch the explicit method's records, from it on Radau's: the same solution to
    # the integrator's tolerance
    a, b = auto.timeseries, radau.timeseries
    for col in ("theta1", "theta2", "d1_1", "d2_1", "xe", "e_xe", "tau_1"):
        x, y = a[col].to_numpy(), b[col].to_numpy()
        assert np.max(np.abs(x - y)) <= 1e-4 * np.max(np.abs(y)), col


def test_the_compile_notice_comes_once(tmp_path, monkeypatch):
    import srfm_cli
    from srfm_cli import simulate as sim

    monkeypatch.setattr(srfm_cli, "compiled_cache_root", lambda: tmp_path)  # the marker's folder
    said = []
    sim.ensure_compiled(said.append)
    sim.ensure_compiled(said.append)
    assert len(said) == 1 and "compiling the numerical kernels" in said[0] and "minutes" in said[0]
    assert (tmp_path / "srfm.compiled").exists()
