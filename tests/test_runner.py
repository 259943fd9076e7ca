"""Running studies: the store, resume after a kill, identical results across engines."""

import json
import os
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from srfm_cli.cli import app
from srfm_cli.runner import run_study
from srfm_cli.store import StudyStore
from srfm_cli.study import load_study

from .test_study import TINY

TIMING = ["wall_s"]


def tiny_study(tmp_path, extra="", name="tiny"):
    p = tmp_path / f"{name}.toml"
    p.write_text(textwrap.dedent(TINY.replace('name = "tiny"', f'name = "{name}"') + extra))
    return p


def stored_frame(folder):
    runs = pd.read_parquet(folder / "runs.parquet").drop(columns=TIMING).sort_values("run_id").reset_index(drop=True)
    ts = {p.stem: pd.read_parquet(p) for p in sorted((folder / "timeseries").glob("*.parquet"))}
    return runs, ts


def test_run_writes_a_complete_store(tmp_path):
    study = load_study(tiny_study(tmp_path))
    report = run_study(study, tmp_path / "results", jobs=1, progress=False)
    assert report.total == 6 and report.computed == 6 and report.statuses == {"ok": 6}
    folder = tmp_path / "results" / "tiny"
    assert (folder / "study.toml").read_text() == study.text
    resolved = json.loads((folder / "resolved.json").read_text())
    assert resolved["version"] and [r["run_id"] for r in resolved["runs"]] == [r.run_id for r in study.runs]
    runs = pd.read_parquet(folder / "runs.parquet")
    assert list(runs.run_id) == [r.run_id for r in study.runs]
    for col in ("controller", "kind", "delta", "status", "error", "config_json", "version",
                "e_xb_max", "audit_energy", "wall_s"):
        assert col in runs.columns
    ts = pd.read_parquet(folder / "timeseries" / f"{study.runs[0].run_id}.parquet")
    for col in ("run_id", "t", "xb", "d2_2", "xb_dot", "xe", "xe_rigid", "xe_d", "e_xb", "e_xe_actual",
                "u1_tip", "Fx", "tau_2"):
        assert col in ts.columns
    assert (ts.run_id == study.runs[0].run_id).all()
    # a second run keeps everything: nothing is computed again
    again = run_study(study, tmp_path / "results", jobs=1, progress=False)
    assert again.computed == 0 and again.skipped == 6


def test_failed_runs_are_stored_with_reason_and_the_study_goes_on(tmp_path):
    # a divergence bound below the initial joint angle (theta1 = 0.36 rad): those runs diverge
    extra = "\n[sweep]\n'scenario.divergence_bound' = [1000.0, 0.3]\n"
    study = load_study(tiny_study(tmp_path, extra))
    cli = CliRunner()
    result = cli.invoke(app, ["run", str(tmp_path / "tiny.toml"), "--results", str(tmp_path / "r"), "-q", "-j", "1"])
    assert result.exit_code == 1  # some runs failed
    runs = pd.read_parquet(tmp_path / "r" / "tiny" / "runs.parquet")
    assert len(runs) == len(study.runs) == 12
    bad = runs[runs.status != "ok"]
    assert len(bad) == 6 and (bad.status == "diverged").all()
    assert bad.error.str.contains("divergence").all()
    assert (runs.status == "ok").sum() == 6


