"""Running studies: the store, resume after a kill, identical results across engines."""

import json
import math
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from srfm_cli.cli import app
from srfm_cli.runner import run_study
from srfm_cli.store import BATCH_COLUMN, LOCATION, StudyStore
from srfm_cli.study import load_study

from .test_study import TINY

TIMING = ["wall_s"]
WHERE = ["timeseries", *LOCATION, BATCH_COLUMN]  # where a run lies (batch names differ from store to store)


def tiny_study(tmp_path, extra="", name="tiny"):
    p = tmp_path / f"{name}.toml"
    p.write_text(textwrap.dedent(TINY.replace('name = "tiny"', f'name = "{name}"') + extra))
    return p


def stored_frame(folder):
    """The run index (timings and where the samples lie aside), and every stored run's time series."""
    index = pd.read_parquet(folder / "runs.parquet")
    runs = index.drop(columns=TIMING + WHERE).sort_values("run_id").reset_index(drop=True)
    store = StudyStore(folder)
    ts = {rid: store.timeseries(rid) for rid in sorted(index.run_id[index.timeseries.notna()])}
    return runs, ts


def samples(folder, row, columns=None):
    """A run's samples read with pyarrow alone, where its summary row (or index row) says they are:
    a row group of the batch file, from an offset, so many rows."""
    group = pq.ParquetFile(folder / row["timeseries"]).read_row_group(int(row["timeseries_group"]), columns=columns)
    return group.slice(int(row["timeseries_offset"]), int(row["timeseries_rows"])).to_pandas()


def batch_names(folder):
    """The names of the summary batches and of the time-series batches of a study folder."""
    return ([p.name for p in sorted((folder / "runs").iterdir())],
            [p.name for p in sorted((folder / "timeseries").iterdir())])


# `srfm run` in a process of its own, as the command line runs it; argv: batch size (0: the
# store's), a file that gets a line per computed run ("" for none), then srfm's arguments
SPIED = textwrap.dedent("""
    import sys
    import srfm_cli.cli  # (first: it limits BLAS before numpy loads)
    from srfm_cli import runner, store
    batch, log = int(sys.argv[1]), sys.argv[2]
    if batch:
        store.BATCH_RUNS = batch
    if log:
        compute = runner._compute

        def logged(study, run):
            out = compute(study, run)
            with open(log, "a") as fh:
                fh.write(run.run_id + "\\n")
            return out

        runner._compute = logged
    srfm_cli.cli.app(prog_name="srfm", args=sys.argv[3:])
""")


def srfm_command(*args, batch_runs=0, log=""):
    return [sys.executable, "-c", SPIED, str(batch_runs), str(log), *map(str, args)]


