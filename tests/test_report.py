"""srfm report from small stores: files, numbers recomputed from Parquet, sweeps and draws,
worst cases, the motion, failures, bad stores."""

import os
import re
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from PIL import Image
from typer.testing import CliRunner

from srfm_cli.cli import app
from srfm_cli.motion import Scene
from srfm_cli.report.grouping import PALETTE
from srfm_cli.runner import run_study
from srfm_cli.store import StudyStore
from srfm_cli.study import load_study

from .test_runner import samples, tiny_study


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("report")
    # a divergence bound below the initial joint angle (theta1 = 0.36 rad): half the runs diverge
    extra = "\n[sweep]\n'scenario.divergence_bound' = [1000.0, 0.3]\n"
    study = load_study(tiny_study(tmp, extra))
    run_study(study, tmp / "results", jobs=1, progress=False)
    result = CliRunner().invoke(app, ["report", "--results", str(tmp / "results"), "-q", "--svg"])
    assert result.exit_code == 0, result.output
    return tmp / "results" / "tiny"


FIGURES = ["fig02_end_effector_path", "fig03_base_errors", "fig04a_end_effector_errors", "fig04b_tip_deflections",
           "fig05_inputs", "fig06_box_e_theta0", "fig07_box_e_xb", "fig08_box_e_yb", "fig09_box_e_xe",
           "fig10_box_e_ye", "fig11_box_u1_tip", "fig12_box_u2_tip", "fig13_median_vs_delta", "fig16_motion"]
TABLES = ["aggregate", "comparison", "paper", "worst_cases", "failed_runs"]


def test_every_promised_file_exists(store):
    rep = store / "report"
    assert (rep / "report.md").stat().st_size > 1000 and (rep / "index.html").stat().st_size > 1000
    for f in FIGURES:
        for ext in ("png", "svg"):
            assert (rep / "figures" / f"{f}.{ext}").stat().st_size > 5000, f
    for t in TABLES:
        for ext in ("md", "csv", "tex"):
            assert (rep / "tables" / f"{t}.{ext}").exists(), t
    for t in ("summary", "inputs"):  # per-run tables: CSV and Parquet only, linked
        assert (rep / "tables" / f"{t}.csv").exists() and (rep / "tables" / f"{t}.parquet").exists()
        assert not (rep / "tables" / f"{t}.md").exists()
    md = (rep / "report.md").read_text()
    assert all(f"figures/{f}.png" in md for f in FIGURES)
    assert "tables/summary.csv" in md and "tables/summary.parquet" in md
    html = (rep / "index.html").read_text()
    assert all(f'src="figures/{f}.png"' in html for f in FIGURES)
    # a table of contents, the sections in order, the failed runs first, tables as HTML tables
    heads = re.findall(r'<h2 id="(\w+)">', html)
    assert heads[0] == "failed" and heads == [h for h in ["failed", "comparison", "paper", "distributions", "sweeps",
                                                          "worst", "motion", "runs"] if h in heads]
    assert all(f'href="#{h}"' in html for h in heads) and html.count("<table") >= 5


def test_figures_are_images_with_content(store):
    for name in ("fig03_base_errors", "fig07_box_e_xb", "fig16_motion"):
        with Image.open(store / "report" / "figures" / f"{name}.png") as im:
            assert min(im.size) > 300
            assert np.asarray(im.convert("L")).std() > 10  # not a blank canvas


def test_summary_table_matches_numbers_recomputed_from_parquet(store):
    summary = pd.read_parquet(store / "report" / "tables" / "summary.parquet")
    runs = pd.read_parquet(store / "runs.parquet")
    ok = runs[runs.status == "ok"]
    assert set(summary.controller) == {"nmpc", "smc"}
    for _, r in ok.iterrows():
        ts = samples(store, r)  # (pyarrow alone, where the run index says)
        after = ts[ts.t >= 1.1 - 1e-9]  # impact at 1.0 s, blackout 0.1 s
        for ch, scale in (("e_xb", 1.0), ("e_theta0", 180 / np.pi), ("u2_tip", 1e3)):
            x = np.abs(after[ch].to_numpy()) * scale
            row = summary[(summary.run_id == r.run_id) & (summary.channel == ch)]
            assert len(row) == 1
            row = row.iloc[0]
            np.testing.assert_allclose(
                [row["median"], row["q1"], row["q3"], row["max"], row["rms"]],
                [np.median(x), np.quantile(x, 0.25), np.quantile(x, 0.75), x.max(), np.sqrt(np.mean(x**2))],
                rtol=1e-9)
        # the run index's metric agrees too (same window)
        np.testing.assert_allclose(r.e_xb_median, np.median(np.abs(after.e_xb)), rtol=1e-12)