def test_killed_study_resumes_without_recomputing(tmp_path):
    extra = "\n[sweep]\n'impact.mass' = [1.0, 1.5, 2.0, 2.5]\n"  # 24 runs of ~0.1 s
    path = tiny_study(tmp_path, extra)
    results = tmp_path / "results"
    env = {**os.environ, "SRFM_RESULTS": str(results)}
    proc = subprocess.Popen([sys.executable, "-m", "srfm_cli", "run", str(path), "--jobs", "1", "-q"],
                            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    summaries = results / "tiny" / "runs"
    deadline = time.time() + 120
    while time.time() < deadline and (not summaries.is_dir() or len(list(summaries.glob("*.json"))) < 3):
        time.sleep(0.02)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    before = {p.name: p.stat().st_mtime_ns for p in summaries.glob("*.json")}
    assert 3 <= len(before) < 24, "the kill must land mid-study"
    study = load_study(path)
    report = run_study(study, results, jobs=1, progress=False)
    assert report.skipped == len(before) and report.computed == 24 - len(before)
    after = {p.name: p.stat().st_mtime_ns for p in summaries.glob("*.json")}
    assert all(after[name] == mtime for name, mtime in before.items())  # none computed twice
    assert len(after) == 24
    for p in (results / "tiny" / "timeseries").glob("*.parquet"):
        pq.read_table(p)  # every file readable
    assert not list((results / "tiny").rglob("*.tmp"))
    assert len(pd.read_parquet(results / "tiny" / "runs.parquet")) == 24


def test_force_recomputes(tmp_path):
    study = load_study(tiny_study(tmp_path))
    run_study(study, tmp_path / "r", jobs=1, progress=False)
    folder = tmp_path / "r" / "tiny"
    files = [*(folder / "runs").glob("*.json"), *(folder / "timeseries").glob("*.parquet")]
    before = {p: p.stat().st_mtime_ns for p in files}
    runs_before, ts_before = stored_frame(folder)
    time.sleep(0.01)  # a rewritten file gets a later modification time
    report = run_study(study, tmp_path / "r", jobs=1, force=True, progress=False)
    assert report.computed == 6 and report.skipped == 0
    assert len(before) == 12 and all(p.stat().st_mtime_ns > m for p, m in before.items())  # every file rewritten
    runs_after, ts_after = stored_frame(folder)  # with the same results (timings aside)
    pd.testing.assert_frame_equal(runs_after, runs_before)
    for rid, frame in ts_before.items():
        pd.testing.assert_frame_equal(ts_after[rid], frame, check_exact=True)


@pytest.mark.slow
def test_results_identical_across_jobs_and_backends(tmp_path):
    # with a plug-in: every worker process (loky, Dask) loads its file by path
    import shutil
    from pathlib import Path

    from dask.distributed import LocalCluster

    shutil.copy(Path(__file__).resolve().parents[1] / "examples" / "controllers" / "super_twisting.py", tmp_path)
    study = load_study(tiny_study(tmp_path, '[controllers.twist]\nkind = "super_twisting.py:SuperTwisting"\nlqr = false\n'))
    assert len(study.runs) == 9 and study.plugins == (str(tmp_path / "super_twisting.py"),)
    run_study(study, tmp_path / "one", jobs=1, progress=False)
    run_study(study, tmp_path / "two", jobs=2, progress=False)  # threads, the default
    run_study(study, tmp_path / "loky", jobs=2, backend="loky", progress=False)
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        run_study(study, tmp_path / "dask", backend="dask", scheduler=cluster.scheduler_address, progress=False)
    base_runs, base_ts = stored_frame(tmp_path / "one" / "tiny")
    assert set(base_runs.status) == {"ok"}
    for other in ("two", "loky", "dask"):
        runs, ts = stored_frame(tmp_path / other / "tiny")
        pd.testing.assert_frame_equal(runs, base_runs)
        assert ts.keys() == base_ts.keys()
        for rid in ts:
            pd.testing.assert_frame_equal(ts[rid], base_ts[rid], check_exact=True)


def test_store_opens_without_srfm(tmp_path):
    study = load_study(tiny_study(tmp_path))
    run_study(study, tmp_path / "r", jobs=1, progress=False)
    folder = tmp_path / "r" / "tiny"
    script = textwrap.dedent(f"""
        import sys
        import duckdb, pandas as pd, pyarrow.dataset as ds
        folder = {str(folder)!r}
        runs = pd.read_parquet(folder + "/runs.parquet")
        data = ds.dataset(folder + "/timeseries", format="parquet")
        table = data.to_table(columns=["run_id", "t", "e_xb"], filter=ds.field("t") >= 1.5)
        con = duckdb.connect()
        q = con.execute(
            "SELECT r.controller, max(abs(t.e_xb)) AS m FROM read_parquet(?) t "
            "JOIN read_parquet(?) r USING (run_id) WHERE t.t >= 1.1 GROUP BY r.controller ORDER BY 1",
            [folder + "/timeseries/*.parquet", folder + "/runs.parquet"]).fetchall()
        assert "srfm_cli" not in sys.modules
        print(len(runs), table.num_rows, q)
    """)
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True).stdout
    n_runs, n_rows, rest = out.split(" ", 2)
    assert int(n_runs) == 6
    assert int(n_rows) == 6 * 51  # t = 1.50 .. 2.00 every 0.01 s
    # DuckDB's per-controller maxima equal the run index's metric (same window, t >= t_impact + blackout)
    runs = pd.read_parquet(folder / "runs.parquet")
    for controller, m in eval(rest):
        assert np.isclose(m, runs.loc[runs.controller == controller, "e_xb_max"].max(), rtol=1e-12)