def logged_runs(log):
    """The run ids a SPIED process computed, in order (a run computed twice is there twice)."""
    try:
        return log.read_text().split()
    except FileNotFoundError:
        return []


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
                "e_xb_max", "audit_energy", "wall_s", *WHERE):
        assert col in runs.columns
    # six runs of the same columns: one batch, its summaries (runs/) and its time series
    # (timeseries/) under the same name, no file per run
    summaries, series = batch_names(folder)
    assert summaries == series and len(summaries) == 1 and summaries[0].startswith("b"), (summaries, series)
    assert set(runs.timeseries) == {f"timeseries/{series[0]}"}
    # the batch holds the six runs' samples and nothing else, each run's contiguous, in row
    # groups of whole runs
    meta = pq.read_metadata(folder / "timeseries" / series[0])
    assert meta.num_rows == runs.timeseries_rows.sum()
    for group, rows in runs.groupby("timeseries_group"):
        rows = rows.sort_values("timeseries_offset")
        assert list(rows.timeseries_offset) == [0, *np.cumsum(rows.timeseries_rows)[:-1]]
        assert meta.row_group(int(group)).num_rows == rows.timeseries_rows.sum()
    store = StudyStore(folder)
    for row in runs.to_dict("records"):
        ts = store.timeseries(row["run_id"])
        assert len(ts) == row["timeseries_rows"] > 0 and (ts.run_id == row["run_id"]).all()
        pd.testing.assert_frame_equal(ts, samples(folder, row), check_exact=True)  # what pyarrow alone reads there
    ts = store.timeseries(study.runs[0].run_id)
    for col in ("run_id", "t", "xb", "d2_2", "xb_dot", "xe", "xe_rigid", "xe_d", "e_xb", "e_xe_actual",
                "u1_tip", "Fx", "tau_2"):
        assert col in ts.columns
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
    # a kill loses the runs of the batch not written yet, never a batch written: batches of 4
    # runs here (not 100), so that the kill lands after some
    extra = "\n[sweep]\n'impact.mass' = [1.0, 1.5, 2.0, 2.5]\n"  # 24 runs of ~0.1 s
    path = tiny_study(tmp_path, extra)
    results = tmp_path / "results"
    env = {**os.environ, "SRFM_RESULTS": str(results)}
    proc = subprocess.Popen(srfm_command("run", path, "--jobs", "1", "-q", batch_runs=4),
                            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    summaries = results / "tiny" / "runs"
    deadline = time.time() + 120
    while time.time() < deadline and (not summaries.is_dir() or len(list(summaries.glob("b*.parquet"))) < 2):
        time.sleep(0.02)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    before = {p.name: p.stat().st_mtime_ns for p in summaries.glob("b*.parquet")}
    stored = StudyStore(results / "tiny").stored_ids()
    assert 2 <= len(before) < 6, "the kill must land mid-study"
    assert len(stored) == 4 * len(before)  # every batch written whole, the runs after it lost
    study = load_study(path)
    report = run_study(study, results, jobs=1, progress=False)
    assert report.skipped == len(stored) and report.computed == 24 - len(stored)
    after = {p.name: p.stat().st_mtime_ns for p in summaries.glob("b*.parquet")}
    assert all(after.get(name) == mtime for name, mtime in before.items())  # kept as they were
    assert len(after) == len(before) + 1  # the rest in one batch (of up to 100)
    index = pd.read_parquet(results / "tiny" / "runs.parquet")
    assert len(index) == index.run_id.nunique() == 24 and set(index.status) == {"ok"}
    # the runs stored before the kill are still those batches' (none computed twice)
    assert {name.split("/")[-1] for name in index.timeseries[index.run_id.isin(stored)]} <= before.keys()
    for p in (results / "tiny" / "timeseries").glob("*.parquet"):
        pq.read_table(p)  # every file readable
    assert not list((results / "tiny").rglob("*.tmp"))
    # no time series left that no summary names (a kill between a batch's two files leaves one)
    assert batch_names(results / "tiny")[0] == batch_names(results / "tiny")[1]


def test_the_stored_study_file_is_the_file_as_given(tmp_path):
    # (the study's text once held the last run's configuration: a report read no [report] table)
    path = tiny_study(tmp_path, "\n[report]\nbaseline = \"nmpc\"\n")
    study = load_study(path)
    assert study.text == path.read_text()
    run_study(study, tmp_path / "r", jobs=1, progress=False)
    assert (tmp_path / "r" / "tiny" / "study.toml").read_text() == path.read_text()


def test_an_index_left_out_of_date_is_rebuilt_by_the_next_run(tmp_path):
    # a srfm run killed while it wrote the index (3-15 s at 100,000 runs) leaves batches the index
    # does not name; the next run, which has nothing to compute, must index them
    study = load_study(tiny_study(tmp_path))
    run_study(study, tmp_path / "r", jobs=1, progress=False)
    folder = tmp_path / "r" / "tiny"
    store = StudyStore(folder)
    old = pd.read_parquet(folder / "runs.parquet")
    row = store.run_row(old.run_id[0])
    rows = {k: v for k, v in row.items() if k not in (*WHERE, "in_study")}
    store.write_run(rows["run_id"], {**rows, "e_xb_max": 123.0})  # a later batch, not indexed
    assert pd.read_parquet(folder / "runs.parquet").set_index("run_id").loc[rows["run_id"], "e_xb_max"] != 123.0
    report = run_study(study, tmp_path / "r", jobs=1, progress=False)
    assert report.computed == 0 and report.skipped == 6
    assert pd.read_parquet(folder / "runs.parquet").set_index("run_id").loc[rows["run_id"], "e_xb_max"] == 123.0


def test_a_forced_rewrite_reads_the_old_index_whole_only_for_rows_that_outlive_it(tmp_path, monkeypatch):
    # the index's rebuild after a run reads the index on disk; its rows whose runs a newer batch
    # holds again are dropped, so a --force that redoes every run read 119 columns for nothing
    # (~25 ms of 600 short runs' end): only the names (run id, batch) are read first, the rest
    # of the file only where some row outlives the new batches (a run of an earlier study
    # version); the index's columns and types take part either way (a column of an earlier
    # srfm that no new batch has stays, null)
    import srfm_cli.store as store_mod

    reads = []
    real = store_mod.pq.ParquetFile

    def spied(source, *args, **kwargs):
        fh = real(source, *args, **kwargs)
        if Path(str(source)).name == "runs.parquet":
            read = fh.read
            fh.read = lambda columns=None, **kw: (reads.append(None if columns is None else tuple(columns)),
                                                  read(columns=columns, **kw))[1]
        return fh

    path = tiny_study(tmp_path)
    folder = tmp_path / "r" / "tiny"
    run_study(load_study(path), tmp_path / "r", jobs=1, progress=False)
    index = pq.read_table(folder / "runs.parquet")
    legacy = pa.array([float(i) for i in range(index.num_rows)])
    pq.write_table(index.add_column(3, "legacy_metric", legacy), folder / "runs.parquet")  # (as an earlier srfm's)
    before = pq.read_table(folder / "runs.parquet")
    monkeypatch.setattr(store_mod.pq, "ParquetFile", spied)
    path.write_text(path.read_text().replace("delta = [-0.1, 0.0, 0.1]", "delta = [0.0, 0.1]"))
    run_study(load_study(path), tmp_path / "r", jobs=1, force=True, progress=False)
    assert None in reads, reads  # (the two runs of delta -0.1 outlive: read whole)
    after = pq.read_table(folder / "runs.parquet")
    old = before.filter(pa.array([d == -0.1 for d in before.column("delta").to_pylist()]))
    kept = after.filter(pa.array([not x for x in after.column("in_study").to_pylist()]))
    assert kept.num_rows == 2 and kept.drop_columns(["in_study"]).equals(old.drop_columns(["in_study"]))
    assert after.num_rows == 6 and sum(after.column("in_study").to_pylist()) == 4
    reads.clear()
    path.write_text(path.read_text().replace("delta = [0.0, 0.1]", "delta = [-0.1, 0.0, 0.1]"))
    run_study(load_study(path), tmp_path / "r", jobs=1, force=True, progress=False)
    assert None not in reads and ("run_id", BATCH_COLUMN) in reads, reads  # (no row outlives: the names only)
    final = pq.read_table(folder / "runs.parquet")
    assert final.num_rows == 6 and all(final.column("in_study").to_pylist())
    assert sorted(final.column("run_id").to_pylist()) == sorted(before.column("run_id").to_pylist())
    assert final.schema.field("legacy_metric").type == pa.float64() and final.column("legacy_metric").null_count == 6
    assert final.schema.field("error").type == before.schema.field("error").type == pa.string()


def test_force_recomputes(tmp_path):
    study = load_study(tiny_study(tmp_path))
    run_study(study, tmp_path / "r", jobs=1, progress=False)
    folder = tmp_path / "r" / "tiny"
    files = [*(folder / "runs").glob("*.parquet"), *(folder / "timeseries").glob("*.parquet")]
    before = {p: p.stat().st_mtime_ns for p in files}
    runs_before, ts_before = stored_frame(folder)
    time.sleep(0.01)  # a rewritten file gets a later modification time
    report = run_study(study, tmp_path / "r", jobs=1, force=True, progress=False)
    assert report.computed == 6 and report.skipped == 0
    # every run stored again, in a later batch; the earlier batch, none of whose runs is current
    # any more, is gone
    assert len(before) == 2 and not any(p.exists() for p in before)
    later = [*(folder / "runs").glob("*.parquet"), *(folder / "timeseries").glob("*.parquet")]
    assert len(later) == 2 and all(p.stat().st_mtime_ns > max(before.values()) for p in later)
    assert min(p.name for p in later) > max(p.name for p in before)  # batch names sort by write time
    assert set(pd.read_parquet(folder / "runs.parquet").timeseries) == {
        f"timeseries/{p.name}" for p in later if p.parent.name == "timeseries"}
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
    for rid, row in rows.items():  # each a batch of its own, a, b, c
        store.write_run(rid, row)
    out = store.rebuild_index()
    assert out.column("run_id").to_pylist() == ["b", "a", "c"]  # the study's order, then the others
    got = pd.read_parquet(store.runs_path)
    stored = {rid: {**row, "timeseries": None, **dict.fromkeys(LOCATION)} for rid, row in rows.items()}
    want = pd.DataFrame([stored[r] for r in ("b", "a", "c")])
    # the columns in the order of the rows' keys as the batches hold them, oldest first (the
    # reader would put the text columns first)
    want = want[list(dict.fromkeys(k for row in stored.values() for k in row))]
    want["in_study"] = [True, True, False]
    # each run's summary batch, last before in_study (each of the three runs has a batch of its own)
    batches = got.pop(BATCH_COLUMN)
    assert sorted(batches) == sorted(p.name for p in (store.folder / "runs").iterdir()) and batches.nunique() == 3
    assert list(got.columns) == list(want.columns), list(got.columns)
    assert out.equals(pq.read_table(store.runs_path))  # what it returns is what it wrote

    pd.testing.assert_frame_equal(got, pa.Table.from_pandas(want, preserve_index=False).to_pandas())
    # the stored types, as DuckDB or pyarrow see them: counts stay integers with a null, date-like
    # text stays text, an all-null column has no type of its own
    types = {f.name: f.type for f in pq.read_schema(store.runs_path)}
    assert types["steps"] == pa.int64() and types["delta"] == pa.float64() and types["flag"] == pa.bool_()
    assert types["label"] == types["error"] == types["status"] == pa.string()
    assert types["tail"] == pa.null() and pa.types.is_list(types["cell"])


SUMMARY_CASES = {  # columns of summary rows whose types a batch must infer from all its rows
    "ints among floats": [1, 2.5, None],
    "ints with a null": [1, None, 3],
    "an int and NaN": [math.nan, 1, None],  # the NaN is null: the column stays int64
    "only infinities": [math.inf, -math.inf, None],
    "a numpy float": [np.float64(2.5), 1, None],
    "booleans": [True, None, False],
    "date-like text": ["2024-01-01", None, "é€"],
    "empty text": ["", None, "x"],
    "all null": [None, None, None],
    "an int beyond int64": [2**70, 1, None],
    "lists": [[1, 2], [1.5, math.inf], []],
    "tables": [{"x": 1, "y": 2.0}, {"x": 3, "y": math.nan}, None],
    "date-like text and NaN": ["2024-01-01", math.nan, None],  # text: the NaN is null, not a number
    "an int beyond a float": [10**400, 1.5, None],
    "the int64 limits": [2**63 - 1, -(2**63), None],
    "an int above 2**53 among floats": [2**53 + 1, 0.5, None],
    "negative zero": [-0.0, 0.0, None],
    "text with NUL": ["a\x00b", None, "c"],
    "a column of 20 with nulls": [i if i % 3 else None for i in range(20)],  # bitmaps of 3 bytes
    "a float column of 20 with NaN": [i / 7 if i % 4 else math.nan for i in range(20)],
}


@pytest.mark.parametrize("case", SUMMARY_CASES)
def test_summary_rows_get_the_types_and_values_of_arrows_json_reader(case):
    # the summary batch's table is built from buffers where it can; Arrow's JSON reader (the
    # path before, and the fallback) is the reference for every column's type and values
    from srfm_cli.store import _rows_table, _rows_table_json

    values = SUMMARY_CASES[case]
    rows = [{"run_id": f"r{i}", "v": v} for i, v in enumerate(values)]
    rows[1]["late"] = 4.0  # a key the first row lacks: null there
    got, want = _rows_table(rows), _rows_table_json(rows, dict.fromkeys(k for row in rows for k in row))
    # (repr: -0.0 and 0.0 compare equal)
    assert got.schema == want.schema and repr(got.to_pylist()) == repr(want.to_pylist()), (got.schema, want.schema)


def test_summary_rows_of_numbers_text_and_flags_skip_the_json_reader(monkeypatch):
    # a batch of summary rows as runs give them is built from buffers: the JSON reader (4x the
    # time) is not called
    from srfm_cli import store

    def refuse(rows, keys):
        raise AssertionError("the JSON reader was used")

    monkeypatch.setattr(store, "_rows_table_json", refuse)
    rows = [{"run_id": f"r{i}", "status": "ok" if i % 2 else "diverged", "delta": 0.1 * i, "steps": 100 + i,
             "method_switch_t": math.nan, "e_max": None if i == 3 else 1e-3 * i, "warning": "", "in_study": True}
            for i in range(12)]
    table = store._rows_table(rows)
    assert table.num_rows == 12 and table.schema.field("method_switch_t").type == pa.null()
    assert table.column("e_max").null_count == 1 and table.column("steps").type == pa.int64()


def test_summary_rows_of_mixed_kinds_fail_as_arrows_json_reader_does():
    from srfm_cli.store import _rows_table

    for values in ([True, 2], [1, "x"]):
        with pytest.raises(pa.ArrowInvalid, match="changed from"):
            _rows_table([{"v": v} for v in values])
    with pytest.raises(pa.ArrowInvalid, match="surrogate"):  # text that is not UTF-8
        _rows_table([{"v": "\ud800"}, {"v": "x"}])
    assert _rows_table([{}, {}]).num_rows == 2  # rows without a key: as many rows as the reader gives


def test_summary_batches_with_a_date_like_column_read_as_timestamps_join_the_text_of_others():
    # before the date-like fix, Arrow's JSON reader typed a batch's date-like text column as
    # timestamps; such a batch beside one holding text in that column failed the index's rebuild
    # with a TypeError (a datetime given to the JSON encoder). Now the column is text in both
    # (a midnight as the date it was read from) and the other columns keep their types
    import io

    import pyarrow.json as pj

    from srfm_cli.store import _concat

    def old_batch(labels):  # (read as srfm 0.6.0 read a summary batch)
        return pj.read_json(io.BytesIO("".join(json.dumps({"run_id": f"r{i}", "label": x, "e": 1.0}) + "\n"
                                               for i, x in enumerate(labels)).encode()))

    dates, times = old_batch(["2024-01-01", "2024-03-05"]), old_batch(["2024-01-01 12:30:00", None])
    assert pa.types.is_timestamp(dates.schema.field("label").type), dates.schema
    new = pa.table({"run_id": ["b"], "label": ["b-run"], "e": [2.0]})
    table = _concat([dates, times, new])
    assert table.schema.field("label").type == pa.string() and table.schema.field("e").type == pa.float64()
    assert table.column("label").to_pylist() == ["2024-01-01", "2024-03-05", "2024-01-01T12:30:00", None, "b-run"]
    alone = _concat([dates, dates])  # (where the batches agree, nothing is cast)
    assert pa.types.is_timestamp(alone.schema.field("label").type)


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


def test_a_study_run_loads_neither_pandas_nor_scipy_linalg_nor_numba_s_compiler(tmp_path):
    # what a `srfm run` that computes does not import, each a part of its serial start: pandas
    # (~0.5 s; the reports use it), scipy.linalg (0.17-0.34 s; its Cython BLAS and LAPACK are
    # loaded alone) and the lowering implementations that numba's refresh before a cache load
    # imports (0.4-0.45 s with the rest of the refresh), of which compiled code loaded from the
    # cache needs only those its environments live in (np.linalg's). The runs computed that way are
    # equal to the bit to the same runs computed in this process (the same machine code, whose
    # loads in this test process may have had the refresh or not: what is checked is that code
    # loaded without it runs as it should), and numba's timing callbacks are back after the loads
    from srfm_cli.simulate import ensure_compiled, simulate

    ensure_compiled()  # (the cache is there: the subprocess only loads)
    path = tiny_study(tmp_path)
    script = textwrap.dedent(f"""
        import sys
        from srfm_cli.cli import app
        for force in ([], ["--force"]):  # (a --force's rebuild of the index too)
            sys.argv = ["srfm", "run", {str(path)!r}, "--results", {str(tmp_path / "r")!r}, "-q", "-j", "2", *force]
            try:
                app()
            except SystemExit as exc:
                assert exc.code in (0, None), exc.code
        print(sorted(m for m in sys.modules if m.split(".")[0] == "pandas"))
        print(sorted(m for m in sys.modules if m.startswith("scipy.linalg")))
        refreshed = ("numba.np.random.generator_methods", "numba.typed.typeddict", "numba.core.inline_closurecall")
        print(sorted(m for m in refreshed if m in sys.modules))
        import llvmlite.binding.ffi as ffi  # numba's timing events on LLVM calls: off during a load only
        print(len(ffi.lib._lock._cblist))
        print(sorted(m for m in ("numpy.ma", "yaml", "numba.np.arrayobj", "numba.np.linalg") if m in sys.modules))
    """)
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True,
                         cwd=tmp_path).stdout
    lines = out.strip().splitlines()[-5:]
    assert lines[0] == "[]" and lines[2] == "[]" and int(lines[3]) >= 1, out
    # nor numpy.ma (numba's typing of a first array argument), PyYAML (numba's configuration
    # file, where there is none) and the lowering modules that loaded environments name
    assert lines[4] == "[]", out
    assert eval(lines[1]) == ["scipy.linalg.cython_blas", "scipy.linalg.cython_lapack"], out  # (not the package)
    folder = tmp_path / "r" / "tiny"
    assert len(pd.read_parquet(folder / "runs.parquet")) == 6
    store = StudyStore(folder)
    for run in load_study(path).runs[::2]:
        result = simulate(run.config)
        stored = samples(folder, store.run_row(run.run_id)).drop(columns="run_id")
        assert list(stored.columns) == list(result.columns)
        assert np.array_equal(stored.to_numpy(), result.block, equal_nan=True), run.run_id


