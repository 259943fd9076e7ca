"""srfm query: every study of a results root as one DuckDB database (views runs, timeseries)."""

import io

import pandas as pd
import pyarrow.parquet as pq
from typer.testing import CliRunner

from srfm_cli.cli import app

from .test_runner import tiny_study

cli = CliRunner()


def _csv(args):
    r = cli.invoke(app, ["query", *args, "--csv"])
    assert r.exit_code == 0, r.output
    return pd.read_csv(io.StringIO(r.stdout))


def test_a_query_spans_the_studies_of_the_root_and_leaves_out_earlier_versions(tmp_path):
    root = tmp_path / "results"
    for name in ("tiny", "other"):
        r = cli.invoke(app, ["run", str(tiny_study(tmp_path, name=name)), "--results", str(root), "-q"])
        assert r.exit_code == 0, r.output
    # an earlier version of "other": its first delta dropped, so two of its six runs leave the study
    text = (tmp_path / "other.toml").read_text().replace("delta = [-0.1, 0.0, 0.1]", "delta = [0.0, 0.1]")
    (tmp_path / "other.toml").write_text(text)
    assert cli.invoke(app, ["run", str(tmp_path / "other.toml"), "--results", str(root), "-q"]).exit_code == 0
    base = ["--results", str(root)]
    counts = _csv(["SELECT study, count(*) AS n FROM runs GROUP BY 1 ORDER BY 1", *base])
    assert counts.to_dict("list") == {"study": ["other", "tiny"], "n": [4, 6]}
    every = _csv(["SELECT study, count(*) AS n FROM runs GROUP BY 1 ORDER BY 1", *base, "--all"])
    assert every.to_dict("list") == {"study": ["other", "tiny"], "n": [6, 6]}
    # the samples: as many rows per run as its study's batch file holds of it, tagged with the study
    ts = _csv(["SELECT study, run_id, count(*) AS n FROM timeseries GROUP BY 1, 2 ORDER BY 1, 2", *base])
    assert len(ts) == 10 and set(ts.study) == {"other", "tiny"}
    for row in ts.itertuples():
        index = pd.read_parquet(root / row.study / "runs.parquet").set_index("run_id")
        ids = pq.read_table(root / row.study / index.loc[row.run_id, "timeseries"], columns=["run_id"]).column("run_id")
        assert row.n == ids.to_pylist().count(row.run_id) == index.loc[row.run_id, "timeseries_rows"] > 0
    # a join of the two views, as the README's example does
    peak = _csv(["SELECT r.controller, max(abs(t.u1_tip)) AS peak FROM runs r JOIN timeseries t "
                 "USING (study, run_id) GROUP BY 1 ORDER BY 1", *base])
    assert list(peak.controller) == ["nmpc", "smc"] and (peak.peak > 0).all()


def test_a_bad_query_or_an_empty_root_is_one_line(tmp_path):
    r = cli.invoke(app, ["query", "SELECT 1", "--results", str(tmp_path / "none")])
    assert r.exit_code == 2 and r.stderr.count("\n") == 1 and "no studies" in r.stderr, r.output
    root = tmp_path / "results"
    assert cli.invoke(app, ["run", str(tiny_study(tmp_path)), "--results", str(root), "-q"]).exit_code == 0
    r = cli.invoke(app, ["query", "SELECT nonsense FROM runs", "--results", str(root)])
    assert r.exit_code == 2 and r.stderr.count("\n") == 1 and "query:" in r.stderr and "nonsense" in r.stderr, r.output


def test_a_run_computed_by_another_study_of_the_root_is_reused_not_recomputed(tmp_path):
    # the same run id is the same configuration: "other" (the tiny study under another name, so
    # that its runs' ids differ only where the controller tables do) takes the runs it shares
    # with "tiny" from tiny's store, and computes only its own
    from srfm_cli.store import StudyStore
    from srfm_cli.study import load_study

    root = tmp_path / "results"
    r = cli.invoke(app, ["run", str(tiny_study(tmp_path)), "--results", str(root), "-q"])
    assert r.exit_code == 0, r.output
    # the same runs plus one more delta
    other = tiny_study(tmp_path, name="other")
    other.write_text(other.read_text().replace("delta = [-0.1, 0.0, 0.1]", "delta = [-0.1, 0.0, 0.1, 0.2]"))
    r = cli.invoke(app, ["run", str(other), "--results", str(root), "-q"])
    assert r.exit_code == 0, r.output
    assert "computed 2, kept 0 already stored, reused 6 from other studies" in r.output, r.output
    mine, theirs = StudyStore(root / "other"), StudyStore(root / "tiny")
    rows = mine.runs().set_index("run_id")
    assert len(rows) == 8 and set(rows.study) == {"other"} and set(rows.status) == {"ok"}
    shared = set(theirs.runs().run_id)
    assert shared <= set(rows.index) and len(shared) == 6
    for rid in shared:  # the reused runs are those runs, to the bit, and named as this study's
        assert mine.timeseries(rid).equals(theirs.timeseries(rid))
        assert rows.loc[rid, "config_json"] == theirs.runs().set_index("run_id").loc[rid, "config_json"]
    # and a run that only "other" has was computed here
    assert {r.run_id for r in load_study(other).runs} - shared == set(rows.index) - shared
    # --force computes every run again, reusing none
    r = cli.invoke(app, ["run", str(other), "--results", str(root), "-q", "--force"])
    assert r.exit_code == 0 and "computed 8" in r.output and "reused" not in r.output, r.output