def test_list_shows_studies(tmp_path):
    study = load_study(tiny_study(tmp_path))
    run_study(study, tmp_path / "r", jobs=1, progress=False)
    result = CliRunner().invoke(app, ["list", "--results", str(tmp_path / "r")])
    assert result.exit_code == 0
    line = next(line for line in result.output.splitlines() if line.startswith("tiny"))
    assert line.split()[:3] == ["tiny", "6", "6"]
    empty = CliRunner().invoke(app, ["list", "--results", str(tmp_path / "none")])
    assert "no studies" in empty.output


def test_store_reader_errors_are_clear(tmp_path):
    from srfm_cli.errors import StoreError

    with pytest.raises(StoreError, match="not a study folder"):
        StudyStore(tmp_path).runs()


def test_run_index_equals_what_pandas_builds_from_the_same_summaries(tmp_path):
    # runs.parquet is built by Arrow's JSON reader (srfm run never imports pandas); the
    # reference is pandas' own construction from the same rows, in the same order
    store = StudyStore(tmp_path / "s")
    store.prepare("x", {"runs": [{"run_id": "b"}, {"run_id": "a"}]})
    rows = {
        "a": {"run_id": "a", "status": "ok", "delta": 0, "steps": 3, "e_max": 1e-300, "flag": True,
              "cell": [1.0, 2.0], "error": "", "tail": None, "label": "2024-01-01"},
        "b": {"run_id": "b", "status": "failed", "delta": -0.25, "steps": None, "e_max": None, "flag": None,
              "cell": [1, 2], "error": "line 1\nline \"2\"", "extra": 7, "tail": None, "label": None},
        "c": {"run_id": "c", "status": "ok", "delta": 0.5, "steps": 4, "e_max": 2.5, "flag": False,
              "cell": None, "error": "é", "tail": None, "label": "x"},  # a run of an earlier study version
    }
    for rid, row in rows.items():
        store.write_run(rid, row)
    out = store.rebuild_index()
    assert [r["run_id"] for r in out] == ["b", "a", "c"]  # the study's order, then the others
    got = pd.read_parquet(store.runs_path)
    want = pd.DataFrame([{**rows[r], "timeseries": None} for r in ("b", "a", "c")])
    want["in_study"] = [True, True, False]
    # the columns in the order of the rows' keys (the reader would put the text columns first)
    assert list(got.columns) == list(want.columns), list(got.columns)
    import pyarrow as pa

    pd.testing.assert_frame_equal(got, pa.Table.from_pandas(want, preserve_index=False).to_pandas())
    # the stored types, as DuckDB or pyarrow see them: counts stay integers with a null, date-like
    # text stays text, an all-null column has no type of its own
    types = {f.name: f.type for f in pq.read_schema(store.runs_path)}
    assert types["steps"] == pa.int64() and types["delta"] == pa.float64() and types["flag"] == pa.bool_()
    assert types["label"] == types["error"] == types["status"] == pa.string()
    assert types["tail"] == pa.null() and pa.types.is_list(types["cell"])


def test_the_run_index_keeps_the_study_sweep_order_and_no_lock_is_left(tmp_path):
    # a text-valued sweep key after a numeric one: the index (and so the report's cells) keep the
    # study's [sweep] order; the writer's lock file goes with the writer
    extra = "\n[sweep]\n'impact.mass' = [1.0, 2.0]\n'scenario.method' = ['auto', 'radau']\n"
    study = load_study(tiny_study(tmp_path, extra))
    run_study(study, tmp_path / "r", jobs=1, progress=False)
    folder = tmp_path / "r" / "tiny"
    columns = list(pq.read_schema(folder / "runs.parquet").names)
    assert columns.index("impact.mass") < columns.index("scenario.method"), columns
    assert not (folder / ".lock").exists()