def test_paired_comparison_is_the_per_delta_ratio_over_the_grid(store):
    # recomputed from the time series: per run the median |e_xe| after the blackout; over the
    # grid of delta, smc / nmpc per delta (runs paired by delta, in each cell), min, median, max
    comp = pd.read_csv(store / "report" / "tables" / "comparison.csv")
    runs = pd.read_parquet(store / "runs.parquet")
    per_run = {}
    for _, r in runs[(runs.status == "ok") & (runs["scenario.divergence_bound"] == 1000.0)].iterrows():
        ts = samples(store, r, columns=["t", "e_xe"])
        per_run[(r.controller, r.delta)] = np.median(np.abs(ts.e_xe[ts.t >= 1.1 - 1e-9]))
    ratios = [per_run[("smc", d)] / per_run[("nmpc", d)] for d in (-0.1, 0.0, 0.1)]
    row = comp[(comp.metric == "e_xe median") & (comp.cell == "scenario.divergence_bound = 1000")].iloc[0]
    assert row["A"] == "nmpc" and row["B"] == "smc" and row["pairs"] == 3
    np.testing.assert_allclose([row["B/A per delta: min"], row["median"], row["max"]],
                               [min(ratios), np.median(ratios), max(ratios)], rtol=1e-9)
    assert "95% low" not in comp.columns  # a grid is not a sample: no interval is claimed


def test_per_delta_ratios_on_a_constructed_grid():
    from srfm_cli.report.statistics import per_delta_ratios

    # ratios 2, 3, 1 (and a pair of zeros, which counts as equal: 1)
    assert per_delta_ratios([1.0, 2.0, 4.0, 0.0], [2.0, 6.0, 4.0, 0.0]) == (1.0, 1.5, 3.0)
    # a round-off error (pd holds the base to 5.6e-17 m at delta = 0) is not a 1e10-fold advantage:
    # values below the report's floor count as the floor, two round-offs as equal
    assert per_delta_ratios([5.6e-17, 1e-6], [2e-7, 2e-6], floor=1e-12) == (2.0, 1e5 + 1.0, 2e5)
    assert per_delta_ratios([5.6e-17], [3e-18], floor=1e-12) == (1.0, 1.0, 1.0)


def test_a_sweep_whose_runs_all_failed_draws_no_figure(tmp_path):
    from srfm_cli.report import sweep_figure

    empty = pd.DataFrame(columns=["controller", "kind", "color", "_x", "channel", "median", "q1", "q3"])
    assert sweep_figure("impact.mass", empty, [], "fig14_1_sweep_impact_mass", tmp_path) == []


def test_paired_bootstrap_recovers_a_known_ratio_of_medians():
    # log b = log 3 + log a + N(0, 0.1^2) with log a ~ N(0, 1): both medians are exp(mu), so the
    # ratio of the population medians is 3 exactly; 400 paired draws, a 95% interval
    from srfm_cli.report.statistics import paired_bootstrap_ratio

    rng = np.random.default_rng(7)
    a = np.exp(rng.normal(0.0, 1.0, 400))
    b = 3.0 * a * np.exp(rng.normal(0.0, 0.1, 400))
    est, lo, hi = paired_bootstrap_ratio(a, b, resamples=4000, seed=1)
    assert lo < 3.0 < hi and hi - lo < 0.8 and abs(est - 3.0) < 0.3, (est, lo, hi)
    # the pairing matters: b = 3 a exactly gives a ratio of 3 in every resample
    assert paired_bootstrap_ratio(a, 3.0 * a, resamples=500) == pytest.approx((3.0, 3.0, 3.0), rel=1e-12)


def test_probability_one_controller_is_better_for_known_distributions():
    # A ~ N(0, 1), B ~ N(1, 1) independent: P(A < B) = Phi(1 / sqrt 2) = 0.7602; ties count half
    from scipy.stats import norm

    from srfm_cli.report.statistics import probability_smaller

    rng = np.random.default_rng(3)
    a, b = rng.normal(0.0, 1.0, 40000), rng.normal(1.0, 1.0, 40000)
    assert probability_smaller(a, b) == pytest.approx(norm.cdf(1.0 / np.sqrt(2.0)), abs=0.01)
    assert probability_smaller([1.0, 2.0], [1.0, 2.0]) == 0.5