def test_finding_the_stored_runs_does_not_import_pyarrow_compute(tmp_path):
    # every `srfm run` starts by reading which runs are stored; pyarrow.compute's import (~60 ms:
    # it wraps ~290 kernels and parses their docstrings) was 0.08-0.13 s of that serial start. It
    # is needed after the last run (the index's rebuild), and imported meanwhile on a thread
    path = tiny_study(tmp_path)
    run_study(load_study(path), tmp_path / "r", jobs=1, progress=False)
    script = textwrap.dedent(f"""
        import sys
        from srfm_cli.store import StudyStore
        stored, stale = StudyStore({str(tmp_path / "r" / "tiny")!r}).stored()
        print(len(stored), stale, "pyarrow.compute" in sys.modules)
    """)
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True).stdout
    assert out.split() == ["6", "False", "False"], out


def test_numba_s_runtime_is_compiled_once_then_loaded_from_the_cache(tmp_path):
    # numba compiles its runtime's own functions (reference counts, the abort of an unresolved
    # symbol) from IR in every process (63 ms measured); srfm's loads keep them compiled in its
    # cache. A first process compiles and keeps them, the next loads them, a run computes the same
    # either way (the compiled code increments and decrements through them); a file that does not
    # read, or whose object code is not what was kept (its checksum), is compiled and written
    # again. (The file is this test's own: runtime_cache_path is pointed at tmp_path.)
    import hashlib
    import pickle

    from numba.core.registry import cpu_target

    from srfm_cli import compiled_cache_root
    from srfm_cli.model.loading import runtime_cache_path
    from srfm_cli.simulate import ensure_compiled

    ensure_compiled()
    codegen = cpu_target.target_context.codegen()
    kept = runtime_cache_path(codegen, "ir")  # keyed on the IR (NUMBA_DEBUG_NRT changes it), target and LLVM
    assert kept.parent == compiled_cache_root() / "numba-runtime" and kept != runtime_cache_path(codegen, "ir2")
    path = tmp_path / "nrt.pickle"
    script = textwrap.dedent(f"""
        import hashlib
        from pathlib import Path
        from numba.core import codegen
        from srfm_cli.model import loading
        keys = []
        loading.runtime_cache_path = lambda codegen, ir_text: keys.append(hashlib.sha256(ir_text.encode()).hexdigest()) \
            or Path({str(path)!r})
        compiled = []
        add = codegen.CPUCodeLibrary.add_ir_module
        codegen.CPUCodeLibrary.add_ir_module = lambda self, m: compiled.append(self.name) or add(self, m)
        from srfm_cli.params import ImpactParams, ScenarioParams
        from srfm_cli.simulate import RunConfig, simulate
        r = simulate(RunConfig(delta=0.1, impact=ImpactParams(t=0.01, duration=0.01),
                               scenario=ScenarioParams(t_end=0.04, move=(0.0, 0.04))))
        print(keys)
        print(r.status, compiled.count("nrt"), hashlib.sha256(r.block.tobytes()).hexdigest())
    """)
    from numba.core.runtime import nrtdynmod

    ir_key = hashlib.sha256(str(nrtdynmod.create_nrt_module(cpu_target.target_context)[0]).encode()).hexdigest()

    def run():  # the run's status, NRT modules compiled, the run's digest; the IR keyed is this one's
        lines = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                               check=True).stdout.strip().splitlines()
        assert eval(lines[-2]) == [ir_key], lines  # (the key is the same in every process)
        return lines[-1].split()

    first = run()
    assert first[:2] == ["ok", "1"] and path.is_file(), first
    digest, state = pickle.loads(path.read_bytes())
    assert state[:2] == ("nrt", "object") and len(state[2][0]) > 1000  # (its object code)
    assert digest == hashlib.sha256(pickle.dumps(state[2])).hexdigest()
    second = run()
    assert second == ["ok", "0", first[2]], (first, second)
    obj, bitcode = state[2]
    broken = {"not a pickle": b"not a pickle",  # then a kept runtime whose object code changed
              "a changed object": pickle.dumps((digest, (state[0], state[1], (obj[:-1] + b"x", bitcode)))),
              "an old layout": pickle.dumps(state)}
    for why, data in broken.items():
        path.write_bytes(data)
        again = run()
        assert again == ["ok", "1", first[2]], (why, again)
        assert pickle.loads(path.read_bytes())[1][:2] == ("nrt", "object"), why
    assert not list(tmp_path.glob("*.tmp"))


