"""srfm report from a small store: files, numbers recomputed from Parquet, failures, bad stores."""

import numpy as np
import pandas as pd
import pytest
from PIL import Image
from typer.testing import CliRunner

from srfm_cli.cli import app
from srfm_cli.runner import run_study
from srfm_cli.study import load_study

from .test_runner import tiny_study


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("report")
    # a divergence bound below the initial joint angle (theta1 = 0.36 rad): half the runs diverge
    extra = "\n[sweep]\n'scenario.divergence_bound' = [1000.0, 0.3]\n"
    study = load_study(tiny_study(tmp, extra))
    run_study(study, tmp / "results", jobs=1, progress=False)
    result = CliRunner().invoke(app, ["report", "--results", str(tmp / "results"), "-q"])
    assert result.exit_code == 0, result.output
    return tmp / "results" / "tiny"


FIGURES = ["fig02_end_effector_path", "fig03_base_errors", "fig04a_end_effector_errors", "fig04b_tip_deflections",
           "fig05_inputs", "fig06_box_e_theta0", "fig07_box_e_xb", "fig08_box_e_yb", "fig09_box_e_xe",
           "fig10_box_e_ye", "fig11_box_u1_tip", "fig12_box_u2_tip", "fig13_median_vs_delta"]
TABLES = ["summary", "inputs", "comparison", "paper", "failed_runs"]


def test_every_promised_file_exists(store):
    rep = store / "report"
    assert (rep / "report.md").stat().st_size > 1000 and (rep / "index.html").stat().st_size > 1000
    for f in FIGURES:
        for ext in ("png", "svg"):
            assert (rep / "figures" / f"{f}.{ext}").stat().st_size > 5000, f
    for t in TABLES:
        for ext in ("md", "csv", "tex"):
            assert (rep / "tables" / f"{t}.{ext}").exists(), t
    md = (rep / "report.md").read_text()
    assert all(f"figures/{f}.png" in md for f in FIGURES)
    html = (rep / "index.html").read_text()
    assert all(f'src="figures/{f}.png"' in html for f in FIGURES)


def test_figures_are_images_of_the_expected_size(store):
    # 130 dpi: Fig. 3 is 8 x 6.9 in, the boxplots 4.6 in per controller panel x 3.6 in
    with Image.open(store / "report" / "figures" / "fig03_base_errors.png") as im:
        assert im.size == (1040, 897)
        assert np.asarray(im.convert("L")).std() > 10  # not a blank canvas
    with Image.open(store / "report" / "figures" / "fig07_box_e_xb.png") as im:
        assert im.size == (round(2 * 4.6 * 130), round(3.6 * 130))


def test_summary_table_matches_numbers_recomputed_from_parquet(store):
    summary = pd.read_csv(store / "report" / "tables" / "summary.csv")
    runs = pd.read_parquet(store / "runs.parquet")
    ok = runs[runs.status == "ok"]
    assert set(summary.controller) == {"nmpc", "smc"}
    for _, r in ok.iterrows():
        ts = pd.read_parquet(store / "timeseries" / f"{r.run_id}.parquet")
        after = ts[ts.t >= 1.1 - 1e-9]  # impact at 1.0 s, blackout 0.1 s
        for ch, scale in (("e_xb", 1.0), ("e_theta0", 180 / np.pi), ("u2_tip", 1e3)):
            x = np.abs(after[ch].to_numpy()) * scale
            row = summary[(summary.controller == r.controller) & np.isclose(summary.delta, r.delta)
                          & (summary.channel == ch)]
            row = row[row["scenario.divergence_bound"] == 1000.0]
            assert len(row) == 1
            row = row.iloc[0]
            np.testing.assert_allclose(
                [row["median"], row["q1"], row["q3"], row["max"], row["rms"]],
                [np.median(x), np.quantile(x, 0.25), np.quantile(x, 0.75), x.max(), np.sqrt(np.mean(x**2))],
                rtol=1e-9)
        # the run index's metric agrees too (same window)
        np.testing.assert_allclose(r.e_xb_median, np.median(np.abs(after.e_xb)), rtol=1e-12)