def test_any_controllers_are_compared_pairwise_with_effort(tmp_path):
    # a pd, an nmpc_lqr and a second nmpc_lqr variant: every pair, in report.md and the CSV, with
    # the effort of each input beside the errors; colours by controller name
    text = tiny_study(tmp_path).read_text()
    text = text[: text.index("[controllers.nmpc]")] + (
        '[controllers.pd]\nkind = "pd"\n\n[controllers.nmpc]\nkind = "nmpc_lqr"\nlqr = false\n\n'
        '[controllers.nmpc_long]\nkind = "nmpc_lqr"\nlqr = false\nhorizon = 0.02\n')
    path = tmp_path / "mixed.toml"
    path.write_text(text)
    run_study(load_study(path), tmp_path / "r", jobs=1, progress=False)
    folder = tmp_path / "r" / "tiny"
    assert CliRunner().invoke(app, ["report", str(folder), "-q"]).exit_code == 0
    comp = pd.read_csv(folder / "report" / "tables" / "comparison.csv")
    pairs = set(zip(comp["A"], comp["B"], strict=True))
    assert pairs == {("pd", "nmpc"), ("pd", "nmpc_long"), ("nmpc", "nmpc_long")}
    for metric in ("Fx_peak", "tau_1_rms", "Fx_peak_all", "effort", "effort_all", "e_xb median", "u1_tip tail max"):
        assert len(comp[comp.metric == metric]) == 3, metric
    md = (folder / "report" / "report.md").read_text()
    for a, b in pairs:
        assert re.search(rf"\| {a} +\| {b} +\|", md), (a, b)
    runs = pd.read_parquet(folder / "runs.parquet")
    row = comp[(comp.A == "nmpc") & (comp.B == "nmpc_long") & (comp.metric == "effort")].iloc[0]
    effort = runs.groupby(["controller", "delta"]).effort.first()
    ratios = [effort["nmpc_long", d] / effort["nmpc", d] for d in (-0.1, 0.0, 0.1)]
    assert row["median"] == pytest.approx(np.median(ratios), rel=1e-9)
    # with a baseline named in the study file, each controller against it
    path.write_text(text + '\n[report]\nbaseline = "pd"\n')
    run_study(load_study(path), tmp_path / "r", jobs=1, progress=False)
    assert CliRunner().invoke(app, ["report", str(folder), "-q"]).exit_code == 0
    comp = pd.read_csv(folder / "report" / "tables" / "comparison.csv")
    assert set(zip(comp["A"], comp["B"], strict=True)) == {("pd", "nmpc"), ("pd", "nmpc_long")}


def test_failed_runs_are_listed(store):
    failed = pd.read_csv(store / "report" / "tables" / "failed_runs.csv")
    assert len(failed) == 6 and (failed.status == "diverged").all()
    assert failed.error.str.contains("divergence").all()
    md = (store / "report" / "report.md").read_text()
    assert "## Failed and flagged runs" in md and md.count("divergence") >= 6
    assert md.index("## Failed and flagged runs") < md.index("## Comparison with the paper")


def test_runs_flagged_outside_the_model_are_shown(tmp_path):
    # a 10 kg capture at (-0.8, 0.8) m/s on soft links (EI = 5 N m^2), no control: the tips swing
    # by 0.28 m and 0.39 m (14%, 20% of the links), a run stored ok with a model-validity warning;
    # the report lists it with the warning, the other runs not
    text = tiny_study(tmp_path).read_text().replace("[impact]\n", "[impact]\nmass = 10.0\nvelocity = [-0.8, 0.8]\n")
    text += '\n[controllers.free]\nkind = "none"\n\n[sweep]\n"robot.EI1" = [50.0, 5.0]\n"robot.EI2" = [5.0]\n'
    path = tmp_path / "flagged.toml"
    path.write_text(text)
    run_study(load_study(path), tmp_path / "r", jobs=1, progress=False)
    folder = tmp_path / "r" / "tiny"
    assert CliRunner().invoke(app, ["report", str(folder), "-q"]).exit_code in (0, 1)
    runs = pd.read_parquet(folder / "runs.parquet")
    flagged = runs[runs.warning.fillna("").str.contains("model validity")]
    table = pd.read_csv(folder / "report" / "tables" / "warnings.csv")
    assert len(flagged) >= 1 and set(table.run_id) == set(flagged.run_id)
    assert table.warning.str.contains("beyond the small-deflection model's range").all()
    md = (folder / "report" / "report.md").read_text()
    assert "Runs flagged by the model-validity check" in md and flagged.run_id.iloc[0] in md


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


@pytest.fixture(scope="module")
def swept(tmp_path_factory):
    """12 seeded delta draws x a 2-value sweep of the impact mass, and a swept controller weight."""
    tmp = tmp_path_factory.mktemp("swept")
    text = tiny_study(tmp).read_text().replace("delta = [-0.1, 0.0, 0.1]",
                                               "delta = { samples = 12, low = -0.2, high = 0.2, seed = 3 }")
    # nmpc with its fast part, weighing the slow end-effector: the default (the actual tip) folds the
    # arm on this 2 s move
    text = text.replace("lqr = false", "lqr = true\nref_tip = \"slow\"", 1)
    text += "\n[sweep]\n'impact.mass' = [1.0, 2.5]\n'controllers.nmpc.ref_end_effector' = [0.006, 0.02]\n"
    path = tmp / "swept.toml"
    path.write_text(text)
    run_study(load_study(path), tmp / "results", jobs=2, progress=False)
    result = CliRunner().invoke(app, ["report", str(tmp / "results" / "tiny"), "-q", "--svg"])
    assert result.exit_code == 0, result.output
    return tmp / "results" / "tiny"