def test_cached_code_loads_without_parsing_its_bitcode_until_a_later_function_links_it():
    # numba parses a cached library's bitcode at every load, to list its defined symbols (0.18 s
    # of the 0.39 s a run's loads took); srfm reads them off the object file's symbol table. In a
    # fresh process: a run's loads parse no bitcode, the symbols read are numba's for every library
    # loaded, and a function compiled afterwards that calls a loaded one (as a plug-in's law calls
    # srfm's kernels) links it (its bitcode parsed then) and computes what the loaded one computes
    from srfm_cli.simulate import ensure_compiled

    ensure_compiled()  # (the cache is there: the subprocess only loads)
    script = textwrap.dedent("""
        import llvmlite.binding as ll
        import numpy as np
        from numba import njit
        from numba.core import codegen

        from srfm_cli.model import loading
        from srfm_cli.params import ImpactParams, ScenarioParams
        from srfm_cli.simulate import RunConfig, simulate
        from srfm_cli.trajectory import pack_quintic, quintic

        parsed, states = [], []
        parse = ll.parse_bitcode
        ll.parse_bitcode = lambda b: parsed.append(len(b)) or parse(b)
        srfm_unserialize = codegen.CPUCodeLibrary._unserialize.__func__
        codegen.CPUCodeLibrary._unserialize = classmethod(
            lambda cls, cg, state: states.append(state) or srfm_unserialize(cls, cg, state))
        result = simulate(RunConfig(delta=0.1, impact=ImpactParams(t=0.01, duration=0.01),
                                    scenario=ScenarioParams(t_end=0.04, move=(0.0, 0.04))))
        assert result.status == "ok", result.status
        print("parsed during the run", len(parsed))
        loaded = [s[2] for s in states if s[1] == "object"]
        ll.parse_bitcode = parse
        differ = []
        for obj, bitcode in loaded:
            module = ll.parse_bitcode(bitcode)
            numba_defined = {g.name for g in (*module.functions, *module.global_variables) if not g.is_declaration}
            if loading._elf_defined_symbols(obj) != numba_defined:
                differ.append(sorted(numba_defined ^ loading._elf_defined_symbols(obj))[:3])
        print("libraries", len(loaded), "differ", differ)
        ll.parse_bitcode = lambda b: parsed.append(len(b)) or parse(b)
        tr = pack_quintic(np.zeros(5), np.arange(5.0), 0.0, 1.0)
        a = [np.zeros(5) for _ in range(3)]
        quintic(tr, 0.3, *a)
        library = quintic.overloads[quintic.signatures[0]].library
        pending = "_srfm_bitcode" in library.__dict__

        @njit
        def caller(tr, t, x, y, z):
            quintic(tr, t, x, y, z)

        b = [np.zeros(5) for _ in range(3)]
        caller(tr, 0.3, *b)
        print("linked", pending, "_srfm_bitcode" in library.__dict__, len(parsed) >= 1,
              all(np.array_equal(x, y) for x, y in zip(a, b)) and a[0][1] > 0)
    """)
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True).stdout
    lines = out.strip().splitlines()
    assert lines[-3] == "parsed during the run 0", out
    n = int(lines[-2].split()[1])
    assert n >= 8 and lines[-2].endswith("differ []"), out  # (a run calls ~11 functions from Python)
    assert lines[-1] == "linked True False True True", out


def test_a_runs_load_imports_none_of_numbas_lowering_modules_and_computes_the_same():
    # a loaded function's environment names the module it was written in, and numba's rebuild
    # imports it: numba's lowering modules (np.arrayobj, np.linalg, cpython.unicode ...), 0.15 s
    # of every process's first run. srfm's loads give such an environment a dictionary of its
    # module's name alone (nopython code never reads the rest). In fresh processes: a run loads
    # without importing them and computes the same to the bit as one whose process imported
    # them first (numba's own rebuild, the real dictionaries); the environments rebuilt lazily
    # keep their names; a function compiled afterwards that uses np.linalg (its
    # lowering imported then) and calls a loaded function computes right
    from srfm_cli.simulate import ensure_compiled

    ensure_compiled()
    script = textwrap.dedent("""
        import hashlib, json, sys
        import numpy as np
        if sys.argv[1] == "imported":
            import numba.np.arrayobj, numba.np.linalg, numba.cpython.unicode, numba.np.arraymath  # noqa
        from numba import njit
        from numba.core.environment import Environment
        from srfm_cli.params import ImpactParams, ScenarioParams
        from srfm_cli.simulate import RunConfig, simulate
        lowering = ("numba.np.arrayobj", "numba.np.linalg", "numba.cpython.unicode", "numba.np.arraymath")
        r = simulate(RunConfig(delta=0.1, impact=ImpactParams(t=0.01, duration=0.01),
                               scenario=ScenarioParams(t_end=0.04, move=(0.0, 0.04))))
        imported = [m for m in lowering if m in sys.modules]
        lazy = [e for e in list(Environment._memo.values()) if list(e.globals) == ["__name__"]]

        @njit
        def solve_twice(a, b):
            return np.linalg.solve(a, b) * 2.0

        a, b = np.array([[4.0, 1.0], [1.0, 3.0]]), np.array([1.0, 2.0])
        print(json.dumps({"status": r.status, "imported": imported, "lazy": len(lazy),
                          "lazy modules": sorted({e.globals["__name__"] for e in lazy}),
                          "named": all(e.env_name for e in lazy),
                          "run": hashlib.sha256(r.block.tobytes()).hexdigest(), "metrics": repr(sorted(r.metrics.items())),
                          "later compile": bool(np.allclose(solve_twice(a, b), 2.0 * np.linalg.solve(a, b)))}))
    """)
    lazy, imported = (json.loads(subprocess.run([sys.executable, "-c", script, how], capture_output=True, text=True,
                                                check=True).stdout.strip().splitlines()[-1])
                      for how in ("lazy", "imported"))
    assert lazy["status"] == imported["status"] == "ok" and lazy["imported"] == [], lazy
    assert lazy["run"] == imported["run"] and lazy["metrics"] == imported["metrics"]  # the same run, to the bit
    assert lazy["lazy"] >= 100 and lazy["named"] and all(m.startswith("numba.") for m in lazy["lazy modules"]), lazy
    assert {"numba.np.arrayobj", "numba.np.linalg"} <= set(lazy["lazy modules"]), lazy
    # (modules imported first: numba's rebuild, their dictionaries)
    assert not set(imported["lazy modules"]) & {"numba.np.arrayobj", "numba.np.linalg", "numba.cpython.unicode",
                                                "numba.np.arraymath"}, imported
    assert lazy["later compile"] and imported["later compile"]

def test_loaded_code_that_needs_a_skipped_modules_symbols_gets_the_module_imported(tmp_path):
    # the lazy environments skip importing numba's modules, but a module's import can give LLVM
    # symbols that loaded machine code refers to: numba.cpython.hashing's hash secret, which
    # compiled string hashing reads (without it the load crashed the process: a segmentation
    # fault). A function of srfm's cache locator that hashes a string, compiled in one process
    # and loaded in the next, hashes as Python does there: hashing's environments are rebuilt
    # as numba rebuilds them (its import), and where a module with symbols is not known as such
    # (a future numba's), the library's unresolved symbols have the skipped modules imported
    (tmp_path / "hashmod.py").write_text("from numba import njit\n\n\n@njit(cache=True)\ndef h(s):\n    return hash(s)\n")
    script = textwrap.dedent(f"""
        import json, sys
        from srfm_cli.model import loading
        module, place = {str(tmp_path / "hashmod.py")!r}, ({str(tmp_path / "cache")!r}, "stamp")
        srfm_place = loading._place
        loading._place = lambda py_file: place if py_file == module else srfm_place(py_file)  # srfm's locator
        if sys.argv[1] == "unknown":
            loading._WITH_SYMBOLS = frozenset()
        calls = []
        import_skipped = loading._import_skipped
        loading._import_skipped = lambda: calls.append(sorted(loading._NOT_IMPORTED)) or import_skipped()
        sys.path.insert(0, {str(tmp_path)!r})
        import hashmod
        same = hashmod.h("a string") == hash("a string")
        print(json.dumps({{"same": same, "hits": sum(hashmod.h.stats.cache_hits.values()),
                          "imported": [c for c in calls if c],
                          "hashing": "numba.cpython.hashing" in sys.modules}}))
    """)

    def run(how):
        return json.loads(subprocess.run([sys.executable, "-c", script, how], capture_output=True, text=True,
                                         check=True).stdout.strip().splitlines()[-1])

    first = run("known")
    assert first["same"] and first["hits"] == 0, first  # (compiled and cached)
    known, unknown = run("known"), run("unknown")
    for loaded in (known, unknown):  # (loaded by srfm's path)
        assert loaded["same"] and loaded["hits"] == 1 and loaded["hashing"], loaded
    assert known["imported"] == [], known  # (hashing imported by its environments' rebuild)
    assert len(unknown["imported"]) == 1 and "numba.cpython.hashing" in unknown["imported"][0], unknown