def test_paired_comparison_is_the_ratio_of_medians(store):
    # recomputed from the time series: per run the median |e_xe| after the blackout, then the
    # median over each controller's ok runs, SMC over NMPC
    comp = pd.read_csv(store / "report" / "tables" / "comparison.csv")
    runs = pd.read_parquet(store / "runs.parquet")
    per_run = {}
    for _, r in runs[runs.status == "ok"].iterrows():
        ts = pd.read_parquet(store / "timeseries" / f"{r.run_id}.parquet", columns=["t", "e_xe"])
        per_run.setdefault(r.controller, []).append(np.median(np.abs(ts.e_xe[ts.t >= 1.1 - 1e-9])))
    row = comp[comp.channel == "e_xe"].iloc[0]
    assert row["nmpc"] == "nmpc" and row["smc"] == "smc" and row["pairs"] == 3
    np.testing.assert_allclose(row["ratio smc/nmpc"], np.median(per_run["smc"]) / np.median(per_run["nmpc"]),
                               rtol=1e-9)
    assert row["ci low"] <= row["ratio smc/nmpc"] <= row["ci high"]


def test_failed_runs_are_listed(store):
    failed = pd.read_csv(store / "report" / "tables" / "failed_runs.csv")
    assert len(failed) == 6 and (failed.status == "diverged").all()
    assert failed.error.str.contains("divergence").all()
    md = (store / "report" / "report.md").read_text()
    assert "## Failed or diverged runs" in md and md.count("divergence") >= 6


def test_study_without_successful_run_gives_a_message(tmp_path):
    text = tiny_study(tmp_path).read_text().replace("[scenario]", "[scenario]\ndivergence_bound = 0.3")
    (tmp_path / "bad.toml").write_text(text)
    run_study(load_study(tmp_path / "bad.toml"), tmp_path / "r", jobs=1, progress=False)
    result = CliRunner().invoke(app, ["report", str(tmp_path / "r" / "tiny"), "-q"])
    assert result.exit_code == 1
    assert "no run finished ok (6 failed or diverged)" in result.stderr
    assert "Traceback" not in result.output
    assert (tmp_path / "r" / "tiny" / "report" / "report.md").exists()


def test_missing_or_corrupt_store_exits_2(tmp_path):
    cli = CliRunner()
    result = cli.invoke(app, ["report", str(tmp_path / "nowhere")])
    assert result.exit_code == 2 and "not a study folder" in result.stderr
    result = cli.invoke(app, ["report", "--results", str(tmp_path / "empty")])
    assert result.exit_code == 2 and "no studies in" in result.stderr
    bad = tmp_path / "corrupt"
    bad.mkdir()
    (bad / "runs.parquet").write_bytes(b"not parquet at all")
    result = cli.invoke(app, ["report", str(bad)])
    assert result.exit_code == 2 and "unreadable run index" in result.stderr


def test_runs_of_an_earlier_study_version_are_kept_but_not_reported(tmp_path):
    # editing the study file (or a changed default) gives new run ids; the old runs stay on
    # disk, flagged, and the report and `srfm list` count the current study's runs only
    root = tmp_path / "r"
    first = tiny_study(tmp_path)
    run_study(load_study(first), root, jobs=1, progress=False)
    second = tmp_path / "tiny2.toml"
    second.write_text(first.read_text().replace("delta = [-0.1, 0.0, 0.1]", "delta = [0.0, 0.05]"))
    run_study(load_study(second), root, jobs=1, progress=False)
    runs = pd.read_parquet(root / "tiny" / "runs.parquet")
    assert len(runs) == 6 + 2 * 2 - 2  # delta = 0.0 is the same run in both versions
    assert runs["in_study"].sum() == 4
    result = CliRunner().invoke(app, ["report", str(root / "tiny"), "-q"])
    assert result.exit_code == 0, result.output
    summary = pd.read_csv(root / "tiny" / "report" / "tables" / "summary.csv")
    assert sorted(set(np.round(summary.delta, 6))) == [0.0, 0.05]
    listing = CliRunner().invoke(app, ["list", "--results", str(root)])
    assert "4 ok" in listing.output and "4 of an earlier version" in listing.output