def test_the_command_line_runs_blas_on_one_thread():
    # srfm's matrices are tiny; OpenBLAS's idle threads would spin on the cores the runs need.
    # Both BLAS libraries (numpy's and scipy's) are limited, scipy's loaded after the CLI
    script = textwrap.dedent("""
        import srfm_cli.cli  # noqa: F401
        import numpy, scipy.linalg  # noqa: F401
        from threadpoolctl import threadpool_info
        print(sorted((i["internal_api"], i["num_threads"]) for i in threadpool_info() if i["user_api"] == "blas"))
    """)
    env = {k: v for k, v in os.environ.items() if not k.endswith("_NUM_THREADS")}
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True, env=env)
    libraries = eval(out.stdout)
    assert libraries and all(n == 1 for _, n in libraries), libraries


def test_a_study_run_does_not_load_pandas(tmp_path):
    # pandas' import is ~0.5 s of every `srfm run`'s serial start (the reports use it)
    path = tiny_study(tmp_path)
    script = textwrap.dedent(f"""
        import sys
        from srfm_cli.cli import app
        sys.argv = ["srfm", "run", {str(path)!r}, "--results", {str(tmp_path / "r")!r}, "-q", "-j", "2"]
        try:
            app()
        except SystemExit as exc:
            assert exc.code in (0, None), exc.code
        print(sorted(m for m in sys.modules if m.split(".")[0] == "pandas"))
    """)
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True).stdout
    assert out.strip().splitlines()[-1] == "[]"
    assert len(pd.read_parquet(tmp_path / "r" / "tiny" / "runs.parquet")) == 6