def test_an_exact_array_is_typed_as_numba_types_it_and_anything_else_goes_to_numba():
    # numba's typing of an array checks first that it is no masked array, which imports
    # numpy.ma (40-60 ms of every process); srfm types an exact np.ndarray itself: the same type
    # as numba's for every layout, dimension, dtype and writability, and numba's own answer
    # (an error) for a masked array, an array subclass and an unsupported dtype
    from numba.core import errors
    from numba.core.typing.typeof import Purpose, _TypeofContext, typeof_impl

    ours = typeof_impl.dispatch(np.ndarray)
    assert ours._srfm and ours._numba.__name__ == "_typeof_ndarray"
    c = _TypeofContext(Purpose.argument)
    base = np.arange(24.0).reshape(4, 6)
    frozen = base.copy()
    frozen.flags.writeable = False
    arrays = [base, np.asfortranarray(base), base[:, ::2], base[1], np.array(2.0), frozen,
              np.zeros(3, dtype=np.int64), np.zeros((2, 2), dtype=np.complex128), np.zeros(4, dtype=bool),
              np.zeros(2, dtype=np.float32), np.zeros((1, 1, 3)), np.zeros(0), np.zeros(2, dtype=object),
              np.zeros(2, dtype="U3"), np.zeros(2, dtype=[("a", "f8"), ("b", "i4")])]
    for a in arrays:
        assert ours(a, c) == ours._numba(a, c), a.dtype
    assert str(ours(base[:, ::2], c)) == "array(float64, 2d, A)" and ours(frozen, c).mutable is False
    for odd in (np.ma.masked_array([1.0, 2.0]), np.zeros(2, dtype="V8"), np.zeros(2, dtype=np.longdouble)):
        with pytest.raises(errors.NumbaError) as numba_error:
            ours._numba(odd, c)
        with pytest.raises(type(numba_error.value)):
            ours(odd, c)

    class Sub(np.ndarray):
        pass

    sub = np.zeros(3).view(Sub)
    assert ours(sub, c) == ours._numba(sub, c)