def test_a_run_of_another_version_or_a_defect_is_not_reused(tmp_path):
    # the run id leaves out srfm's version: a run another study stored under another version (or
    # with status error, a defect of srfm) is computed again, not copied
    import pyarrow as pa

    from srfm_cli import __version__
    from srfm_cli.store import StudyStore

    root = tmp_path / "results"
    assert cli.invoke(app, ["run", str(tiny_study(tmp_path)), "--results", str(root), "-q"]).exit_code == 0
    # two runs of tiny's summary batch (its one batch), one of another version, one of status error
    (batch,) = (root / "tiny" / "runs").glob("*.parquet")
    table = pq.read_table(batch)
    rows = table.to_pylist()
    for row, change in zip(rows[:2], ({"version": "0.0.1"}, {"status": "error"}), strict=True):
        row.update(change)
    pq.write_table(pa.Table.from_pylist(rows, schema=table.schema), batch)
    # (batches are written once: the index, which srfm reads for the runs it holds, is built
    # again from the edited batch)
    (root / "tiny" / "runs.parquet").unlink()
    StudyStore(root / "tiny").rebuild_index()
    changed = {row["run_id"] for row in rows[:2]}
    r = cli.invoke(app, ["run", str(tiny_study(tmp_path, name="other")), "--results", str(root), "-q"])
    assert r.exit_code == 0 and "computed 2, kept 0 already stored, reused 4 from other studies" in r.output, r.output
    runs = StudyStore(root / "other").runs().set_index("run_id")
    assert len(runs) == 6 and set(runs.status) == {"ok"} and set(runs.version) == {__version__}
    # the two computed are those two (the others taken as tiny stored them)
    theirs = StudyStore(root / "tiny").runs().set_index("run_id")
    assert {rid for rid in runs.index if runs.loc[rid, "wall_s"] != theirs.loc[rid, "wall_s"]} == changed


def test_a_run_stored_again_is_its_later_batch_s_in_the_timeseries_view(tmp_path):
    # a run stored twice (srfm run --force) is the one of its later batch; the earlier batch stays
    # on disk while another of its runs is current, so the view must take a run's samples from
    # the file its index row names, not from every file that holds its id
    import numpy as np

    from srfm_cli.query import query
    from srfm_cli.store import StudyStore

    root = tmp_path / "results"
    store = StudyStore(root / "s")
    store.prepare("x", {"runs": [{"run_id": "a"}, {"run_id": "b"}]})
    cols = ("t", "x")
    with store.batches() as writer:  # one batch of two runs
        writer.add("a", {"study": "s", "status": "ok", "e": 1.0}, cols, np.array([[0.0, 1.0], [1.0, 2.0]]))
        writer.add("b", {"study": "s", "status": "ok", "e": 5.0}, cols, np.array([[0.0, 5.0], [1.0, 6.0], [2.0, 7.0]]))
    store.write_run("a", {"study": "s", "status": "ok", "e": 2.0}, cols,
                    np.array([[0.0, 10.0], [1.0, 20.0], [2.0, 30.0]]))
    store.rebuild_index()
    files = sorted((store.folder / "timeseries").glob("*.parquet"))
    assert len(files) == 2  # the first batch stays: b is current there (and a's first samples with it)
    assert pq.read_table(files[0], columns=["run_id"]).column("run_id").to_pylist().count("a") == 2
    for view in ("timeseries", "timeseries_all"):
        got = query(root, f"SELECT run_id, study, t, x FROM {view} ORDER BY run_id, t")
        assert got.to_dict("list") == {"run_id": ["a"] * 3 + ["b"] * 3, "study": ["s"] * 6,
                                       "t": [0.0, 1.0, 2.0] * 2, "x": [10.0, 20.0, 30.0, 5.0, 6.0, 7.0]}, view
    runs = query(root, "SELECT run_id, e FROM runs ORDER BY run_id")
    assert runs.to_dict("list") == {"run_id": ["a", "b"], "e": [2.0, 5.0]}
    assert StudyStore(store.folder).timeseries("a").x.tolist() == [10.0, 20.0, 30.0]
