"""Reports drawn from the results store alone (never re-simulating): the analogues of the
paper's Figs. 2-12, summary tables, the paired NMPC vs SMC comparison and the comparison with
the paper's reported figures (docs/reproducing.md).

Everything lands in ``<study>/report/``: ``report.md`` and ``index.html`` that show the
figures (PNG and SVG under ``figures/``) and the tables (Markdown, CSV and LaTeX under
``tables/``).
"""

from __future__ import annotations

import html
import json
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from .errors import StoreError
from .store import StudyStore

DEG = 180.0 / math.pi


@dataclass(frozen=True)
class Channel:
    column: str
    label: str
    unit: str
    scale: float


CHANNELS = (
    Channel("e_xb", "base x error", "m", 1.0),
    Channel("e_yb", "base y error", "m", 1.0),
    Channel("e_theta0", "attitude error", "deg", DEG),
    Channel("e_xe", "end-effector x error (slow)", "m", 1.0),
    Channel("e_ye", "end-effector y error (slow)", "m", 1.0),
    Channel("e_xe_actual", "end-effector x error (actual)", "m", 1.0),
    Channel("e_ye_actual", "end-effector y error (actual)", "m", 1.0),
    Channel("u1_tip", "tip deflection, link 1", "mm", 1e3),
    Channel("u2_tip", "tip deflection, link 2", "mm", 1e3),
)
BY_NAME = {c.column: c for c in CHANNELS}
INPUTS = (("Fx", "N"), ("Fy", "N"), ("tau_b", "N m"), ("tau_1", "N m"), ("tau_2", "N m"))

# what the paper reports without uncertainty (orders of magnitude, after the impact)
PAPER = {
    "e_xb": (1e-6, 1e-3), "e_yb": (1e-6, 1e-3), "e_theta0": (1e-4, 0.02),
    "e_xe": (1e-5, 1e-3), "e_ye": (1e-5, 1e-3), "u1_tip": (1.0, 5.0), "u2_tip": (0.5, 3.0),
}
FLOOR = 1e-12  # log axes: |e| below this is drawn at the floor

RUN_COLUMNS = ["run_id", "controller", "kind", "delta", "status", "error", "config_json", "t_reached",
               "effort", *[f"{u}_peak" for u, _ in INPUTS]]


@dataclass
class ReportResult:
    folder: Path
    files: list[Path]
    ok_runs: int
    failed_runs: int
    message: str = ""


# ---------------------------------------------------------------- reading
def _load_runs(store: StudyStore) -> tuple[pd.DataFrame, list[str]]:
    names = store.runs_columns()
    sweep_keys = [c for c in names if "." in c and c.split(".")[0] in ("robot", "scenario", "impact", "controllers")]
    runs = store.runs([*RUN_COLUMNS, *sweep_keys, *(["in_study"] if "in_study" in names else [])])
    if "in_study" in runs.columns:  # leave out runs of earlier versions of the study file
        runs = runs[runs["in_study"].astype(bool)].drop(columns="in_study").reset_index(drop=True)
    if runs.empty:
        raise StoreError(f"{store.folder}: the run index holds no run of the current study")
    for col in RUN_COLUMNS:
        if col not in runs.columns:
            runs[col] = np.nan
    for key in sweep_keys:  # list-valued settings (pairs) as their TOML text, so they group and print
        runs[key] = runs[key].map(lambda v: f"[{', '.join(f'{x:g}' for x in v)}]" if np.ndim(v) else v)
    cfg = runs["config_json"].map(json.loads)
    runs["t_resume"] = cfg.map(lambda c: c["impact"]["t"] + c["impact"]["duration"] if c["impact"]["enabled"] else 0.0)
    runs["t_impact"] = cfg.map(lambda c: c["impact"]["t"] if c["impact"]["enabled"] else np.nan)
    runs["blackout"] = cfg.map(lambda c: c["impact"]["duration"] if c["impact"]["enabled"] else 0.0)
    runs["slow_model"] = cfg.map(lambda c: c["controller"].get("slow_model", "-"))
    runs["lqr"] = cfg.map(lambda c: c["controller"].get("lqr", False))
    runs["tail"] = cfg.map(lambda c: c["scenario"]["tail"])
    return runs, sweep_keys