def _svg_text(path):
    return re.findall(r"<text[^>]*>([^<]*)</text>", path.read_text())


def test_figures_split_by_sweep_cell_with_readable_delta_axes(swept):
    figs = swept / "report" / "figures"
    texts = _svg_text(figs / "fig07_box_e_xb.svg")
    assert "impact.mass = 1" in texts and "impact.mass = 2.5" in texts  # a panel per cell, named
    draws = {f"{d:g}" for d in pd.read_parquet(swept / "runs.parquet").delta}
    assert len(draws) == 12
    labels = [t for t in texts if t.strip() in draws]
    assert 2 <= len(labels) <= 2 * 12  # at most 12 delta labels on each of the two panels
    for v in ("nmpc[ref_end_effector=0.006]", "nmpc[ref_end_effector=0.02]", "smc"):
        assert v in texts  # the variants side by side
    # a figure per swept key: the impact mass, and the controller weight (with its trade-off)
    assert (figs / "fig14_1_sweep_impact_mass.png").exists()
    assert (figs / "fig14_2_sweep_ref_end_effector.png").exists() and (figs / "fig15_tradeoff.png").exists()
    # the aggregated table: one row per cell, variant and delta group, never one per sample
    agg = pd.read_csv(swept / "report" / "tables" / "aggregate.csv")
    assert len(agg) == 2 * 3 * 12 and set(agg.cell) == {"impact.mass = 1", "impact.mass = 2.5"}


def test_seeded_draws_beyond_25_values_are_binned():
    from srfm_cli.report import delta_groups

    d = np.random.default_rng(1).uniform(-0.2, 0.2, 100)
    labels, order = delta_groups(d)
    assert len(order) == 10 and all(o.startswith("[") for o in order)
    counts = pd.Series(labels).value_counts()
    assert counts.min() >= 9 and counts.max() <= 11  # equal counts
    lo = [float(o[1:-1].split(",")[0]) for o in order]
    assert lo == sorted(lo) and lo[0] == pytest.approx(d.min(), abs=1e-3)
    few = np.linspace(-0.2, 0.2, 21)
    assert delta_groups(few)[1] == [f"{v:g}" for v in few]


def test_worst_case_table_names_the_run_with_the_largest_max(swept):
    worst = pd.read_csv(swept / "report" / "tables" / "worst_cases.csv")
    runs = pd.read_parquet(swept / "runs.parquet")
    for controller in ("nmpc", "smc"):
        best, best_id = -1.0, None
        for _, r in runs[(runs.controller == controller) & (runs.status == "ok")].iterrows():
            rid = r.run_id
            ts = samples(swept, r, columns=["t", "u1_tip"])
            m = np.abs(ts.u1_tip[ts.t >= 1.1 - 1e-9]).max() * 1e3
            if m > best:
                best, best_id = m, rid
        row = worst[(worst.controller == controller) & (worst.channel == "u1_tip")
                    & (worst["worst by"] == "max after the blackout")].iloc[0]
        assert row.run_id == best_id and row.value == pytest.approx(best, rel=1e-12)
        assert row["re-run"] == f"srfm simulate --run {swept} {best_id}"


def test_the_rerun_command_reproduces_the_stored_run(swept):
    worst = pd.read_csv(swept / "report" / "tables" / "worst_cases.csv")
    rid = worst.run_id.iloc[0]
    r = CliRunner().invoke(app, ["simulate", "--run", str(swept), rid])
    assert r.exit_code == 0, r.output
    assert re.search(r"the stored run: status ok; \d+ metrics equal to the bit", r.stdout), r.stdout
    assert len(list((swept / "report" / "runs" / rid).glob("fig0*.png"))) == 5