def test_a_worker_batch_runs_with_one_blas_thread_whatever_the_process_allows(tmp_path, monkeypatch):
    # a Dask worker started without a nanny lets BLAS use every core, and a multi-threaded LAPACK
    # changes the fast part's design in its last bits (1.2e-9 in every run, measured): the batch
    # a worker runs limits BLAS to one thread itself
    import scipy.linalg  # noqa: F401
    from threadpoolctl import threadpool_info, threadpool_limits

    from srfm_cli import runner

    seen = []

    def spy(config):
        seen.append(max((p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas"), default=1))
        raise RuntimeError("stop here")  # nothing to store: the spy only looks

    study = load_study(tiny_study(tmp_path))
    monkeypatch.setattr(runner, "simulate", spy)
    with threadpool_limits(limits=2, user_api="blas"):
        before = max(p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas")
        with pytest.raises(RuntimeError):
            runner._run_batch(str(tmp_path / "store"), "tiny", list(study.runs[:1]))
    assert seen == [1]
    assert before == 2 or os.cpu_count() == 1  # the limit the batch overrode (where BLAS can have two)


def test_a_full_disk_is_one_line_leaves_nothing_torn_and_a_rerun_completes(tmp_path, monkeypatch):
    # the disk fills after three time series: one line naming the file and the cause, exit 2;
    # no temporary or torn file; the runs stored so far stay readable and a rerun after space is
    # freed computes only the rest
    import errno

    from srfm_cli import store as store_mod
    from srfm_cli.simulate import ensure_compiled

    ensure_compiled()  # (so that the once-per-installation notice is not a line of this run's output)

    real = store_mod.pq.write_table
    calls = {"n": 0}

    def filling(table, where, **kw):
        calls["n"] += 1
        if calls["n"] > 3:
            with open(where, "wb") as fh:  # a partial file, as a full disk leaves it
                fh.write(b"PAR1")
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(table, where, **kw)

    study = tiny_study(tmp_path)
    root = tmp_path / "results"
    monkeypatch.setattr(store_mod.pq, "write_table", filling)
    r = CliRunner().invoke(app, ["run", str(study), "--results", str(root), "-q", "--jobs", "1"])
    assert r.exit_code == 2, r.output
    lines = r.stderr.splitlines()
    assert len(lines) == 1 and "No space left on device" in lines[0] and str(root / "tiny") in lines[0], r.stderr
    assert not list(root.rglob("*.tmp"))
    stored = StudyStore(root / "tiny").stored_ids()
    assert len(stored) == 3
    for rid in stored:
        assert len(StudyStore(root / "tiny").timeseries(rid)) > 0
    monkeypatch.setattr(store_mod.pq, "write_table", real)
    r = CliRunner().invoke(app, ["run", str(study), "--results", str(root), "-q"])
    assert r.exit_code == 0 and "computed 3, kept 3 already stored" in r.output, r.output


def test_a_forced_rerun_never_shows_a_reader_a_run_half_there(tmp_path, monkeypatch):
    # --force stores each run over its old files as it finishes: before every run of the rewrite,
    # every run the index lists opens whole (the report and srfm query read the same way)
    from srfm_cli import runner

    study = load_study(tiny_study(tmp_path))
    run_study(study, tmp_path, jobs=1, progress=False)
    store = StudyStore(tmp_path / "tiny")
    seen = []
    real = runner._run_one

    def checking(st, name, run):
        rows = store.runs()
        seen.append(sum(len(store.timeseries(rid)) > 0 for rid in rows.run_id))
        return real(st, name, run)

    monkeypatch.setattr(runner, "_run_one", checking)
    report = run_study(study, tmp_path, jobs=1, force=True, progress=False)
    assert report.computed == 6 and seen == [6] * 6


def test_report_and_list_say_when_a_run_is_writing_the_study(tmp_path):
    # a live `srfm run` holds the study's lock file (its pid): report and list say so in one line;
    # a lock file left by a process that has ended says nothing
    root = tmp_path / "results"
    assert CliRunner().invoke(app, ["run", str(tiny_study(tmp_path)), "--results", str(root), "-q"]).exit_code == 0
    lock = root / "tiny" / ".lock"
    lock.write_text(f"pid {os.getpid()}, since 2026-12-17T10:00:00\n")
    r = CliRunner().invoke(app, ["report", str(root / "tiny"), "-q"])
    assert r.exit_code == 0 and "a `srfm run` is writing this study" in r.stderr, r.output
    assert r.stderr.count("\n") == 1
    r = CliRunner().invoke(app, ["list", "--results", str(root)])
    assert "being written by a `srfm run`" in r.output, r.output
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    lock.write_text(f"pid {int(dead.stdout)}, since 2026-12-17T10:00:00\n")
    r = CliRunner().invoke(app, ["list", "--results", str(root)])
    assert "being written" not in r.output, r.output


def test_an_interrupted_force_is_completed_by_the_next_run(tmp_path, monkeypatch):
    # --force redoes runs over their old files; interrupted after two runs, the next plain run
    # must redo the other four (not keep them as "already stored"), then the marker goes
    from srfm_cli import runner

    study = load_study(tiny_study(tmp_path))
    run_study(study, tmp_path, jobs=1, progress=False)
    real = runner._run_one
    done = []

    def interrupted(st, name, run):
        if len(done) == 2:
            raise KeyboardInterrupt
        done.append(run.run_id)
        return real(st, name, run)

    monkeypatch.setattr(runner, "_run_one", interrupted)
    with pytest.raises(KeyboardInterrupt):
        run_study(study, tmp_path, jobs=1, force=True, progress=False)
    monkeypatch.setattr(runner, "_run_one", real)
    report = run_study(study, tmp_path, jobs=1, progress=False)
    assert report.computed == 4 and report.skipped == 2
    assert not (tmp_path / "tiny" / ".force").exists()
    assert run_study(study, tmp_path, jobs=1, progress=False).computed == 0


def test_a_refused_second_run_leaves_the_holders_lock_in_place(tmp_path):
    # the holder's lock file names it while it writes: a second `srfm run` refused meanwhile
    # must not remove it (report and list read it; a third run must still be refused)
    from srfm_cli.errors import StoreError

    store = StudyStore(tmp_path / "tiny")
    with store.lock():
        for _ in range(2):
            with pytest.raises(StoreError, match="another `srfm run`"):
                with StudyStore(tmp_path / "tiny").lock():
                    pass
            assert (tmp_path / "tiny" / ".lock").exists() and store.writer() is not None
    assert not (tmp_path / "tiny" / ".lock").exists() and store.writer() is None