def _samples(store: StudyStore, runs: pd.DataFrame, progress) -> pd.DataFrame:
    """|x| of every channel after the blackout, every run that stored a time series (long format)."""
    cols = ["t", *[c.column for c in CHANNELS]]
    frames = []
    it = runs.itertuples()
    if progress:
        from tqdm import tqdm

        it = tqdm(list(it), desc="reading", unit="run", leave=False)
    for r in it:
        if r.status != "ok":
            continue
        ts = store.timeseries(r.run_id, cols)
        ts = ts[ts.t >= r.t_resume - 1e-9]
        long = ts.melt(id_vars="t", var_name="channel", value_name="x")
        long["abs"] = long["x"].abs()
        long["in_tail"] = long["t"] >= ts.t.max() - r.tail - 1e-9
        long["run_id"] = r.run_id
        frames.append(long)
    if not frames:
        return pd.DataFrame(columns=["t", "channel", "x", "abs", "in_tail", "run_id"])
    return pd.concat(frames, ignore_index=True)


# ---------------------------------------------------------------- tables
def _write_table(df: pd.DataFrame, folder: Path, name: str, floatfmt: str = ".3g") -> list[Path]:
    folder.mkdir(parents=True, exist_ok=True)
    md = folder / f"{name}.md"
    csv = folder / f"{name}.csv"
    tex = folder / f"{name}.tex"
    md.write_text(df.to_markdown(index=False, floatfmt=floatfmt) + "\n")
    df.to_csv(csv, index=False)
    tex.write_text(df.to_latex(index=False, float_format=lambda v: format(v, floatfmt), escape=True))
    return [md, csv, tex]


def summary_table(runs: pd.DataFrame, samples: pd.DataFrame, sweep_keys: list[str]) -> pd.DataFrame:
    """Per run (controller, delta, sweep values) and channel: median, quartiles, max, RMS of |x|."""
    if samples.empty:
        return pd.DataFrame()
    g = samples.groupby(["run_id", "channel"], sort=False)["abs"]
    stats = pd.DataFrame({
        "median": g.median(), "q1": g.quantile(0.25), "q3": g.quantile(0.75), "max": g.max(),
        "rms": g.apply(lambda v: float(np.sqrt(np.mean(np.square(v))))),
    }).reset_index()
    stats["scale"] = stats["channel"].map(lambda c: BY_NAME[c].scale)
    for col in ("median", "q1", "q3", "max", "rms"):
        stats[col] = stats[col] * stats["scale"]
    stats["unit"] = stats["channel"].map(lambda c: BY_NAME[c].unit)
    meta = runs.set_index("run_id")[["controller", "delta", *sweep_keys]]
    out = stats.join(meta, on="run_id")
    order = {c.column: i for i, c in enumerate(CHANNELS)}
    out["_o"] = out["channel"].map(order)
    out = out.sort_values(["controller", *sweep_keys, "delta", "_o"], kind="stable")
    return out[["controller", *sweep_keys, "delta", "channel", "unit", "median", "q1", "q3", "max", "rms"]]


def inputs_table(runs: pd.DataFrame, sweep_keys: list[str]) -> pd.DataFrame:
    ok = runs[runs.status == "ok"]
    cols = {f"{u}_peak": f"peak {u} [{unit}]" for u, unit in INPUTS}
    out = ok[["controller", *sweep_keys, "delta", *cols, "effort"]].rename(columns=cols)
    return out.rename(columns={"effort": "effort [N^2 s + (N m)^2 s]"})


def controller_pairs(runs: pd.DataFrame) -> list[tuple[str, str]]:
    """(NMPC, SMC) controller names with the same slow model and LQR setting."""
    info = runs.drop_duplicates("controller").set_index("controller")
    nmpc = [c for c in info.index if info.loc[c, "kind"] == "nmpc_lqr"]
    smc = [c for c in info.index if info.loc[c, "kind"] == "smc_lqr"]
    pairs = []
    for a in nmpc:
        for b in smc:
            if (info.loc[a, "slow_model"], info.loc[a, "lqr"]) == (info.loc[b, "slow_model"], info.loc[b, "lqr"]):
                pairs.append((a, b))
    return pairs