def test_the_motion_is_drawn_where_the_store_says(swept):
    store = StudyStore(swept)
    runs = pd.read_parquet(swept / "runs.parquet")
    rid = runs.loc[runs.status == "ok", "run_id"].iloc[0]
    scene = Scene.from_store(store, rid)
    ts = store.timeseries(rid, ["t", "xe", "ye"])
    for i in scene.instants():
        pose = scene.pose(i)
        np.testing.assert_allclose(pose.link2[-1], [ts.xe[i], ts.ye[i]], atol=1e-9)  # the tip where it was
        np.testing.assert_allclose(pose.link2[0], pose.link1[-1], atol=1e-12)  # link 2 starts at the hub
        np.testing.assert_allclose(pose.link1[0], pose.joint, atol=1e-12)
    # the object flies in with its velocity and is carried from the capture on
    before, after = scene.pose(scene.index(0.5)), scene.pose(scene.index(1.5))
    np.testing.assert_allclose(before.obj, scene.capture_point + np.array([-0.4, 0.4]) * (scene.t[scene.index(0.5)]
                                                                                            - 1.0), atol=1e-12)
    np.testing.assert_allclose(after.obj, after.payload, atol=1e-12)
    # exaggeration scales the deflection of the drawing, not the rigid pose
    big = Scene.from_store(store, rid, exaggerate=10.0).pose(scene.index(1.5))
    np.testing.assert_allclose(big.joint, after.joint, atol=1e-12)
    assert np.max(np.abs(big.link2 - after.link2)) > 0


def test_animate_writes_a_gif_and_refuses_bad_input(swept):
    runs = pd.read_parquet(swept / "runs.parquet")
    rid = runs.loc[runs.status == "ok", "run_id"].iloc[0]
    out = swept.parent / "anim.gif"
    r = CliRunner().invoke(app, ["animate", str(swept), rid, "--out", str(out), "--speed", "1", "--fps", "5",
                                 "--exaggerate", "5"])
    assert r.exit_code == 0, r.output
    with Image.open(out) as im:
        assert im.n_frames == 11  # 2 s at 1 s per second, 5 frames per second, and the last
    bad = CliRunner().invoke(app, ["animate", str(swept), "nope"])
    assert bad.exit_code == 2 and "no run 'nope' in this study folder" in bad.stderr
    wrong = CliRunner().invoke(app, ["animate", str(swept), rid, "--out", str(swept / "x.avi")])
    assert wrong.exit_code == 2 and "expected a .gif or .mp4 file name" in wrong.stderr


def test_a_disk_that_fills_while_the_report_is_written_stops_it_with_no_torn_file(swept, tmp_path, monkeypatch):
    # the fourth figure file finds the disk full after writing a part: the report stops with the
    # error naming that file, and no file of the report is a part (a torn PNG) or a temporary
    import errno

    from matplotlib.figure import Figure

    from srfm_cli.errors import OutputError
    from srfm_cli.report import write_report

    folder = tmp_path / "tiny"
    shutil.copytree(swept, folder)
    real, calls = Figure.savefig, []

    def filling(self, fname, *args, **kwargs):
        calls.append(Path(fname))
        if len(calls) == 4:
            Path(fname).write_bytes(b"\x89PNG part")
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(self, fname, *args, **kwargs)

    monkeypatch.setattr(Figure, "savefig", filling)
    with pytest.raises(OutputError) as err:
        write_report(folder, jobs=1)
    assert calls[3].parent == folder / "report" / "figures" and calls[3].name.endswith(".tmp.png")
    named = calls[3].with_name(calls[3].name.split(".")[0] + ".png")  # (NAME.PID-THREAD.tmp.png)
    assert str(err.value) == f"{named}: cannot write (No space left on device)"
    left = sorted((folder / "report").rglob("*"))
    assert not [f for f in left if ".tmp" in f.name]
    assert not named.exists()  # (the earlier report's file went first: no half-written one in its place)
    for png in (f for f in left if f.suffix == ".png"):
        with Image.open(png) as im:
            im.verify()  # whole files only
    monkeypatch.setattr(Figure, "savefig", real)
    res = write_report(folder, jobs=1)  # space freed: the next report is complete
    assert named.exists() and (folder / "report" / "index.html").exists() and res.ok_runs > 0


def test_report_rerun_and_animate_that_cannot_write_say_so_in_one_line(swept, tmp_path):
    # report/ is a file here, as a read-only or full results root would refuse it: one line naming
    # the folder and the cause, exit 2, for every command that writes into the study folder
    folder = tmp_path / "tiny"
    shutil.copytree(swept, folder, ignore=shutil.ignore_patterns("report"))
    (folder / "report").write_text("in the way")
    rid = pd.read_parquet(folder / "runs.parquet", columns=["run_id"]).run_id.iloc[0]
    cli = CliRunner()
    for args in (["report", str(folder), "-q"], ["animate", str(folder), rid], ["simulate", "--run", str(folder), rid]):
        r = cli.invoke(app, args)
        assert r.exit_code == 2, (args, r.output)
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith(f"srfm: {folder / 'report'}"), (args, r.stderr)
        assert "cannot make the folder (" in lines[0] and "Traceback" not in r.output, (args, r.stderr)
    assert (folder / "report").read_text() == "in the way"