def test_numba_reads_its_configuration_file_as_it_would_without_srfm(tmp_path):
    # numba imports PyYAML (~45 ms) in case a .numba_config.yaml lies in the working folder;
    # srfm imports numba without it where none does, and numba then finds the file, and
    # PyYAML, if one is put there later (numba reads it again before it compiles); with one
    # there from the start it is read at numba's import, as numba reads it
    script = textwrap.dedent("""
        import sys
        from pathlib import Path
        import srfm_cli.model.jit  # noqa: F401
        import numba.core.config as config
        before = ("yaml" in sys.modules, config.DEBUG_CACHE)
        Path(".numba_config.yaml").write_text("debug_cache: 1\\n")
        config.reload_config()
        print(before, config.DEBUG_CACHE, "yaml" in sys.modules)
    """)
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_DEBUG_CACHE"}
    later = tmp_path / "later"
    later.mkdir()
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True, cwd=later,
                         env=env).stdout.strip().splitlines()[-1]
    assert out == "(False, 0) 1 True", out
    first = tmp_path / "first"
    first.mkdir()
    (first / ".numba_config.yaml").write_text("debug_cache: 1\n")
    out = subprocess.run([sys.executable, "-c", "import srfm_cli.model.jit, numba.core.config as c; "
                          "print(c.DEBUG_CACHE)"], capture_output=True, text=True, check=True, cwd=first,
                         env=env).stdout.strip().splitlines()[-1]
    assert out == "1", out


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
    monkeypatch.setattr("srfm_cli.simulate.simulate", spy)  # (what runner._compute imports)
    monkeypatch.setattr(runner, "_BLAS_LIMITED", False)  # a fresh worker
    with threadpool_limits(limits=2, user_api="blas"):
        before = max(p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas")
        with pytest.raises(RuntimeError):
            runner._run_batch("tiny", list(study.runs[:1]))
    assert seen == [1]
    assert before == 2 or os.cpu_count() == 1  # the limit the batch overrode (where BLAS can have two)


BLAS_SPY = """
import json, sys
from threadpoolctl import threadpool_info
from srfm_cli.controllers import riccati
def threads():
    return max((p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas"), default=1)
seen, real = [], riccati.design_gain
def spy(*args):
    seen.append(threads())
    return real(*args)
riccati.design_gain = spy
from srfm_cli.cli import app
from srfm_cli import lapack
lapack.load()
before = threads()
try:
    app(["run", sys.argv[1], "--results", sys.argv[2], "-q", "--jobs", "2", "--backend", sys.argv[3]],
        standalone_mode=False)
finally:
    print(json.dumps({"before": before, "seen": seen}))
"""


def test_a_run_designs_on_one_blas_thread_whatever_the_environment_says(tmp_path):
    # OPENBLAS_NUM_THREADS=2 set by the user stays the process's setting (the command line sets 1
    # only where nothing is set), and every design of a `srfm run` on threads still runs on one
    # BLAS thread (loky's and Dask's workers: the worker-batch test above)
    study = tiny_study(tmp_path)
    study.write_text(study.read_text().replace('kind = "smc_lqr"\nlqr = false', 'kind = "smc_lqr"'))  # (its LQR)
    env = {k: v for k, v in os.environ.items() if not k.endswith("_NUM_THREADS")}
    env.update(OPENBLAS_NUM_THREADS="2", OMP_NUM_THREADS="2", MKL_NUM_THREADS="2")
    out = subprocess.run([sys.executable, "-c", BLAS_SPY, str(study), str(tmp_path / "r"), "threads"],
                         capture_output=True, text=True, env=env, timeout=600)
    assert out.returncode == 0, out.stderr
    got = json.loads(out.stdout.strip().splitlines()[-1])
    assert got["before"] == 2 or os.cpu_count() == 1  # what the environment asked for, and got
    # at least the start pose's design (cached for the study) and one at each of the 3 SMC-LQR runs' capture
    assert len(got["seen"]) >= 4 and set(got["seen"]) == {1}, got


def run_until_the_disk_is_full(tmp_path, monkeypatch, **settings):
    """`srfm run` of the tiny study in batches of two runs (and the store's other ``settings``) on
    a disk that the caller's patches fill: one line naming the study's folder and the cause, exit
    2, no temporary or torn file. Returns (the study file, the results root)."""
    from srfm_cli import store as store_mod

    study = tiny_study(tmp_path)
    root = tmp_path / "results"
    for name, value in {"BATCH_RUNS": 2, **settings}.items():
        monkeypatch.setattr(store_mod, name, value)
    r = CliRunner().invoke(app, ["run", str(study), "--results", str(root), "-q", "--jobs", "1"])
    assert r.exit_code == 2, r.output
    lines = r.stderr.splitlines()
    assert len(lines) == 1 and "No space left on device" in lines[0] and str(root / "tiny") in lines[0], r.stderr
    assert not list(root.rglob("*.tmp"))
    for p in root.rglob("*.parquet"):
        pq.read_metadata(p)  # nothing torn
    return study, root


def test_a_full_disk_is_one_line_leaves_nothing_torn_and_a_rerun_completes(tmp_path, monkeypatch):
    # batches of two runs (not 100); the disk fills after two batches (their time series and
    # their summaries): one line naming the file and the cause, exit 2; no temporary or torn
    # file; the runs stored so far stay readable and a rerun after space is freed computes only
    # the rest
    import errno

    from srfm_cli import store as store_mod
    from srfm_cli.simulate import ensure_compiled

    ensure_compiled()  # (so that the once-per-installation notice is not a line of this run's output)

    # every file but a batch's time series goes through _written (a temporary name, renamed); the
    # time series are written a row group at a time by a ParquetWriter on a temporary file
    real, real_writer = store_mod._written, store_mod.pq.ParquetWriter
    summaries = []

    def filling(path, write):
        if len(summaries) == 2:  # full: every write from now on (the index's too) fails part-way
            return real(path, full)
        if path.parent.name == "runs":
            summaries.append(path)
        return real(path, write)

    def full(tmp):
        with open(tmp, "wb") as fh:  # a partial file, as a full disk leaves it
            fh.write(b"PAR1")
        raise OSError(errno.ENOSPC, "No space left on device")

    class FillingWriter(real_writer):
        def write_table(self, *args, **kw):
            if len(summaries) == 2:
                raise OSError(errno.ENOSPC, "No space left on device")
            return super().write_table(*args, **kw)

    monkeypatch.setattr(store_mod, "_written", filling)
    monkeypatch.setattr(store_mod.pq, "ParquetWriter", FillingWriter)
    study, root = run_until_the_disk_is_full(tmp_path, monkeypatch)
    folder = root / "tiny"
    summaries, series = batch_names(folder)
    assert summaries == series and len(summaries) == 2  # the third batch's time series did not fit
    store = StudyStore(folder)
    stored = store.stored_ids()
    assert len(stored) == 4
    for rid in stored:  # (no index: it did not fit either; a run's summary says where its samples are)
        row = store.run_row(rid)
        ts = samples(folder, row)
        assert len(ts) == row["timeseries_rows"] > 0 and (ts.run_id == rid).all()
    monkeypatch.undo()
    r = CliRunner().invoke(app, ["run", str(study), "--results", str(root), "-q"])
    assert r.exit_code == 0 and "computed 2, kept 4 already stored" in r.output, r.output


def test_a_forced_rerun_never_shows_a_reader_a_run_half_there(tmp_path, monkeypatch):
    # --force stores each run over its old files as it finishes: before every run of the rewrite,
    # every run the index lists opens whole (the report and srfm query read the same way)
    # (batches of one run here, so that the rewrite stores runs between the checks)
    from srfm_cli import runner
    from srfm_cli import store as store_mod

    study = load_study(tiny_study(tmp_path))
    run_study(study, tmp_path, jobs=1, progress=False)
    folder = tmp_path / "tiny"
    old = [folder / "timeseries" / name for name in batch_names(folder)[1]]
    cached = StudyStore(folder)  # a reader that read the index before the rewrite, and keeps it
    assert all(len(cached.timeseries(rid)) > 0 for rid in cached.runs().run_id)
    seen, latest = [], []
    real = runner._compute

    def checking(name, run):
        store = StudyStore(folder)  # a reader starting now
        rows = store.runs()
        seen.append(sum(len(store.timeseries(rid)) == n > 0 for rid, n in zip(rows.run_id, rows.timeseries_rows,
                                                                             strict=True)))
        # and each run's latest summary (what a rebuilt index would name) opens whole too
        latest.append(sum(len(samples(folder, store.complete_summary(rid))) > 0 for rid in rows.run_id))
        return real(name, run)

    monkeypatch.setattr(store_mod, "BATCH_RUNS", 1)
    monkeypatch.setattr(runner, "_compute", checking)
    report = run_study(study, tmp_path, jobs=1, force=True, progress=False)
    assert report.computed == 6 and seen == [6] * 6 and latest == [6] * 6
    assert len(batch_names(folder)[0]) == 6  # stored run by run
    # the reader that kept the index finds every run where the index says now (its file has gone)
    assert old and not any(p.exists() for p in old)
    fresh = StudyStore(folder)
    for rid in fresh.runs().run_id:
        pd.testing.assert_frame_equal(cached.timeseries(rid), fresh.timeseries(rid), check_exact=True)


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
    real = runner._compute
    done = []

    def interrupted(name, run):
        if len(done) == 2:
            raise KeyboardInterrupt
        done.append(run.run_id)
        return real(name, run)

    monkeypatch.setattr(runner, "_compute", interrupted)
    with pytest.raises(KeyboardInterrupt):
        run_study(study, tmp_path, jobs=1, force=True, progress=False)
    # the two redone runs were stored (the pending batch is written however the loop ends)
    assert StudyStore(tmp_path / "tiny").stored_ids() == set(done)
    monkeypatch.setattr(runner, "_compute", real)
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


def test_a_store_of_srfm_0_3_is_read_as_it_is_and_converted_by_the_next_run(tmp_path, monkeypatch):
    # srfm 0.3 stored a run in runs/<id>.json and timeseries/<id>.parquet, the index naming that
    # file: such a store reads as it is, and the next `srfm run` moves its runs into batches
    # without computing any again, every sample to the bit
    study = load_study(tiny_study(tmp_path))
    run_study(study, tmp_path, jobs=1, progress=False)
    folder = tmp_path / "tiny"
    runs_before, ts_before = stored_frame(folder)
    index = pq.read_table(folder / "runs.parquet")
    for path in [*(folder / "runs").iterdir(), *(folder / "timeseries").iterdir()]:
        path.unlink()
    ids = index.column("run_id").to_pylist()
    # (a run id that starts with "b", as a batch name does: its file of srfm 0.3 is no batch)
    assert any(rid.startswith("b") for rid in ids), ids
    for row in index.to_pylist():  # the layout of srfm 0.3, rewritten from this one
        rid = row["run_id"]
        table = pa.Table.from_pandas(ts_before[rid], preserve_index=False)
        pq.write_table(table, folder / "timeseries" / f"{rid}.parquet", compression="zstd", use_dictionary=["run_id"])
        summary = {k: v for k, v in row.items() if k not in (*WHERE, "in_study")}
        (folder / "runs" / f"{rid}.json").write_text(json.dumps({**summary, "timeseries": f"timeseries/{rid}.parquet"}))
    old = index.drop_columns(list(LOCATION))
    old = old.set_column(old.column_names.index("timeseries"), "timeseries",
                         pa.array([f"timeseries/{rid}.parquet" for rid in ids]))
    pq.write_table(old, folder / "runs.parquet")
    assert len(list((folder / "runs").glob("*.json"))) == 6
    store = StudyStore(folder)
    for rid in ids:  # read as it is
        pd.testing.assert_frame_equal(store.timeseries(rid), ts_before[rid], check_exact=True)
        assert store.run_row(rid)["timeseries"] == f"timeseries/{rid}.parquet"
    # a reader during the conversion: every run whole when the per-run files are gone (the index
    # names the batches by then)
    seen = []
    real_unlink = Path.unlink

    def watching_unlink(self, *args, **kwargs):
        if self.suffix == ".json" and self.parent.name == "runs":
            reader = StudyStore(folder)
            seen.append(all(len(reader.timeseries(rid)) == len(ts_before[rid]) for rid in ids))
        return real_unlink(self, *args, **kwargs)

    monkeypatch.setattr(Path, "unlink", watching_unlink)
    report = run_study(study, tmp_path, jobs=1, progress=False)
    monkeypatch.setattr(Path, "unlink", real_unlink)
    assert len(seen) == 6 and all(seen), seen
    assert report.computed == 0 and report.skipped == 6 and report.statuses == {"ok": 6}
    summaries, series = batch_names(folder)  # no file per run left: one batch of the six
    assert summaries == series and len(summaries) == 1 and summaries[0].startswith("b"), (summaries, series)
    runs_after, ts_after = stored_frame(folder)
    pd.testing.assert_frame_equal(runs_after, runs_before)  # the summaries as they were
    assert ts_after.keys() == ts_before.keys()
    for rid, frame in ts_before.items():
        pd.testing.assert_frame_equal(ts_after[rid], frame, check_exact=True)
        assert (samples(folder, StudyStore(folder).run_row(rid)).to_numpy() == frame.to_numpy()).all()


def test_a_writer_killed_between_a_batch_s_two_files_loses_only_that_batch(tmp_path, monkeypatch):
    # batches of two runs; the process dies (os._exit: no cleanup at all, as a kill) after the
    # second batch's time series is in place, before its summaries: that series file is named by
    # no summary, its runs are not stored; the next run removes it and computes exactly the runs
    # not stored, and the store reads complete
    from srfm_cli import runner

    kill = textwrap.dedent("""
        import os, sys
        import srfm_cli.cli
        from srfm_cli import store
        store.BATCH_RUNS = 2
        real, summaries = store._atomic_write_table, []

        def killed(path, table, *args, **kw):
            if path.parent.name == "runs":
                summaries.append(path)
                if len(summaries) == 2:
                    os._exit(9)
            return real(path, table, *args, **kw)

        store._atomic_write_table = killed
        srfm_cli.cli.app(prog_name="srfm", args=sys.argv[1:])
    """)
    path = tiny_study(tmp_path)
    root = tmp_path / "results"
    r = subprocess.run([sys.executable, "-c", kill, "run", str(path), "--results", str(root), "-q", "-j", "1"],
                       capture_output=True, text=True)
    assert r.returncode == 9, r.stderr
    folder = root / "tiny"
    summaries, series = batch_names(folder)
    assert len(summaries) == 1 and len(series) == 2 and series[0] == summaries[0], (summaries, series)
    orphan = folder / "timeseries" / series[1]
    lost = set(pq.read_table(orphan, columns=["run_id"]).column("run_id").to_pylist())
    kept = StudyStore(folder).stored_ids()
    assert len(kept) == len(lost) == 2 and not kept & lost
    study = load_study(path)
    computed = []
    real = runner._compute

    def counted(name, run):
        computed.append(run.run_id)
        return real(name, run)

    monkeypatch.setattr(runner, "_compute", counted)
    report = run_study(study, root, jobs=1, progress=False)
    assert report.skipped == 2 and report.computed == 4 and report.statuses == {"ok": 6}
    assert sorted(computed) == sorted({r.run_id for r in study.runs} - kept) and lost <= set(computed)
    assert not orphan.exists()
    summaries, series = batch_names(folder)
    assert summaries == series and len(summaries) == 2  # every time-series batch named by its summaries
    store = StudyStore(folder)
    index = store.runs()
    assert sorted(index.run_id) == sorted(r.run_id for r in study.runs)
    for rid, n in zip(index.run_id, index.timeseries_rows, strict=True):
        assert len(store.timeseries(rid)) == n > 0


def test_a_study_of_many_short_runs_is_a_few_files(tmp_path):
    # runs are stored in batches of 100 (BATCH_RUNS): 160 short runs of the same columns are two
    # batches (100 and 60 runs), each a summary file and a time-series file: 4 files, not 320
    # (at most one per 50 runs but for a last batch of 50 runs or fewer); and fewer bytes than
    # the raw samples, where a file per run spent more on its metadata than on its samples
    import io

    from srfm_cli.store import BATCH_RUNS

    extra = "\n[sweep]\n'impact.mass' = [1.0, 1.2, 1.4, 1.6, 1.8, 2.0, 2.2, 2.4, 2.6, 2.8]\n"
    path = tiny_study(tmp_path, extra)
    path.write_text(path.read_text().replace("t_end = 2.0\nmove = [0.0, 2.0]",
                                             "t_end = 0.5\nmove = [0.0, 0.5]\nrecord_dt = 0.05")
                    .replace("t = 1.0\nduration = 0.1", "t = 0.25\nduration = 0.05")
                    .replace("delta = [-0.1, 0.0, 0.1]", "delta = [-0.1, -0.07, -0.04, -0.01, 0.02, 0.05, 0.08, 0.1]"))
    study = load_study(path)
    n = len(study.runs)
    assert n == 160
    report = run_study(study, tmp_path, jobs=2, progress=False)
    assert report.statuses == {"ok": n}
    folder = tmp_path / "tiny"
    summaries, series = batch_names(folder)
    assert summaries == series
    files = [*(folder / "runs").iterdir(), *(folder / "timeseries").iterdir()]
    assert BATCH_RUNS == 100 and len(files) == 2 * math.ceil(n / BATCH_RUNS) == 4 <= math.ceil(n / 50)
    assert [pq.read_metadata(folder / "runs" / name).num_rows for name in summaries] == [100, 60]  # in write order
    index = pd.read_parquet(folder / "runs.parquet")
    assert (index.timeseries_rows == 11).all()  # 0.5 s every 0.05 s
    ts_bytes = sum((folder / "timeseries" / name).stat().st_size for name in series)
    columns = len(StudyStore(folder).timeseries(index.run_id[0]).columns) - 1  # the float columns
    raw = n * 11 * columns * 8
    assert ts_bytes < raw, (ts_bytes, raw)
    # (for contrast: one run in a file of its own, as srfm 0.3 stored it, is more than its samples)
    one = io.BytesIO()
    pq.write_table(pa.Table.from_pandas(StudyStore(folder).timeseries(index.run_id[0]), preserve_index=False), one,
                   compression="zstd", use_dictionary=["run_id"])
    assert len(one.getvalue()) > 11 * columns * 8


def test_the_thread_backend_keeps_a_window_of_runs_in_flight(monkeypatch):
    # 200 runs on 2 threads: at most 4 a thread are submitted ahead of what has come back (a
    # wait over every submitted run takes every future's lock at each finished run: O(runs^2)
    # of the study's thread holding the GIL), and every run comes back exactly once
    from concurrent.futures import ThreadPoolExecutor

    from srfm_cli import runner

    submitted = []

    class Counting(ThreadPoolExecutor):
        def submit(self, fn, *args):
            submitted.append(args[0])
            return super().submit(fn, *args)

    monkeypatch.setattr(runner, "ThreadPoolExecutor", Counting)
    todo = [f"r{i}" for i in range(200)]
    back, ahead = [], 0
    for out in runner._thread_pool(lambda run: (time.sleep(0.0005), run)[1], todo, 2):
        back += out
        ahead = max(ahead, len(submitted) - len(back))
    assert sorted(back) == sorted(todo) and len(back) == 200
    assert ahead <= 8, ahead
    assert submitted == todo  # submitted in the study's order


def test_a_batch_s_row_groups_are_written_as_they_fill(tmp_path, monkeypatch):
    # a batch writes each row group of its time series as soon as the group is full (to a
    # temporary file, renamed into place when the batch is complete), so that the study's last
    # batch does not compress every run's samples after the last run, and holds only the open
    # group in memory; the runs lie where their summaries say, each whole in one group
    from srfm_cli import store as store_mod

    monkeypatch.setattr(store_mod, "GROUP_SAMPLES", 10)
    folder = tmp_path / "study"
    store = StudyStore(folder)
    store.prepare("", b"{\"runs\": []}")
    columns = ("t", "x")
    blocks = {f"r{i}": np.asfortranarray(np.column_stack([np.arange(6.0) + 10 * i, np.full(6, i + 0.5)]))
              for i in range(5)}
    with store.batches() as writer:
        for i, (rid, block) in enumerate(blocks.items()):
            writer.add(rid, {"status": "ok"}, columns, block)
            (batch,) = writer.pending.values()
            open_files = list((folder / "timeseries").glob("*.tmp"))
            # runs 0-1 make the first group (12 samples >= 10), 2-3 the second; run 4 stays open
            assert len(open_files) == (0 if i == 0 else 1)
            assert len(batch.entries) - batch._open == (i + 1) % 2 and [e[2] is not None for e in batch.entries] == \
                [j < i + 1 - (i + 1) % 2 for j in range(i + 1)]
        assert not list((folder / "timeseries").glob("*.parquet"))  # nothing in place before the batch is done
    assert not list(folder.rglob("*.tmp"))
    (name,) = [p.name for p in (folder / "timeseries").iterdir()]
    meta = pq.read_metadata(folder / "timeseries" / name)
    assert meta.num_row_groups == 3 and [meta.row_group(g).num_rows for g in range(3)] == [12, 12, 6]
    assert meta.row_group(0).column(1).compression == "ZSTD"
    for row in pq.read_table(folder / "runs" / name).to_pylist():
        got = samples(folder, row)
        assert (got.run_id == row["run_id"]).all()
        assert np.array_equal(got[list(columns)].to_numpy(), blocks[row["run_id"]])


def test_the_index_rebuilt_from_the_writer_s_batches_is_the_index_read_from_disk(tmp_path, monkeypatch):
    # after the last run the index is rebuilt from the summary batches the writer holds (not read
    # back: 0.1 s at 600 short runs); it must be the index a later process builds from the same
    # files, for every kind of column (null in one batch, ints, text, a run stored twice, a batch
    # of an earlier writer). The writer keeps no more than KEPT_SUMMARIES batches, and none with
    # a list (Arrow's JSON reader names a list's items otherwise than a Parquet file gives them
    # back): those are read back, and only those
    from srfm_cli import store as store_mod

    monkeypatch.setattr(store_mod, "BATCH_RUNS", 2)
    monkeypatch.setattr(store_mod, "KEPT_SUMMARIES", 3)
    folder = tmp_path / "study"
    store = StudyStore(folder)
    store.prepare("", json.dumps({"runs": [{"run_id": f"r{i}"} for i in range(9)]}).encode())
    block = np.asfortranarray(np.column_stack([np.arange(4.0), np.full(4, 0.5)]))
    with store.batches() as first:
        first.add("r0", {"status": "ok", "x": 1.0, "label": "old"}, ("t", "x"), block)
    rows = [{"status": "ok", "x": 0.5 * i, "n": i, "label": None if i < 2 else f"l{i}", "w": None}
            for i in range(7)]
    rows[3]["status"] = "diverged"
    rows += [{"status": "ok", "x": 1.0, "n": 7, "sweep": [1.0, 2.0]}, {"status": "ok", "x": 2.0, "n": 8, "sweep": [3.0]}]
    with store.batches() as writer:  # the lists' batch first: r7 and r8, then r0 ... r6
        for i in [7, 8, *range(7)]:
            writer.add(f"r{i}", rows[i], ("t", "x"), block + i)
    batches = sorted(p.name for p in (folder / "runs").iterdir())
    # the earlier writer's batch, then 5 written: the lists' not kept, 3 kept, the last beyond the limit
    assert len(batches) == 6 and sorted(writer.written) == batches[2:5]
    shutil.copytree(folder, tmp_path / "copy")  # (the same files, not the index rebuilt from memory)
    opened = []
    real = store_mod.pq.ParquetFile
    monkeypatch.setattr(store_mod.pq, "ParquetFile", lambda path, *a, **k: opened.append(Path(path)) or real(path, *a, **k))
    from_memory = store.rebuild_index(writer.written)
    assert sorted(p.name for p in opened if p.parent.name == "runs") == [*batches[:2], batches[5]]
    monkeypatch.setattr(store_mod.pq, "ParquetFile", real)
    from_disk = StudyStore(tmp_path / "copy").rebuild_index()
    assert from_memory.equals(from_disk, check_metadata=True) and from_memory.schema == from_disk.schema
    assert from_memory.column("run_id").to_pylist() == [f"r{i}" for i in range(9)]
    assert from_memory.column("label").to_pylist() == [None, None, "l2", "l3", "l4", "l5", "l6", None, None]
    assert from_memory.column("sweep").to_pylist()[-2:] == [[1.0, 2.0], [3.0]]
    assert pq.read_table(folder / "runs.parquet").equals(pq.read_table(tmp_path / "copy" / "runs.parquet"))
    assert sorted(p.name for p in folder.rglob("*")) == sorted(p.name for p in (tmp_path / "copy").rglob("*"))


def test_a_module_imported_meanwhile_is_imported_on_a_thread_of_its_own(tmp_path, monkeypatch):
    # `srfm run` imports pyarrow.compute (~60 ms) while the runs compute, for the index's rebuild
    # after the last run: the import happens on a thread, and a study with runs to compute asks
    # for it (one with every run stored does not), once its first run is in (before, the import
    # held the GIL beside the first runs' loads of the compiled code: ~80 ms later first runs)
    import threading

    from srfm_cli import runner

    (tmp_path / "srfm_probe_module.py").write_text("import threading\nTHREAD = threading.current_thread().name\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delitem(sys.modules, "srfm_probe_module", raising=False)  # (imported here, every time)
    runner._import_meanwhile("srfm_probe_module")
    for t in [t for t in threading.enumerate() if t.name == "srfm-import"]:
        t.join(10)
    assert sys.modules["srfm_probe_module"].THREAD == "srfm-import"
    asked, done = [], []
    monkeypatch.setattr(runner, "_import_meanwhile", lambda name: asked.append((name, len(done))))
    compute = runner._compute
    monkeypatch.setattr(runner, "_compute", lambda *a: (compute(*a), done.append(1))[0])  # (counted once finished)
    study = load_study(tiny_study(tmp_path))
    run_study(study, tmp_path / "r", jobs=2, progress=False)
    run_study(study, tmp_path / "r", jobs=1, progress=False)
    assert len(asked) == 1 and asked[0][0] == "pyarrow.compute" and asked[0][1] >= 1, asked
    # with the runs in worker processes (loky) it is asked once, before any result is in
    monkeypatch.setattr(runner, "_execute", lambda *a: (asked.append(("results", 0)), iter([["ok"]] * 6))[1])
    run_study(study, tmp_path / "r", jobs=2, backend="loky", force=True, progress=False)
    assert [name for name, _ in asked[1:]] == ["pyarrow.compute", "results"], asked


def test_a_run_leaves_srfm_s_bytecode_where_python_writes_none(tmp_path, monkeypatch):
    # under PYTHONDONTWRITEBYTECODE (or -B) an editable install would compile srfm's modules
    # again in every process (0.2-0.3 s of each start): `srfm run`'s set-up (_ensure_compiled)
    # writes their bytecode, by timestamp (also under SOURCE_DATE_EPOCH, where compileall would
    # write checked hashes, stale at every check), stale files only; on a copy of the sources
    import importlib.util
    import shutil

    from srfm_cli import cli

    package = tmp_path / "srfm_cli"
    shutil.copytree(Path(cli.__file__).parent, package, ignore=shutil.ignore_patterns("__pycache__"))
    sources = sorted(package.rglob("*.py"))
    calls = []
    real = cli._byte_compile
    monkeypatch.setattr(cli, "_byte_compile", lambda: calls.append(1) or real(package))
    monkeypatch.setattr(sys, "dont_write_bytecode", True)
    monkeypatch.setenv("SOURCE_DATE_EPOCH", "1")
    cli._ensure_compiled()
    assert calls == [1]
    for source in sources:
        data = Path(importlib.util.cache_from_source(str(source))).read_bytes()
        assert int.from_bytes(data[4:8], "little") == 0, source  # flags: timestamp-based
        assert int.from_bytes(data[8:12], "little") == int(source.stat().st_mtime) & 0xFFFFFFFF, source
    written = {s: Path(importlib.util.cache_from_source(str(s))).stat().st_mtime_ns for s in sources}
    cli._ensure_compiled()
    assert {s: Path(importlib.util.cache_from_source(str(s))).stat().st_mtime_ns for s in sources} == written
    monkeypatch.setattr(sys, "dont_write_bytecode", False)  # Python writes its own: nothing to do here
    shutil.rmtree(package / "__pycache__")
    cli._ensure_compiled()
    assert not (package / "__pycache__").exists()


def test_an_interrupt_while_a_group_is_written_keeps_the_batch_whole(tmp_path, monkeypatch):
    # Ctrl-C lands as a run's add writes a row group (with --jobs 1, loky and Dask the runs are
    # added on the main thread): whether that group reached the file is not known, so the batch
    # stays pending and is written again whole by the writer's last flush: every run added is
    # stored, each sample once, where its summary says
    from srfm_cli import store as store_mod

    monkeypatch.setattr(store_mod, "GROUP_SAMPLES", 1000)
    real = store_mod.pq.ParquetWriter
    calls = []

    class Interrupted(real):
        def write_table(self, *args, **kw):
            out = super().write_table(*args, **kw)
            calls.append(1)
            if len(calls) == 2:
                raise KeyboardInterrupt  # as SIGINT arriving while pyarrow wrote (GIL released)
            return out

    monkeypatch.setattr(store_mod.pq, "ParquetWriter", Interrupted)
    folder = tmp_path / "study"
    store = StudyStore(folder)
    store.prepare("", b"{\"runs\": []}")
    blocks = {f"r{i}": np.asfortranarray(np.column_stack([np.arange(600.0) + 1000 * i, np.full(600, float(i))]))
              for i in range(6)}
    added = []
    with pytest.raises(KeyboardInterrupt), store.batches() as writer:
        for rid, block in blocks.items():
            writer.add(rid, {"status": "ok"}, ("t", "x"), block)
            added.append(rid)
    assert added == ["r0", "r1", "r2"]  # the fourth add wrote the second group and was interrupted
    store.rebuild_index()
    assert store.stored_ids() == {"r0", "r1", "r2", "r3"}
    (series,) = (folder / "timeseries").iterdir()
    meta = pq.read_metadata(series)
    assert meta.num_rows == 4 * 600 and meta.num_row_groups == 2  # no group twice; the groups as without the interrupt
    for row in pq.read_table(folder / "runs").to_pylist():
        assert np.array_equal(samples(folder, row)[["t", "x"]].to_numpy(), blocks[row["run_id"]])
    assert not list(folder.rglob("*.tmp"))


def test_a_disk_that_fills_as_a_row_group_is_written_is_one_line_and_a_rerun_completes(tmp_path, monkeypatch):
    # groups of one run (each add writes its run's group): the disk fills at the fourth group,
    # in the middle of the second batch; one line, exit 2, no temporary or torn file, and a
    # rerun after space is freed completes the study
    import errno

    from srfm_cli import store as store_mod
    from srfm_cli.simulate import ensure_compiled

    ensure_compiled()
    real = store_mod.pq.ParquetWriter
    writes = []

    class FillingWriter(real):
        def write_table(self, *args, **kw):
            writes.append(1)
            if len(writes) > 3:
                raise OSError(errno.ENOSPC, "No space left on device")
            return super().write_table(*args, **kw)

    monkeypatch.setattr(store_mod.pq, "ParquetWriter", FillingWriter)
    study, root = run_until_the_disk_is_full(tmp_path, monkeypatch, GROUP_SAMPLES=1)
    folder = root / "tiny"
    assert len(StudyStore(folder).stored_ids()) == 2  # the first batch
    monkeypatch.undo()
    r = CliRunner().invoke(app, ["run", str(study), "--results", str(root), "-q"])
    assert r.exit_code == 0 and "computed 4, kept 2 already stored" in r.output, r.output


def test_a_batch_whose_group_fails_unexpectedly_is_dropped_alone(tmp_path, monkeypatch):
    # an error other than an interrupt in a group's write (here MemoryError) drops that batch
    # (its runs are computed again by the next run), and the other pending batches are stored
    from srfm_cli import store as store_mod

    monkeypatch.setattr(store_mod, "GROUP_SAMPLES", 10)
    real = store_mod.pq.ParquetWriter

    class Failing(real):
        def write_table(self, table, *args, **kw):
            if table.column("run_id")[0].as_py() == "b0":
                raise MemoryError
            return super().write_table(table, *args, **kw)

    monkeypatch.setattr(store_mod.pq, "ParquetWriter", Failing)
    folder = tmp_path / "study"
    store = StudyStore(folder)
    store.prepare("", b"{\"runs\": []}")
    block = np.asfortranarray(np.ones((6, 1)))
    with pytest.raises(MemoryError), store.batches() as writer:
        writer.add("b0", {"status": "ok"}, ("x",), block)
        writer.add("a0", {"status": "ok"}, ("y",), block)  # another set of columns: another batch
        writer.add("b1", {"status": "ok"}, ("x",), block)  # b's group of 12 samples fails
    store.rebuild_index()
    assert store.stored_ids() == {"a0"}
    assert not list(folder.rglob("*.tmp"))