def paired_comparison(runs, summary, sweep_keys, resamples: int = 2000, seed: int = 0) -> pd.DataFrame:
    """Ratio SMC / NMPC of the median over runs of each run's median |x|, per channel, with a
    95% percentile bootstrap interval over the runs paired by delta and sweep values."""
    if summary.empty:
        return pd.DataFrame()
    rng = np.random.default_rng(seed)
    rows = []
    keys = ["delta", *sweep_keys]
    for a, b in controller_pairs(runs):
        for ch in CHANNELS:
            sa = summary[(summary.controller == a) & (summary.channel == ch.column)]
            sb = summary[(summary.controller == b) & (summary.channel == ch.column)]
            m = sa.merge(sb, on=keys, suffixes=("_a", "_b"))
            if m.empty:
                continue
            xa, xb = m["median_a"].to_numpy(), m["median_b"].to_numpy()
            ratio = float(np.median(xb) / np.median(xa)) if np.median(xa) > 0 else np.inf
            idx = rng.integers(0, len(m), size=(resamples, len(m)))
            with np.errstate(divide="ignore", invalid="ignore"):
                boot = np.median(xb[idx], axis=1) / np.median(xa[idx], axis=1)
            lo, hi = np.percentile(boot, [2.5, 97.5]) if len(m) > 1 else (ratio, ratio)
            rows.append({"nmpc": a, "smc": b, "channel": ch.column, "unit": ch.unit,
                         "nmpc median": float(np.median(xa)), "smc median": float(np.median(xb)),
                         "ratio smc/nmpc": ratio, "ci low": float(lo), "ci high": float(hi), "pairs": len(m)})
    return pd.DataFrame(rows)


def paper_table(runs: pd.DataFrame, summary: pd.DataFrame, samples: pd.DataFrame) -> pd.DataFrame:
    """The paper's reported magnitudes (docs/reproducing.md) beside the measured ones of the runs nearest
    delta = 0: median |x| after the blackout and max |x| over the final window."""
    rows = []
    pairs = controller_pairs(runs)
    if summary.empty or not pairs:
        return pd.DataFrame()
    tail = samples[samples.in_tail].groupby(["run_id", "channel"])["abs"].max()
    for a, b in pairs:
        ra, rb = _nominal_run(runs, a), _nominal_run(runs, b)
        if ra is None or rb is None:
            continue
        for ch in CHANNELS:
            if ch.column not in PAPER:
                continue
            pa, pb = PAPER[ch.column]
            notes = [f"{r.controller}: {r.status} ({r.error})" for r in (ra, rb) if r.status != "ok"]
            row = {"pair": f"{a} / {b}", "channel": ch.column, "unit": ch.unit,
                   "paper NMPC-LQR": pa, "paper SMC-LQR": pb}
            for label, r in (("NMPC", ra), ("SMC", rb)):
                s = summary[(summary.controller == r.controller) & (summary.channel == ch.column)
                            & (summary.delta == r.delta)]
                row[f"{label} median"] = float(s["median"].iloc[0]) if len(s) else np.nan
                row[f"{label} tail max"] = float(tail.get((r.run_id, ch.column), np.nan) * ch.scale)
            row["note"] = "; ".join(notes)
            rows.append(row)
    return pd.DataFrame(rows)


def _nominal_run(runs: pd.DataFrame, controller: str):
    """The run of ``controller`` nearest delta = 0 (the first sweep combination), ok runs first."""
    sel = runs[(runs.controller == controller)]
    if sel.empty:
        return None
    sel = sel.assign(_d=(sel.delta.abs()), _bad=(sel.status != "ok"))
    return sel.sort_values(["_bad", "_d"], kind="stable").iloc[0]


# ---------------------------------------------------------------- figures
def _setup_matplotlib():
    import matplotlib

    matplotlib.use("Agg")
    import seaborn as sns

    sns.set_theme(style="whitegrid", context="paper", font_scale=1.1)
    import matplotlib.pyplot as plt

    return plt, sns