def test_an_mp4_that_ffmpeg_cannot_write_is_one_line_and_no_file(swept, tmp_path, monkeypatch, caplog):
    # an ffmpeg that takes the frames and then fails as on a full disk (matplotlib raises its
    # CalledProcessError at the end, after logging ffmpeg's stderr as a warning: in a terminal,
    # Python's last-resort handler prints that on stderr, so it must not be logged)
    import logging

    fake = tmp_path / "bin" / "ffmpeg"
    fake.parent.mkdir()
    fake.write_text("#!/bin/sh\ncat > /dev/null\necho 'frame=  40 fps=0.0' >&2\n"
                    "echo 'Error opening output files: No space left on device' >&2\nexit 1\n")
    fake.chmod(0o755)
    monkeypatch.setenv("PATH", f"{fake.parent}{os.pathsep}{os.environ['PATH']}")
    rid = pd.read_parquet(swept / "runs.parquet", columns=["run_id"]).run_id.iloc[0]
    out = tmp_path / "anim" / "a.mp4"
    r = CliRunner().invoke(app, ["animate", str(swept), rid, "--out", str(out), "--fps", "5"])
    assert r.exit_code == 2, r.output
    assert r.stderr.strip().splitlines() == [f"srfm: {out}: ffmpeg could not write the animation (exit 1: Error "
                                             "opening output files: No space left on device)"]
    assert list(out.parent.iterdir()) == []  # neither the animation nor its temporary file
    assert not [rec for rec in caplog.records if rec.name.startswith("matplotlib") and rec.levelno >= logging.WARNING]


def test_tick_labels_keep_a_constant_step_and_at_most_twelve():
    # the paper's 21-point delta grid: every other value (-0.2, -0.16, ... 0.2), never two
    # neighbours labelled where the others are two apart
    from srfm_cli.report import MAX_TICKS, _tick_indices

    assert _tick_indices(21) == list(range(0, 21, 2))
    for n in range(0, 60):
        keep = _tick_indices(n)
        assert len(keep) <= MAX_TICKS and keep == list(range(0, n, keep[1] - keep[0] if len(keep) > 1 else 1))
        assert (keep[:1] == [0]) == (n > 0)
    assert _tick_indices(12) == list(range(12))  # up to twelve values: every one


# ---------------------------------------------------------------- how the figures are drawn
@pytest.fixture
def drawn(monkeypatch):
    """The figures the report draws, by file stem, kept open instead of written."""
    from srfm_cli.report import distributions, motion_figures, sweeps, timeseries

    figs = {}

    def keep(fig, folder, name):
        figs[name] = fig
        return [folder / f"{name}.png"]

    for module in (timeseries, distributions, sweeps, motion_figures):  # each figure module's own _save
        monkeypatch.setattr(module, "_save", keep)
    return figs