def _save(fig, folder: Path, name: str) -> list[Path]:
    folder.mkdir(parents=True, exist_ok=True)
    png, svg = folder / f"{name}.png", folder / f"{name}.svg"
    fig.savefig(png, dpi=130)  # layouts are set by tight_layout, not by a second "tight" draw
    fig.savefig(svg)
    return [png, svg]


def _mark_impact(ax, run):
    if not np.isnan(run.t_impact):
        ax.axvspan(run.t_impact, run.t_impact + run.blackout, color="0.85", zorder=0, lw=0)
        ax.axvline(run.t_impact, color="tab:red", lw=0.8, ls="--", zorder=1)


def _nominal_set(runs: pd.DataFrame) -> list:
    out = []
    for c in runs.controller.drop_duplicates():
        r = _nominal_run(runs, c)
        if r is not None and r.status in ("ok", "diverged", "stiff"):
            out.append(r)
    return out


def timeseries_figures(store_folder: Path, runs, folder: Path) -> list[Path]:
    """Figs. 2-5 analogues for the run of each controller nearest delta = 0."""
    plt, sns = _setup_matplotlib()
    store = StudyStore(store_folder)
    chosen = _nominal_set(runs)
    files = []
    data = {}
    for r in chosen:
        try:
            data[r.run_id] = store.timeseries(r.run_id)
        except StoreError:
            continue
    chosen = [r for r in chosen if r.run_id in data]
    if not chosen:
        return files
    palette = dict(zip([r.controller for r in chosen], sns.color_palette("tab10", len(chosen)), strict=True))

    def label(r):
        extra = "" if r.status == "ok" else f" ({r.status})"
        return f"{r.controller} (delta = {r.delta:g}){extra}"

    # Fig 2: end-effector path
    fig, ax = plt.subplots(figsize=(6.5, 5.5))
    first = data[chosen[0].run_id]
    ax.plot(first.xe_d, first.ye_d, color="k", lw=2.2, ls="--", label="desired", zorder=5)
    for r in chosen:
        ts = data[r.run_id]
        ax.plot(ts.xe, ts.ye, color=palette[r.controller], lw=1.2, label=f"{label(r)} actual")
        ax.plot(ts.xe_rigid, ts.ye_rigid, color=palette[r.controller], lw=1.0, ls=":", label=f"{r.controller} slow (q_F = 0)")
    ax.set(xlabel="x [m]", ylabel="y [m]", title="End-effector path (Fig. 2 analogue)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend(fontsize=7, loc="best")
    fig.tight_layout()
    files += _save(fig, folder, "fig02_end_effector_path")
    plt.close(fig)

    def error_panels(channels, name, title, log=True):
        fig, axes = plt.subplots(len(channels), 1, figsize=(8, 2.3 * len(channels)), sharex=True, squeeze=False)
        for ax, ch in zip(axes[:, 0], channels, strict=True):
            c = BY_NAME[ch] if ch in BY_NAME else None
            for r in chosen:
                ts = data[r.run_id]
                y = ts[ch].to_numpy() * (c.scale if c else 1.0)
                if log:
                    ax.semilogy(ts.t, np.maximum(np.abs(y), FLOOR), color=palette[r.controller], lw=0.9, label=label(r))
                else:
                    ax.plot(ts.t, y, color=palette[r.controller], lw=0.9, label=label(r))
            _mark_impact(ax, chosen[0])
            unit = c.unit if c else ""
            ax.set_ylabel((f"|{ch}| [{unit}]" if log else f"{ch} [{unit}]"), fontsize=9)
            ax.set_title(c.label if c else ch, fontsize=9, loc="left")
        axes[-1, 0].set_xlabel("t [s]   (red: impact, grey: control blackout)")
        axes[0, 0].legend(fontsize=7, loc="best", ncol=2)
        fig.suptitle(title)
        fig.tight_layout()
        out = _save(fig, folder, name)
        plt.close(fig)
        return out

    files += error_panels(["e_xb", "e_yb", "e_theta0"], "fig03_base_errors", "Base tracking errors (Fig. 3 analogue)")
    files += error_panels(["e_xe", "e_ye", "e_xe_actual", "e_ye_actual"], "fig04a_end_effector_errors",
                          "End-effector errors: slow state (q_F = 0) and actual (Fig. 4a analogue)")
    files += error_panels(["u1_tip", "u2_tip"], "fig04b_tip_deflections", "Tip deflections (Fig. 4b analogue)", log=False)

    # Fig 5: inputs, symmetric log scale (they span decades after the blackout)
    fig, axes = plt.subplots(5, 1, figsize=(8, 11), sharex=True)
    for ax, (u, unit) in zip(axes, INPUTS, strict=True):
        peak = 1.0
        for r in chosen:
            ts = data[r.run_id]
            ax.plot(ts.t, ts[u], color=palette[r.controller], lw=0.8, label=label(r))
            peak = max(peak, float(np.nanmax(np.abs(ts[u]))) if len(ts) else 1.0)
        # linear within +-lt (a power of ten), decades beyond; ticks only at 0 and the decades
        lt = 10.0 ** math.floor(math.log10(max(1e-3, 1e-4 * peak)))
        ax.set_yscale("symlog", linthresh=lt, linscale=0.6)
        decades = [lt * 10.0**k for k in range(1, int(math.ceil(math.log10(peak / lt))) + 1)]
        step = max(1, math.ceil(len(decades) / 4))
        decades = decades[::step]
        ax.set_yticks([-d for d in reversed(decades)] + [0.0] + decades)
        _mark_impact(ax, chosen[0])
        ax.set_ylabel(f"{u} [{unit}]")
    axes[0].legend(fontsize=7, loc="best", ncol=2)
    axes[-1].set_xlabel("t [s]   (red: impact, grey: control blackout)")
    fig.suptitle("Control inputs, symmetric log scale (Fig. 5 analogue)")
    fig.tight_layout()
    files += _save(fig, folder, "fig05_inputs")
    plt.close(fig)
    return files


FIG_NUMBER = {"e_theta0": 6, "e_xb": 7, "e_yb": 8, "e_xe": 9, "e_ye": 10, "u1_tip": 11, "u2_tip": 12}


def uncertainty_tasks(runs, samples, summary, folder: Path) -> list:
    """Figure tasks (function, arguments) of the uncertainty figures: one boxplot per channel
    and the median-versus-delta figure; each task draws and saves one figure."""
    if samples.empty or runs[runs.status == "ok"].delta.nunique() < 2:
        return []
    import seaborn as sns

    meta = runs.set_index("run_id")[["controller", "delta"]]
    s = samples.join(meta, on="run_id")
    controllers = list(runs.controller.drop_duplicates())
    deltas = sorted(s["delta"].unique())
    colors = dict(zip(controllers, sns.color_palette("tab10", len(controllers)), strict=True))
    tasks = []
    for ch in CHANNELS:
        sub = s[s.channel == ch.column]
        groups = {key: g["abs"].to_numpy() for key, g in sub.groupby(["controller", "delta"], sort=False)}
        tasks.append((boxplot_figure, (ch, controllers, deltas, groups, colors, folder)))
    if not summary.empty:
        tasks.append((median_figure, (summary, folder)))
    return tasks


def boxplot_figure(ch: Channel, controllers, deltas, groups, colors, folder: Path) -> list[Path]:
    """Boxplots per delta of one channel after the blackout, one panel per controller (Figs. 6-12)."""
    from matplotlib import cbook

    plt, _ = _setup_matplotlib()
    ncols = min(3, len(controllers))
    nrows = math.ceil(len(controllers) / ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(4.6 * ncols, 3.6 * nrows), sharey=True, squeeze=False)
    drawn = False
    for ax, c in zip(axes.flat, controllers, strict=False):
        stats, pos = [], []
        for i, d in enumerate(deltas):
            v = groups.get((c, d))
            if v is None or not len(v):
                continue
            st = cbook.boxplot_stats(np.maximum(v * ch.scale, FLOOR), whis=1.5)[0]
            fl = np.sort(st["fliers"])
            if len(fl) > 24:  # draw a spread of the outliers, always the extremes
                fl = fl[np.unique(np.linspace(0, len(fl) - 1, 24).round().astype(int))]
            st["fliers"] = fl
            stats.append(st)
            pos.append(i)
        if not stats:
            ax.set_visible(False)
            continue
        drawn = True
        ax.bxp(stats, positions=pos, widths=0.6, patch_artist=True, showfliers=True,
               boxprops={"facecolor": colors[c], "alpha": 0.75, "linewidth": 0.7},
               medianprops={"color": "tab:red", "linewidth": 1.2},
               flierprops={"marker": ".", "markersize": 2.5, "markerfacecolor": "tab:red",
                           "markeredgecolor": "none"})
        ax.set_yscale("log")
        ax.set_xticks(range(len(deltas)), [f"{d:g}" for d in deltas], rotation=90, fontsize=7)
        ax.set_title(c, fontsize=10)
        ax.set_xlabel("delta")
    for ax in axes.flat[len(controllers):]:
        ax.set_visible(False)
    if not drawn:
        plt.close(fig)
        return []
    for row in axes:
        row[0].set_ylabel(f"|{ch.column}| [{ch.unit}]")
    n = FIG_NUMBER.get(ch.column)
    fig.suptitle(f"{ch.label} after the blackout, per delta (plant masses and inertias x (1 + delta))"
                 + (f" - Fig. {n} analogue" if n else "") + "\nbox: quartiles, red line: median, "
                 "whiskers: 1.5 IQR, dots: outliers (at most 24 drawn)", fontsize=10)
    # fixed margins: tight_layout would draw every figure once more just to measure its labels
    h = fig.get_figheight()
    fig.subplots_adjust(left=0.75 / fig.get_figwidth(), right=0.98, bottom=0.85 / h, top=1 - 0.75 / h,
                        wspace=0.06, hspace=0.45)
    stem = f"fig{n:02d}_box_{ch.column}" if n else f"fig{9 if 'xe' in ch.column else 10}b_box_{ch.column}"
    files = _save(fig, folder, stem)
    plt.close(fig)
    return files


def median_figure(summary: pd.DataFrame, folder: Path) -> list[Path]:
    """Median error after the blackout versus delta, per controller and channel."""
    plt, _ = _setup_matplotlib()
    fig, axes = plt.subplots(3, 3, figsize=(12, 9), sharex=True)
    for ax, ch in zip(axes.flat, CHANNELS, strict=True):
        sub = summary[summary.channel == ch.column]
        for c, grp in sub.groupby("controller", sort=False):
            med = grp.groupby("delta")["median"].median()
            ax.semilogy(med.index, np.maximum(med.to_numpy(), FLOOR), marker="o", ms=3, lw=1, label=c)
        ax.set_title(ch.label, fontsize=9, loc="left")
        ax.set_ylabel(f"median |{ch.column}| [{ch.unit}]", fontsize=8)
    for ax in axes[-1]:
        ax.set_xlabel("delta")
    axes[0, 0].legend(fontsize=7)
    fig.suptitle("Median error after the blackout versus delta")
    fig.tight_layout()
    files = _save(fig, folder, "fig13_median_vs_delta")
    plt.close(fig)
    return files


def _draw(tasks: list, jobs: int) -> list[Path]:
    """Run figure tasks, in worker processes when there are several cores (each figure is
    independent; matplotlib's drawing is single-threaded Python)."""
    if jobs > 1 and len(tasks) > 1:
        from joblib import Parallel, delayed

        results = Parallel(n_jobs=min(jobs, len(tasks)), backend="loky")(delayed(f)(*a) for f, a in tasks)
    else:
        results = [f(*a) for f, a in tasks]
    return [p for r in results for p in r]


# ---------------------------------------------------------------- documents
def _md_image(rel: str, title: str) -> str:
    return f"![{title}]({rel})\n"


def write_report(study_folder: str | Path, progress: bool = False, jobs: int = 0) -> ReportResult:
    """Draw every figure and table of one study folder; returns what was written.
    ``jobs``: processes drawing figures (0: every core)."""
    store = StudyStore(study_folder)
    runs, sweep_keys = _load_runs(store)
    out = store.folder / "report"
    figs, tabs = out / "figures", out / "tables"
    for old in (*figs.glob("*"), *tabs.glob("*")) if out.exists() else ():
        old.unlink()
    files: list[Path] = []
    ok = runs[runs.status == "ok"]
    bad = runs[runs.status != "ok"]
    failed = bad[["run_id", "controller", "delta", *sweep_keys, "status", "error"]]
    files += _write_table(failed, tabs, "failed_runs")
    samples = _samples(store, runs, progress)
    summary = summary_table(runs, samples, sweep_keys)
    if not summary.empty:
        files += _write_table(summary, tabs, "summary")
        files += _write_table(inputs_table(runs, sweep_keys), tabs, "inputs")
        comp = paired_comparison(runs, summary, sweep_keys)
        if not comp.empty:
            files += _write_table(comp, tabs, "comparison")
        ptab = paper_table(runs, summary, samples)
        if not ptab.empty:
            files += _write_table(ptab, tabs, "paper")
    else:
        comp = ptab = pd.DataFrame()
    tasks = [(timeseries_figures, (store.folder, runs, figs)), *uncertainty_tasks(runs, samples, summary, figs)]
    figure_files = _draw(tasks, jobs if jobs else (os.cpu_count() or 1))
    files += figure_files

    title = store.folder.name
    message = "" if len(ok) else f"{title}: no run finished ok ({len(bad)} failed or diverged); see the failed-runs table"
    md = [f"# Study `{title}`\n"]
    md.append(f"{len(runs)} runs: " + ", ".join(f"{n} {s}" for s, n in runs.status.value_counts().items()) + ".\n")
    if message:
        md.append(f"**{message}.**\n")
    md.append("Errors are those of the slow task state p_s(q_R, q_F = 0) against the desired one "
              "(the paper's errors); `_actual` channels include the beam deflection. Statistics are "
              "taken over the samples after the control blackout; `tail` is the final window.\n")
    pngs = [p for p in figure_files if p.suffix == ".png"]
    if pngs:
        md.append("## Figures\n")
        for p in pngs:
            md.append(_md_image(f"figures/{p.name}", p.stem))
    sections = [("Comparison with the paper (runs nearest delta = 0)", ptab, "paper"),
                ("Paired comparison NMPC vs SMC", comp, "comparison"),
                ("Summary per run and channel", summary, "summary")]
    for head, df, name in sections:
        if df is not None and not df.empty:
            md.append(f"## {head}\n")
            md.append(f"(also [CSV](tables/{name}.csv), [LaTeX](tables/{name}.tex))\n")
            md.append(df.to_markdown(index=False, floatfmt=".3g") + "\n")
    md.append("## Failed or diverged runs\n")
    md.append((failed.to_markdown(index=False) if len(failed) else "None: every run finished ok.") + "\n")
    report_md = out / "report.md"
    report_md.write_text("\n".join(md))
    files.append(report_md)

    body = [f"<h1>Study {html.escape(title)}</h1>", f"<p>{len(runs)} runs: "
            + ", ".join(f"{n} {html.escape(str(s))}" for s, n in runs.status.value_counts().items()) + "</p>"]
    if message:
        body.append(f"<p><strong>{html.escape(message)}</strong></p>")
    for p in pngs:
        body.append(f'<figure><img src="figures/{p.name}" style="max-width:100%"><figcaption>{p.stem}</figcaption></figure>')
    for head, df, _ in sections:
        if df is not None and not df.empty:
            body.append(f"<h2>{html.escape(head)}</h2>" + df.to_html(index=False, float_format=lambda v: f"{v:.3g}"))
    body.append("<h2>Failed or diverged runs</h2>" + (failed.to_html(index=False) if len(failed) else "<p>None.</p>"))
    index = out / "index.html"
    index.write_text("<!doctype html><html><head><meta charset='utf-8'><title>srfm report: "
                     f"{html.escape(title)}</title><style>body{{font-family:sans-serif;max-width:1100px;margin:auto}}"
                     "table{border-collapse:collapse;font-size:12px}td,th{border:1px solid #ccc;padding:2px 6px}"
                     "</style></head><body>" + "\n".join(body) + "</body></html>")
    files.append(index)
    return ReportResult(out, files, len(ok), len(bad), message)