def _draw(fig):
    """Draw a figure (closed ones too: pyplot's close leaves them a canvas that cannot draw);
    returns the renderer."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    if not isinstance(fig.canvas, FigureCanvasAgg):
        FigureCanvasAgg(fig)
    fig.canvas.draw()
    return fig.canvas.get_renderer()


def _shown_ticks(axis):
    """(position, label) of the labelled ticks inside the axis limits (of a figure drawn)."""
    lo, hi = sorted(axis.get_view_interval())
    locs = axis.get_majorticklocs()
    labels = axis.get_major_formatter().format_ticks(locs)  # what is drawn (hidden on inner panels of shared axes)
    return [(loc, text) for loc, text in zip(locs, labels, strict=True) if lo * (1 - 1e-9) <= loc <= hi * (1 + 1e-9)
            and text]


@pytest.mark.parametrize("axis", ["x", "y"])
@pytest.mark.parametrize(("lo", "hi", "view"), [
    (3e-4, 5e-4, None),  # under a decade: linear fallback steps labelled 3e-4, 4e-4, 4e-4, 4e-4, 5e-4
    (3.1e-4, 3.4e-4, None),  # a few per cent: no integer multiple of a power of ten inside
    (0.09, 0.17, None),
    (2e-5, 8e-5, None),
    (1e-9, 1e-2, None),  # several decades
    (3e-4, 5e-4, (1e-9, 1e-1)),  # the view wider than this panel's data (axes shared with another panel)
])
def test_log_axis_labels_are_distinct_true_and_at_least_two(lo, hi, view, axis):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from srfm_cli.report import _log

    fig, ax = plt.subplots(figsize=(3.0, 2.4))
    x = np.geomspace(lo, hi, 20)
    ax.plot(x, x)
    _log(ax, axis)
    if view:
        getattr(ax, f"set_{axis}lim")(*view)
    _draw(fig)
    shown = _shown_ticks(getattr(ax, f"{axis}axis"))
    plt.close(fig)
    labels = [text for _, text in shown]
    assert len(labels) >= 2 and len(set(labels)) == len(labels), labels
    for loc, text in shown:  # each label reads its tick's value
        assert float(text) == pytest.approx(loc, rel=1e-6), (text, loc)


def _sweep_rows(velocities, masses, controllers, deltas) -> pd.DataFrame:
    """What sweep_tasks hands to sweep_figure: per run and channel the median and quartiles of
    |x|, the swept value in _x and the other cell key; run medians grow with delta."""
    from srfm_cli.report import CHANNELS

    rows = []
    for m in masses:
        for k, v in enumerate(velocities):
            for c in controllers:
                for d in deltas:
                    med = 1e-3 * (1 + k) * (1 + m) * (1 + d)
                    rows += [{"controller": c, "kind": c, "color": PALETTE[controllers.index(c)], "_x": v,
                              "impact.mass": m, "channel": ch.column,
                              "median": med, "q1": 0.5 * med, "q3": 2.0 * med} for ch in CHANNELS]
    return pd.DataFrame(rows)


def test_sweep_of_a_list_valued_key_draws_every_cell_as_categories_in_norm_order(drawn, tmp_path):
    from srfm_cli.report import CHANNELS, sweep_figure

    velocities = ["[-0.4, 0.4]", "[-0.8, 0.8]", "[0, 0]"]  # as the study lists them
    masses = [1.0, 2.5, 4.0, 5.0, 6.0]
    d = _sweep_rows(velocities, masses, ["nmpc_lqr", "smc_lqr"], [0.0])
    sweep_figure("impact.velocity", d, ["impact.mass"], "fig14_1_sweep_impact_velocity", tmp_path)
    rows = [ax.get_ylabel() for fig in drawn.values() for ax in fig.axes if ax.get_subplotspec().colspan.start == 0]
    # every combination of the other cell key is a panel row, none left out, at most four rows a figure
    assert sorted(rows) == sorted(f"impact.mass = {m}" for m in masses)
    assert all(len(fig.axes) <= 4 * len(CHANNELS) for fig in drawn.values())
    for fig in drawn.values():
        _draw(fig)
        for ax in fig.axes:
            # ordered by the vector's norm (0, 0.57, 1.13), not as text
            assert [t for _, t in _shown_ticks(ax.xaxis)] == ["[0, 0]", "[-0.4, 0.4]", "[-0.8, 0.8]"]
            for line in ax.get_lines():  # markers only: no line joins one category to the next
                assert line.get_linestyle() == "None" or len(line.get_xdata()) < 2, line
    legend = [t.get_text() for t in next(iter(drawn.values())).axes[len(CHANNELS) - 1].get_legend().get_texts()]
    assert legend == [f"{c} (bar: interquartile range over time (one run))" for c in ("nmpc_lqr", "smc_lqr")]


def test_sweep_band_is_the_spread_it_says(drawn, tmp_path):
    # five runs (deltas) per value: the band is the interquartile range of their medians; one
    # run per value: the run's own quartiles over time
    from srfm_cli.report import sweep_figure

    deltas = [-0.2, -0.1, 0.0, 0.1, 0.2]
    d = pd.concat([_sweep_rows([1.0, 2.0], [1.0], ["nmpc_lqr"], deltas),
                   _sweep_rows([1.0, 2.0], [1.0], ["smc_lqr"], [0.0])], ignore_index=True)
    d["_x"] = d["_x"].astype(float)
    sweep_figure("impact.t", d, [], "fig14_1_sweep_impact_t", tmp_path)
    ax = drawn["fig14_1_sweep_impact_t"].axes[0]
    bands = {c.get_label(): c for c in ax.collections}
    assert set(bands) == {"nmpc_lqr: interquartile range over the runs at each value (5 runs)",
                          "smc_lqr: interquartile range over time (one run)"}
    nmpc = bands["nmpc_lqr: interquartile range over the runs at each value (5 runs)"].get_paths()[0].vertices
    sel = d[(d.channel == "e_xb") & (d.controller == "nmpc_lqr") & (d._x == 1.0)]
    at = nmpc[np.isclose(nmpc[:, 0], 1.0), 1]
    np.testing.assert_allclose([at.min(), at.max()], np.quantile(sel["median"], [0.25, 0.75]), rtol=1e-12)
    smc = bands["smc_lqr: interquartile range over time (one run)"].get_paths()[0].vertices
    one = d[(d.channel == "e_xb") & (d.controller == "smc_lqr") & (d._x == 1.0)].iloc[0]
    at = smc[np.isclose(smc[:, 0], 1.0), 1]
    np.testing.assert_allclose([at.min(), at.max()], [one.q1, one.q3], rtol=1e-12)


def test_paper_table_names_the_cell_it_is_taken_from(store):
    # two cells: divergence bound 1000 (every run ok) and 0.3 (every run diverges)
    md = (store / "report" / "report.md").read_text()
    head = next(line for line in md.splitlines() if line.startswith("### The paper's reported magnitudes"))
    assert head.endswith("in the cell scenario.divergence_bound = 1000 (the first of 2 cells)"), head
    page = (store / "report" / "index.html").read_text()
    assert re.search(r"<h3>The paper&#x27;s reported magnitudes[^<]*in the cell scenario.divergence_bound = 1000 "
                     r"\(the first of 2 cells\)</h3>", page)
    # and its numbers are that cell's: the NMPC run nearest delta = 0 with the bound 1000
    paper = pd.read_csv(store / "report" / "tables" / "paper.csv")
    summary = pd.read_csv(store / "report" / "tables" / "summary.csv")
    row = paper[paper.channel == "e_xb"].iloc[0]
    nmpc = row.pair.split(" / ")[0]
    cell = summary[(summary.variant == nmpc) & (summary["scenario.divergence_bound"] == 1000.0)
                   & (summary.channel == "e_xb")]
    nominal = cell.loc[cell.delta.abs().idxmin()]
    assert nominal.delta == 0.0 and row["NMPC median"] == pytest.approx(nominal["median"], rel=1e-9)


def _inside(box, fig_box) -> bool:
    return box.x0 >= fig_box.x0 - 0.5 and box.x1 <= fig_box.x1 + 0.5 and box.y0 >= fig_box.y0 - 0.5 \
        and box.y1 <= fig_box.y1 + 0.5


@pytest.mark.parametrize("groups", [1, 21])
def test_boxplots_of_many_cells_keep_a_sane_shape_and_whole_titles(drawn, tmp_path, groups):
    from matplotlib import cbook

    from srfm_cli.report import BY_NAME, boxplot_figure

    rng = np.random.default_rng(0)
    cells = [f"impact.velocity = [{-0.4 * i:g}, {0.4 * i:g}], impact.mass = {m:g}" for i in range(3)
             for m in (1, 2.5, 4, 5.5, 7)]  # 15 cells
    variants = ["nmpc_lqr", "smc_lqr", "pd"]
    order = [f"{d:g}" for d in np.linspace(-0.2, 0.2, groups)]
    boxes = {(c, v, g): cbook.boxplot_stats(rng.lognormal(-7, 1, 200))[0] for c in cells for v in variants
             for g in order}
    colors = dict(zip(variants, PALETTE, strict=False))
    boxplot_figure(BY_NAME["u1_tip"], cells, variants, order, colors, boxes, tmp_path)
    titled = []
    for fig in drawn.values():
        renderer = _draw(fig)
        w, h = fig.get_size_inches() * 100  # pixels as saved (dpi 100)
        assert max(w / h, h / w) <= 3.0, (w, h)
        assert _inside(fig._suptitle.get_window_extent(renderer), fig.bbox)
        for ax in fig.axes:
            if ax.get_visible():
                assert _inside(ax.title.get_window_extent(renderer), fig.bbox) and \
                    _inside(ax._left_title.get_window_extent(renderer), fig.bbox)
                titled.append(ax.get_title(loc="left").replace("\n", " "))
    assert sorted(titled) == sorted(cells)  # every cell drawn once


def test_strobe_labels_do_not_overlap_and_the_object_is_in_the_legend(drawn, swept, tmp_path):
    from srfm_cli.motion import Scene
    from srfm_cli.report import _load_runs, motion_tasks

    store = StudyStore(swept)
    runs, _, _ = _load_runs(store)
    [(draw, args)] = motion_tasks(swept, runs, tmp_path)
    draw(*args)
    fig = drawn["fig16_motion"]
    renderer = _draw(fig)
    panels = [ax for ax in fig.axes if ax.get_visible()]
    assert len(panels) == len(args[1])
    for ax, r in zip(panels, args[1], strict=True):
        boxes = [t.get_window_extent(renderer) for t in ax.texts]
        for i, a in enumerate(boxes):
            assert not any(a.overlaps(b) for b in boxes[i + 1:]), [t.get_text() for t in ax.texts]
        scene = Scene.from_store(store, r.run_id)
        said = ", ".join(t.get_text() for t in ax.texts)
        assert all(f"{scene.t[i]:.1f}" in said for i in scene.instants())  # every instant still labelled
        legend = ax.get_legend()
        names = [t.get_text() for t in legend.get_texts()]
        obj = [h for h, n in zip(legend.legend_handles, names, strict=True) if n.startswith("object")]
        assert len(obj) == 1 and obj[0].get_marker() == "o" and obj[0].get_markerfacecolor() == "none"
