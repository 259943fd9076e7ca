"""Reports drawn from the results store alone (never re-simulating).

``srfm report`` writes ``<study>/report/``: ``index.html`` and ``report.md`` (figures and
aggregated tables, in sections: failed runs, comparison with the paper, distributions, sweeps,
worst cases, motion, runs), ``figures/*.png|svg`` and ``tables/*.md|csv|tex`` (the per-run tables
as CSV and Parquet only).

How runs are grouped. A study's runs differ by controller, delta and the values of its
``[sweep]`` keys. Sweep keys of the robot, scenario and impact form the *cell* of a run (every
aggregating figure and table is split by cell, and says which); sweep keys of a controller's
own parameters make *variants* of that controller (``nmpc_lqr[ref_end_effector=0.006]``), shown
side by side like controllers. Delta is shown per value when a study has at most 25 of them,
otherwise (seeded draws) in at most 10 bins of equal counts, labelled by their range.

Scaling. The time series are read one group of runs (cell x variant x delta group) at a time,
only the columns needed, and reduced to what the figures need (quartiles, whiskers, a bounded
sample of outliers; per run its statistics) before the next group: memory is bounded by the
largest group, time grows linearly with the runs.
"""

from __future__ import annotations

import html
import json
import math
import os
import textwrap
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.ticker import Formatter, LogLocator, MaxNLocator, NullLocator

from .errors import StoreError
from .metrics import tail_mask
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
SHIFT_LABELS = {"s_xe": "reference shift, end-effector x", "s_ye": "reference shift, end-effector y"}
INPUTS = (("Fx", "N"), ("Fy", "N"), ("tau_b", "N m"), ("tau_1", "N m"), ("tau_2", "N m"))
KIND_COLORS = {"nmpc_lqr": "#1f77b4", "smc_lqr": "#ff7f0e", "pd": "#2ca02c", "none": "#7f7f7f"}
OTHER_COLOR = "#9467bd"

# what the paper reports without uncertainty (orders of magnitude, after the impact): docs/reproducing.md
PAPER = {
    "e_xb": (1e-6, 1e-3), "e_yb": (1e-6, 1e-3), "e_theta0": (1e-4, 0.02),
    "e_xe": (1e-5, 1e-3), "e_ye": (1e-5, 1e-3), "u1_tip": (1.0, 5.0), "u2_tip": (0.5, 3.0),
}
FLOOR = 1e-12  # log axes: |e| below this is drawn at the floor
MAX_GROUPS_PER_VALUE = 25  # more distinct deltas than this: equal-count bins
DELTA_BINS = 10
MAX_TICKS = 12
OUTLIERS = 24  # drawn per box at most, always the extremes
FIG_NUMBER = {"e_theta0": 6, "e_xb": 7, "e_yb": 8, "e_xe": 9, "e_ye": 10, "u1_tip": 11, "u2_tip": 12}

RUN_COLUMNS = ["run_id", "controller", "kind", "delta", "status", "error", "config_json", "t_reached",
               "effort", *[f"{u}_peak" for u, _ in INPUTS]]


@dataclass
class ReportResult:
    folder: Path
    files: list[Path]
    ok_runs: int
    failed_runs: int
    message: str = ""


def rerun_command(study_folder: Path, run_id: str) -> str:
    """The command that runs one stored case again, prints it and draws its Figs. 2-5."""
    return f"srfm simulate --run {study_folder} {run_id}"


# ---------------------------------------------------------------- reading
def _value_label(v) -> str:
    if isinstance(v, float):
        return "-" if math.isnan(v) else f"{v:g}"
    if np.ndim(v):
        return "[" + ", ".join(f"{x:g}" for x in v) + "]"
    return str(v)


def _param_name(key: str) -> str:
    return key.split(".")[-1]


def _load_runs(store: StudyStore) -> tuple[pd.DataFrame, list[str], list[str]]:
    """The current study's runs with their grouping columns; (runs, cell keys, controller keys)."""
    names = store.runs_columns()
    sweep_keys = [c for c in names if "." in c and c.split(".")[0] in ("robot", "scenario", "impact", "controllers")]
    metric_cols = [c for c in names if c.endswith(("_max", "_median", "_tail_max", "_rms", "_final"))]
    runs = store.runs([*RUN_COLUMNS, *sweep_keys, *metric_cols, *(["in_study"] if "in_study" in names else [])])
    if "in_study" in runs.columns:  # leave out runs of earlier versions of the study file
        runs = runs[runs["in_study"].astype(bool)].drop(columns="in_study").reset_index(drop=True)
    if runs.empty:
        raise StoreError(f"{store.folder}: the run index holds no run of the current study")
    for col in RUN_COLUMNS:
        if col not in runs.columns:
            runs[col] = np.nan
    cell_keys = [k for k in sweep_keys if not k.startswith("controllers.")]
    ctrl_keys = [k for k in sweep_keys if k.startswith("controllers.")]
    for key in sweep_keys:  # list-valued settings (pairs) as their TOML text, so they group and print
        runs[key] = runs[key].map(lambda v: _value_label(v) if np.ndim(v) else v)
    cfg = runs["config_json"].map(json.loads)
    runs["t_resume"] = cfg.map(lambda c: c["impact"]["t"] + c["impact"]["duration"] if c["impact"]["enabled"] else 0.0)
    runs["t_impact"] = cfg.map(lambda c: c["impact"]["t"] if c["impact"]["enabled"] else np.nan)
    runs["blackout"] = cfg.map(lambda c: c["impact"]["duration"] if c["impact"]["enabled"] else 0.0)
    runs["slow_model"] = cfg.map(lambda c: c["controller"].get("slow_model", "-"))
    runs["lqr"] = cfg.map(lambda c: bool(c["controller"].get("lqr", False)))
    runs["fast"] = cfg.map(lambda c: c["controller"].get("fast", "paper") if c["controller"].get("lqr") else "off")
    runs["tail"] = cfg.map(lambda c: c["scenario"]["tail"])
    runs["cell"] = runs.apply(lambda r: ", ".join(f"{k} = {_value_label(r[k])}" for k in cell_keys), axis=1) \
        if cell_keys else ""
    # a controller's own swept parameters make variants of it
    def variant(r) -> str:
        own = [k for k in ctrl_keys if k.split(".")[1] == r.controller]
        return r.controller + ("[" + ", ".join(f"{_param_name(k)}={_value_label(r[k])}" for k in own) + "]"
                               if own else "")
    runs["variant"] = runs.apply(variant, axis=1)
    labels, order = delta_groups(runs["delta"].to_numpy())
    runs["dgroup"] = labels
    runs["dgroup_pos"] = runs["dgroup"].map({g: i for i, g in enumerate(order)})
    return runs, cell_keys, ctrl_keys


def delta_groups(deltas: np.ndarray) -> tuple[list[str], list[str]]:
    """A label per run's delta and the labels in order: each value when there are at most 25,
    else at most 10 bins of (about) equal counts, labelled by their closed range."""
    values = np.unique(deltas)
    if len(values) <= MAX_GROUPS_PER_VALUE:
        order = [f"{v:g}" for v in values]
        return [f"{d:g}" for d in deltas], order
    edges = np.unique(np.quantile(deltas, np.linspace(0.0, 1.0, DELTA_BINS + 1)))
    idx = np.clip(np.searchsorted(edges, deltas, side="right") - 1, 0, len(edges) - 2)
    labels = []
    for i in range(len(edges) - 1):
        inside = deltas[idx == i]
        labels.append(f"[{inside.min():.3g}, {inside.max():.3g}]" if len(inside) else f"[{edges[i]:.3g}, {edges[i + 1]:.3g}]")
    return [labels[i] for i in idx], labels


def _cells(runs: pd.DataFrame) -> list[str]:
    return list(dict.fromkeys(runs["cell"]))


def _variants(runs: pd.DataFrame) -> list[str]:
    return list(dict.fromkeys(runs["variant"]))


def _kind_color(kind: str) -> str:
    return KIND_COLORS.get(kind, OTHER_COLOR)


@dataclass
class Scan:
    """What the figures and tables need of the time series, reduced group by group."""

    per_run: pd.DataFrame  # run_id, channel: median, q1, q3, max, rms, tail_max of |x| (report units)
    boxes: dict  # (cell, variant, dgroup, channel) -> matplotlib boxplot stats of the pooled samples
    samples: dict  # (cell, variant, dgroup, channel) -> number of samples pooled


def scan_timeseries(store: StudyStore | Path, runs: pd.DataFrame, progress=False) -> Scan:
    """Per group of ok runs (cell x variant x delta group): read each run's error channels after
    the blackout, keep its statistics, pool the group's samples into boxplot statistics, and go
    on to the next group with nothing of this one's samples kept."""
    from matplotlib import cbook

    if not isinstance(store, StudyStore):
        store = StudyStore(store)
    cols = ["t", *[c.column for c in CHANNELS]]
    ok = runs[runs.status == "ok"]
    rows = []
    boxes, counts = {}, {}
    groups = list(ok.groupby(["cell", "variant", "dgroup"], sort=False))
    it = groups
    if progress:
        from tqdm import tqdm

        it = tqdm(groups, desc="reading", unit="group", leave=False)
    for (cell, variant, dgroup), grp in it:
        pooled: dict[str, list[np.ndarray]] = {c.column: [] for c in CHANNELS}
        for r in grp.itertuples():
            try:
                data = store.timeseries_arrays(r.run_id, cols)
            except StoreError:
                continue
            t = data["t"]
            m = t >= r.t_resume - 1e-9
            mt = tail_mask(t, r.t_resume, r.tail)
            for c in CHANNELS:
                if c.column not in data or not np.any(m):
                    continue
                x = np.abs(data[c.column][m]) * c.scale
                q1, med, q3 = np.percentile(x, [25, 50, 75])
                xt = np.abs(data[c.column][mt]) * c.scale
                rows.append((r.run_id, c.column, med, q1, q3, float(x.max()), float(np.sqrt(np.mean(x * x))),
                             float(xt.max())))
                pooled[c.column].append(x)
        for c in CHANNELS:
            if not pooled[c.column]:
                continue
            x = np.concatenate(pooled[c.column])
            st = cbook.boxplot_stats(np.maximum(x, FLOOR * c.scale), whis=1.5)[0]
            fl = np.sort(st["fliers"])
            if len(fl) > OUTLIERS:
                fl = fl[np.unique(np.linspace(0, len(fl) - 1, OUTLIERS).round().astype(int))]
            st["fliers"] = fl
            boxes[(cell, variant, dgroup, c.column)] = st
            counts[(cell, variant, dgroup, c.column)] = len(x)
    per_run = pd.DataFrame(rows, columns=["run_id", "channel", "median", "q1", "q3", "max", "rms", "tail_max"])
    return Scan(per_run, boxes, counts)


# ---------------------------------------------------------------- tables
def _write_table(df: pd.DataFrame, folder: Path, name: str, floatfmt: str = ".3g", parquet=False) -> list[Path]:
    folder.mkdir(parents=True, exist_ok=True)
    out = []
    csv = folder / f"{name}.csv"
    df.to_csv(csv, index=False)
    out.append(csv)
    if parquet:
        pq_path = folder / f"{name}.parquet"
        df.to_parquet(pq_path, index=False)
        out.append(pq_path)
    else:
        md, tex = folder / f"{name}.md", folder / f"{name}.tex"
        md.write_text(df.to_markdown(index=False, floatfmt=floatfmt) + "\n")
        tex.write_text(df.to_latex(index=False, float_format=lambda v: format(v, floatfmt), escape=True))
        out += [md, tex]
    return out


def summary_table(runs: pd.DataFrame, scan: Scan, sweep_keys: list[str]) -> pd.DataFrame:
    """Per run (controller, delta, sweep values) and channel: median, quartiles, max, RMS and
    tail max of |x| after the blackout (CSV and Parquet only: one row per run and channel)."""
    if scan.per_run.empty:
        return pd.DataFrame()
    stats = scan.per_run.copy()
    stats["unit"] = stats["channel"].map(lambda c: BY_NAME[c].unit)
    meta = runs.set_index("run_id")[["controller", "variant", "cell", "delta", *sweep_keys]]
    out = stats.join(meta, on="run_id")
    order = {c.column: i for i, c in enumerate(CHANNELS)}
    out["_o"] = out["channel"].map(order)
    out = out.sort_values(["controller", *sweep_keys, "delta", "_o"], kind="stable")
    return out[["run_id", "controller", "variant", "cell", *sweep_keys, "delta", "channel", "unit", "median", "q1", "q3", "max",
                "rms", "tail_max"]]


def aggregate_table(runs: pd.DataFrame, summary: pd.DataFrame) -> pd.DataFrame:
    """Per cell, variant and delta group: the median over the group's runs of each channel's
    median |x| after the blackout, the number of runs (the Markdown and HTML table)."""
    if summary.empty:
        return pd.DataFrame()
    s = summary.join(runs.set_index("run_id")[["dgroup", "dgroup_pos"]], on="run_id")
    piv = s.pivot_table(index=["cell", "variant", "dgroup_pos", "dgroup"], columns="channel", values="median",
                        aggfunc="median", sort=False)
    n = s[s.channel == CHANNELS[0].column].groupby(["cell", "variant", "dgroup_pos", "dgroup"], sort=False).size()
    piv = piv.reindex(columns=[c.column for c in CHANNELS if c.column in piv.columns])
    piv.columns = [f"{c} [{BY_NAME[c].unit}]" for c in piv.columns]
    piv.insert(0, "runs", n)
    out = piv.reset_index().sort_values(["cell", "variant", "dgroup_pos"], kind="stable").drop(columns="dgroup_pos")
    out = out.rename(columns={"dgroup": "delta", "variant": "controller"})
    if not (out["cell"] != "").any():
        out = out.drop(columns="cell")
    return out.reset_index(drop=True)


def inputs_table(runs: pd.DataFrame, sweep_keys: list[str]) -> pd.DataFrame:
    ok = runs[runs.status == "ok"]
    cols = {f"{u}_peak": f"peak {u} [{unit}]" for u, unit in INPUTS}
    out = ok[["run_id", "controller", *sweep_keys, "delta", *cols, "effort"]].rename(columns=cols)
    return out.rename(columns={"effort": "effort [N^2 s + (N m)^2 s]"})


def worst_cases(runs: pd.DataFrame, summary: pd.DataFrame, sweep_keys: list[str], folder: Path) -> pd.DataFrame:
    """Per controller and channel, the study's worst run: the largest max |x| after the blackout
    and the largest max over the tail window, each with its delta, sweep values, run id and the
    command that runs it again."""
    if summary.empty:
        return pd.DataFrame()
    rows = []
    for (controller, channel), g in summary.groupby(["controller", "channel"], sort=False):
        for what, col in (("max after the blackout", "max"), ("max over the tail", "tail_max")):
            w = g.loc[g[col].idxmax()]
            row = {"controller": controller, "channel": channel, "worst by": what, "value": w[col],
                   "unit": BY_NAME[channel].unit, "delta": w["delta"]}
            row.update({k: _value_label(w[k]) for k in sweep_keys})
            row["run_id"] = w["run_id"]
            row["re-run"] = rerun_command(folder, w["run_id"])
            rows.append(row)
    out = pd.DataFrame(rows)
    order = {c.column: i for i, c in enumerate(CHANNELS)}
    return out.sort_values(["controller", "channel"], key=lambda s: s.map(order) if s.name == "channel" else s,
                           kind="stable").reset_index(drop=True)


def controller_pairs(runs: pd.DataFrame) -> list[tuple[str, str]]:
    """(NMPC, SMC) variant names with the same slow model and fast part."""
    info = runs.drop_duplicates("variant").set_index("variant")
    nmpc = [c for c in info.index if info.loc[c, "kind"] == "nmpc_lqr"]
    smc = [c for c in info.index if info.loc[c, "kind"] == "smc_lqr"]
    pairs = []
    for a in nmpc:
        for b in smc:
            same = (info.loc[a, "slow_model"], info.loc[a, "fast"]) == (info.loc[b, "slow_model"], info.loc[b, "fast"])
            own_a = a[len(info.loc[a, "controller"]):]
            own_b = b[len(info.loc[b, "controller"]):]
            if same and own_a == own_b:  # the same swept parameter values (or none)
                pairs.append((a, b))
    return pairs


def paired_comparison(runs, summary, resamples: int = 2000, seed: int = 0) -> pd.DataFrame:
    """Per cell: the ratio SMC / NMPC of the median over runs of each run's median |x|, per
    channel, with a 95% percentile bootstrap interval over the runs paired by delta."""
    if summary.empty:
        return pd.DataFrame()
    rng = np.random.default_rng(seed)
    rows = []
    s = summary
    for cell in _cells(runs):
        sc = s[s.cell == cell]
        for a, b in controller_pairs(runs[runs.cell == cell]):
            for ch in CHANNELS:
                sa = sc[(sc.variant == a) & (sc.channel == ch.column)]
                sb = sc[(sc.variant == b) & (sc.channel == ch.column)]
                m = sa.merge(sb, on="delta", suffixes=("_a", "_b"))
                if m.empty:
                    continue
                xa, xb = m["median_a"].to_numpy(), m["median_b"].to_numpy()
                ratio = float(np.median(xb) / np.median(xa)) if np.median(xa) > 0 else np.inf
                idx = rng.integers(0, len(m), size=(resamples, len(m)))
                with np.errstate(divide="ignore", invalid="ignore"):
                    boot = np.median(xb[idx], axis=1) / np.median(xa[idx], axis=1)
                lo, hi = np.percentile(boot, [2.5, 97.5]) if len(m) > 1 else (ratio, ratio)
                row = {"cell": cell, "nmpc": a, "smc": b, "channel": ch.column, "unit": ch.unit,
                       "nmpc median": float(np.median(xa)), "smc median": float(np.median(xb)),
                       "ratio smc/nmpc": ratio, "ci low": float(lo), "ci high": float(hi), "pairs": len(m)}
                rows.append(row)
    out = pd.DataFrame(rows)
    if len(out) and not (out["cell"] != "").any():
        out = out.drop(columns="cell")
    return out


def _nominal_run(runs: pd.DataFrame, variant: str, cell: str | None = None):
    """The run of ``variant`` nearest delta = 0 (in ``cell``, else the first), ok runs first."""
    sel = runs[runs.variant == variant]
    if cell is not None:
        sel = sel[sel.cell == cell]
    if sel.empty:
        return None
    sel = sel.assign(_d=sel.delta.abs(), _bad=(sel.status != "ok"))
    return sel.sort_values(["_bad", "_d"], kind="stable").iloc[0]


def paper_table(runs: pd.DataFrame, summary: pd.DataFrame) -> pd.DataFrame:
    """The paper's reported magnitudes beside the measured ones of the runs nearest delta = 0 of
    each NMPC/SMC pair, in the first cell (which :func:`paper_table_title` names): median |x|
    after the blackout and max over the tail."""
    rows = []
    cell = _cells(runs)[0]
    pairs = controller_pairs(runs[runs.cell == cell])
    if summary.empty or not pairs:
        return pd.DataFrame()
    for a, b in pairs:
        ra, rb = _nominal_run(runs, a, cell), _nominal_run(runs, b, cell)
        if ra is None or rb is None:
            continue
        notes = [f"{r.variant}: {r.status} ({r.error})" for r in (ra, rb) if r.status != "ok"]
        if notes:  # one row that says why, not a row of blanks per channel
            rows.append({"pair": f"{a} / {b}", "channel": "-", "note": "; ".join(notes)})
            continue
        for ch in CHANNELS:
            if ch.column not in PAPER:
                continue
            pa, pb = PAPER[ch.column]
            row = {"pair": f"{a} / {b}", "channel": ch.column, "unit": ch.unit,
                   "paper NMPC-LQR": pa, "paper SMC-LQR": pb}
            for label, r in (("NMPC", ra), ("SMC", rb)):
                s = summary[(summary.run_id == r.run_id) & (summary.channel == ch.column)]
                row[f"{label} median"] = float(s["median"].iloc[0]) if len(s) else np.nan
                row[f"{label} tail max"] = float(s["tail_max"].iloc[0]) if len(s) else np.nan
            row["note"] = ""
            rows.append(row)
    return pd.DataFrame(rows)


def paper_table_title(runs: pd.DataFrame) -> str:
    """The heading of :func:`paper_table`, naming the cell its runs are taken from."""
    cells = _cells(runs)
    head = "The paper's reported magnitudes beside the runs nearest delta = 0"
    return head + (f", in the cell {cells[0]} (the first of {len(cells)} cells)" if cells[0] else "")


def comparison_digest(comp: pd.DataFrame) -> pd.DataFrame:
    """The paired comparison as the documents show it: a row per pair (and cell), per channel
    the ratio SMC / NMPC with its 95% interval (the long form stays in comparison.csv)."""
    if comp.empty:
        return comp
    keys = [k for k in ("cell", "nmpc", "smc") if k in comp.columns]
    text = comp.assign(value=comp.apply(lambda r: f"{r['ratio smc/nmpc']:.3g} ({r['ci low']:.3g}-{r['ci high']:.3g})",
                                        axis=1))
    out = text.pivot_table(index=keys, columns="channel", values="value", aggfunc="first", sort=False)
    out = out.reindex(columns=[c.column for c in CHANNELS if c.column in out.columns])
    out.insert(0, "pairs", comp.groupby(keys, sort=False)["pairs"].max())
    return out.reset_index()


# ---------------------------------------------------------------- figures
def _setup_matplotlib():
    import matplotlib

    matplotlib.use("Agg")
    import seaborn as sns

    sns.set_theme(style="whitegrid", context="paper", font_scale=1.1)
    matplotlib.rcParams["svg.fonttype"] = "none"  # text stays text in the SVG files (searchable, editable)
    import matplotlib.pyplot as plt

    return plt


FORMATS = ["png"]  # set per figure task by _run_task: png always, svg on request


def _save(fig, folder: Path, name: str) -> list[Path]:
    folder.mkdir(parents=True, exist_ok=True)
    out = []
    for ext in FORMATS:
        path = folder / f"{name}.{ext}"
        fig.savefig(path, dpi=100)
        out.append(path)
    return out


def _plain_label(v: float, digits: int) -> str:
    """``v`` to ``digits`` significant digits as plain text: 0.02, 350, 3.5e-4, 1e-6."""
    if not v > 0:
        return ""
    e = math.floor(math.log10(v) + 1e-9)
    if -2 <= e <= 3:
        return f"{round(v, digits - 1 - e):g}"
    m = round(v / 10.0**e, digits - 1)
    if m >= 10.0:
        m, e = m / 10.0, e + 1
    return f"{m:g}e{e}"


class LogTicks(LogLocator):
    """Log-axis ticks chosen from the view: decades over three decades or more; 1, 2 and 5 per
    decade over one to three; 1, 2, 3, 5, 7 over half a decade to one; below, every integer
    multiple where three of them are in view, else about four evenly spaced round values."""

    def __init__(self):
        super().__init__(base=10.0, numticks=8)

    def tick_values(self, vmin, vmax):
        lo, hi = sorted((vmin, vmax))
        if not (lo > 0 and np.isfinite(hi)):
            return super().tick_values(vmin, vmax)
        span = math.log10(hi / lo)
        if span >= 0.5:  # every such span holds two of these (their largest gap is a factor 3)
            self.set_params(subs=(1.0,) if span >= 3 else (1.0, 2.0, 5.0) if span >= 1 else (1.0, 2.0, 3.0, 5.0, 7.0))
            return super().tick_values(vmin, vmax)
        e = math.floor(math.log10(lo))
        multiples = np.outer([10.0**e, 10.0 ** (e + 1)], np.arange(1.0, 10.0)).ravel()
        if np.count_nonzero((multiples >= lo) & (multiples <= hi)) >= 3:
            return multiples
        return MaxNLocator(nbins=4, steps=[1, 2, 2.5, 5, 10], min_n_ticks=3).tick_values(lo, hi)


class LogLabels(Formatter):
    """Plain tick labels (1e-6, 0.02, 3.5e-4; no mathtext) with the fewest significant digits
    that give each tick in view its own value exactly, so no two labels read alike."""

    MAX_DIGITS = 6

    def __init__(self):
        self.digits = 1

    def set_locs(self, locs):
        super().set_locs(locs)
        lo, hi = sorted(self.axis.get_view_interval()) if self.axis is not None else (0.0, math.inf)
        shown = [v for v in locs if v > 0 and lo * (1 - 1e-9) <= v <= hi * (1 + 1e-9)]
        self.digits = next((d for d in range(1, self.MAX_DIGITS) if all(
            math.isclose(float(_plain_label(v, d)), v, rel_tol=1e-6) for v in shown)), self.MAX_DIGITS)

    def __call__(self, v, pos=None) -> str:
        return _plain_label(v, self.digits)


def _log(ax, axis: str = "y") -> None:
    """A log axis without minor ticks, with ticks chosen from the view (at least two where the
    view allows) and plain labels (1e-6): matplotlib's mathtext labels and minor ticks took most
    of the time of drawing a report's many panels."""
    getattr(ax, f"set_{axis}scale")("log")
    a = getattr(ax, f"{axis}axis")
    a.set_major_locator(LogTicks())
    a.set_minor_locator(NullLocator())
    a.set_major_formatter(LogLabels())


def _thin_ticks(ax, positions, labels, rotation=90):
    """At most MAX_TICKS labelled ticks at a constant step from the first (every k-th value:
    a grid of 21 deltas gets every other one, not labels that bunch where a rounded linspace
    lands on neighbours)."""
    keep = _tick_indices(len(positions))
    ax.set_xticks([positions[i] for i in keep], [labels[i] for i in keep], rotation=rotation, fontsize=7)


def _tick_indices(n: int) -> list[int]:
    step = max(1, math.ceil((n - 1) / (MAX_TICKS - 1))) if n > 1 else 1
    return list(range(0, n, step))


def _mark_impact(ax, run):
    if not np.isnan(run.t_impact):
        ax.axvspan(run.t_impact, run.t_impact + run.blackout, color="0.85", zorder=0, lw=0)
        ax.axvline(run.t_impact, color="tab:red", lw=0.8, ls="--", zorder=1)


def _panel_groups(chosen: list) -> list[tuple[str, list]]:
    """The nominal runs grouped into comparable panels: same slow model and fast part."""
    groups: dict[str, list] = {}
    for r in chosen:
        fast = {"off": "no fast part", "paper": "paper's fast part", "reference": "reference shift"}.get(r.fast, r.fast)
        key = f"slow model {r.slow_model}, {fast}" if r.kind != "none" else "no control"
        groups.setdefault(key, []).append(r)
    return list(groups.items())


def _styles(runs_in_panel: list) -> dict:
    """Colour per controller kind; line style tells variants of one kind apart."""
    dashes = ["-", "--", ":", "-."]
    seen: dict[str, int] = {}
    out = {}
    for r in runs_in_panel:
        i = seen.get(r.kind, 0)
        seen[r.kind] = i + 1
        out[r.run_id] = (_kind_color(r.kind), dashes[i % len(dashes)])
    return out


def timeseries_tasks(store_folder: Path, runs: pd.DataFrame, folder: Path) -> list:
    """Figs. 2-5 analogues for the run of each variant nearest delta = 0 in the first cell, one
    panel per group of comparable controllers (same slow model and fast part)."""
    cell = _cells(runs)[0]
    chosen = [r for v in _variants(runs) if (r := _nominal_run(runs, v, cell)) is not None
              and r.status in ("ok", "diverged", "stiff")]
    if not chosen:
        return []
    return [(timeseries_figures, (store_folder, chosen, cell, folder))]


def _label(r) -> str:
    extra = "" if r.status == "ok" else f" ({r.status})"
    return f"{r.variant}{extra}"


def timeseries_figures(store_folder: Path, chosen: list, cell: str, folder: Path) -> list[Path]:
    store = StudyStore(store_folder)
    data = {}
    for r in chosen:
        try:
            data[r.run_id] = store.timeseries(r.run_id)
        except StoreError:
            continue
    return draw_timeseries(data, [r for r in chosen if r.run_id in data], cell, folder)


def draw_timeseries(data: dict, chosen: list, cell: str, folder: Path, where: str | None = None) -> list[Path]:
    """Figs. 2-5 of the runs ``chosen`` (rows with run_id, variant, kind, slow_model, fast,
    status, t_impact, blackout) from their time series ``data`` (run id -> DataFrame)."""
    if not chosen:
        return []
    plt = _setup_matplotlib()
    panels = _panel_groups(chosen)
    files = []
    if where is None:
        where = f" - runs nearest delta = 0{'; ' + cell if cell else ''}"

    # Fig 2: end-effector path, one panel per group
    ncol = min(3, len(panels))
    nrow = math.ceil(len(panels) / ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(5.2 * ncol, 4.6 * nrow), squeeze=False, layout="constrained")
    for ax, (title, rs) in zip(axes.flat, panels, strict=False):
        sty = _styles(rs)
        first = data[rs[0].run_id]
        ax.plot(first.xe_d, first.ye_d, color="k", lw=2.0, ls="--", label="desired", zorder=5)
        for r in rs:
            ts = data[r.run_id]
            col, ls = sty[r.run_id]
            ax.plot(ts.xe, ts.ye, color=col, lw=1.2, ls=ls, label=f"{_label(r)}, actual")
            ax.plot(ts.xe_rigid, ts.ye_rigid, color=col, lw=0.8, ls=":", alpha=0.8, label=f"{r.variant}, slow (q_F = 0)")
        ax.set(xlabel="x [m]", ylabel="y [m]")
        ax.set_title(title, fontsize=9)
        ax.set_aspect("equal", adjustable="datalim")
        ax.legend(fontsize=6, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    for ax in axes.flat[len(panels):]:
        ax.set_visible(False)
    fig.suptitle("End-effector path (Fig. 2 analogue)" + where, fontsize=10)
    files += _save(fig, folder, "fig02_end_effector_path")
    plt.close(fig)

    def error_grid(channels, name, title, log=True, inputs=False):
        fig, axes = plt.subplots(len(panels), len(channels), figsize=(3.6 * len(channels) + 2.2, 2.3 * len(panels) + 0.9),
                                 sharex=True, squeeze=False, layout="constrained")
        for i, (ptitle, rs) in enumerate(panels):
            sty = _styles(rs)
            for j, ch in enumerate(channels):
                ax = axes[i, j]
                c = BY_NAME.get(ch)
                unit = dict(INPUTS).get(ch, c.unit if c else ("m" if ch.startswith("s_") else ""))
                peak = 1.0
                for r in rs:
                    ts = data[r.run_id]
                    y = ts[ch].to_numpy() * (c.scale if c else 1.0)
                    col, ls = sty[r.run_id]
                    if log:
                        ax.plot(ts.t, np.maximum(np.abs(y), FLOOR), color=col, ls=ls, lw=0.9, label=_label(r))
                    else:
                        ax.plot(ts.t, y, color=col, ls=ls, lw=0.9, label=_label(r))
                    peak = max(peak, float(np.nanmax(np.abs(y))) if len(y) else 1.0)
                if log:
                    _log(ax)
                if inputs:  # linear within +-lt (a power of ten), decades beyond
                    lt = 10.0 ** math.floor(math.log10(max(1e-3, 1e-4 * peak)))
                    ax.set_yscale("symlog", linthresh=lt, linscale=0.6)
                _mark_impact(ax, rs[0])
                if i == 0:
                    heading = c.label if c else SHIFT_LABELS.get(ch, ch)
                    ax.set_title(heading + (f" [{unit}]" if unit else ""), fontsize=8)
                if j == 0:
                    ax.set_ylabel(ptitle.replace(", ", ",\n"), fontsize=7)
            axes[i, -1].legend(fontsize=6, loc="upper left", bbox_to_anchor=(1.02, 1.0))
        for ax in axes[-1]:
            ax.set_xlabel("t [s]", fontsize=8)
        fig.suptitle(title + where + "\n(red: impact, grey: control blackout" + ("; |x| on log axes)" if log else ")"),
                     fontsize=10)
        out = _save(fig, folder, name)
        plt.close(fig)
        return out

    files += error_grid(["e_xb", "e_yb", "e_theta0"], "fig03_base_errors", "Base tracking errors (Fig. 3 analogue)")
    files += error_grid(["e_xe", "e_ye", "e_xe_actual", "e_ye_actual"], "fig04a_end_effector_errors",
                        "End-effector errors, slow (q_F = 0) and actual (Fig. 4a analogue)")
    files += error_grid(["u1_tip", "u2_tip", "s_xe", "s_ye"] if "s_xe" in data[chosen[0].run_id] else
                        ["u1_tip", "u2_tip"], "fig04b_tip_deflections",
                        "Tip deflections and the reference shift of the fast part (Fig. 4b analogue)", log=False)
    files += error_grid([u for u, _ in INPUTS], "fig05_inputs", "Control inputs, symmetric log scale (Fig. 5 analogue)",
                        log=False, inputs=True)
    return files


def distribution_tasks(runs: pd.DataFrame, scan: Scan, summary: pd.DataFrame, folder: Path) -> list:
    """The boxplot figures (Figs. 6-12 analogues) and the medians against delta."""
    if not scan.boxes:
        return []
    cells, variants = _cells(runs), _variants(runs)
    order = list(runs.drop_duplicates("dgroup").sort_values("dgroup_pos")["dgroup"])
    kinds = runs.drop_duplicates("variant").set_index("variant")["kind"].to_dict()
    tasks = []
    for ch in CHANNELS:
        sub = {k[:3]: v for k, v in scan.boxes.items() if k[3] == ch.column}
        if sub:
            tasks.append((boxplot_figure, (ch, cells, variants, order, kinds, sub, folder)))
    if not summary.empty:
        s = summary.join(runs.set_index("run_id")[["dgroup", "dgroup_pos"]], on="run_id")
        tasks.append((median_figure, (s[["variant", "cell", "delta", "channel", "median"]], kinds, cells,
                                      runs.delta.nunique() > MAX_GROUPS_PER_VALUE, folder)))
    return tasks


BOX_PANELS = 12  # cells (panels) per boxplot figure at most; more cells, more figures
PAGE_WIDTH = 30.0  # [in] the widest grid of panels


def _wrapped(text: str, width_in: float, fontsize: float) -> str:
    """``text`` broken into lines that fit ``width_in`` inches at ``fontsize`` points (a glyph
    taken as 0.6 em wide on average, which DejaVu Sans's lower case stays under)."""
    per_line = max(20, int(width_in * 72 / (0.6 * fontsize)))
    return "\n".join(textwrap.fill(line, per_line) for line in text.split("\n"))


def panel_grid(n: int, panel_w: float, panel_h: float) -> tuple[int, int]:
    """(rows, columns) for ``n`` panels of ``panel_w`` x ``panel_h`` inches: the grid about as
    tall as wide, at most PAGE_WIDTH wide."""
    ncol = max(1, min(n, int(PAGE_WIDTH // panel_w), math.ceil(math.sqrt(n * panel_h / panel_w))))
    return math.ceil(n / ncol), ncol


def _pages(items: list, per_page: int) -> list[list]:
    """``items`` in the fewest pages of at most ``per_page``, the pages of about equal size."""
    count = max(1, math.ceil(len(items) / per_page))
    size = max(1, math.ceil(len(items) / count))
    return [items[i:i + size] for i in range(0, len(items), size)] or [[]]


def _page_stem(stem: str, k: int) -> str:
    return stem if k == 0 else f"{stem}_part{k + 1:02d}"


def boxplot_figure(ch: Channel, cells, variants, order, kinds, boxes, folder: Path) -> list[Path]:
    """One channel after the blackout: a panel per cell, the controllers side by side at each
    delta group (Figs. 6-12); the panels in a grid about as tall as wide, at most BOX_PANELS to
    a figure (``fig07_box_e_xb``, then ``fig07_box_e_xb_part02``, ...)."""
    plt = _setup_matplotlib()
    n = FIG_NUMBER.get(ch.column)
    stem = f"fig{n:02d}_box_{ch.column}" if n else f"fig{9 if 'xe' in ch.column else 10:02d}b_box_{ch.column}"
    heading = (f"{ch.label} after the blackout, per delta (plant masses and inertias x (1 + delta))"
               + (f" - Fig. {n} analogue" if n else "") + "\nbox: quartiles of the pooled samples, black line: "
               f"median, whiskers: 1.5 IQR, dots: outliers (at most {OUTLIERS} drawn)")
    pages = _pages(list(cells), BOX_PANELS)
    files, first = [], 1
    for k, page in enumerate(pages):
        fig = _box_page(plt, ch, page, variants, order, kinds, boxes)
        where = f"\ncells {first}-{first + len(page) - 1} of {len(cells)}, figure {k + 1} of {len(pages)}" \
            if len(pages) > 1 else ""
        fig.suptitle(_wrapped(heading + where, fig.get_figwidth() - 0.4, 9), fontsize=9)
        files += _save(fig, folder, _page_stem(stem, k))
        plt.close(fig)
        first += len(page)
    return files


def _box_page(plt, ch: Channel, cells, variants, order, kinds, boxes):
    """The boxplot panels of ``cells`` in a grid, one legend for the figure."""
    per_group = max(1, len(variants))
    panel_w = min(14.0, max(4.5, 0.35 * len(order) * per_group + 1.2))
    nrow, ncol = panel_grid(len(cells), panel_w, 3.2)
    fig, axes = plt.subplots(nrow, ncol, figsize=(panel_w * ncol + 2.5, 3.2 * nrow + 1.4), squeeze=False, sharey=True,
                             layout="constrained")
    handles = {}
    for ax, cell in zip(axes.flat, cells, strict=False):
        handles.update(_box_panel(ax, cell, variants, order, kinds, boxes))
        ax.set_ylabel(f"|{ch.column}| [{ch.unit}]")
        ax.set_title(_wrapped(cell or "all runs", panel_w - 0.8, 9), fontsize=9, loc="left")
    for ax in axes.flat[len(cells):]:
        ax.set_visible(False)
    if handles:
        fig.legend(handles.values(), handles.keys(), fontsize=6, loc="outside right upper")
    return fig


def _box_panel(ax, cell: str, variants, order, kinds, boxes) -> dict:
    """One cell's boxes, the variants side by side at each delta group; returns a legend handle
    per variant drawn."""
    per_group = max(1, len(variants))
    width = 0.8 / per_group
    ng = len(order)
    handles = {}
    for j, v in enumerate(variants):
        stats, pos = [], []
        for i, g in enumerate(order):
            st = boxes.get((cell, v, g))
            if st is not None:
                stats.append(st)
                pos.append(i + (j - (per_group - 1) / 2) * width)
        if not stats:
            continue
        col = _kind_color(kinds.get(v, ""))
        b = ax.bxp(stats, positions=pos, widths=width * 0.85, patch_artist=True, showfliers=True,
                   boxprops={"facecolor": col, "alpha": 0.75, "linewidth": 0.6},
                   medianprops={"color": "k", "linewidth": 1.0},
                   flierprops={"marker": ".", "markersize": 2.5, "markerfacecolor": col, "markeredgecolor": "none"})
        handles[v] = b["boxes"][0]
    _log(ax)
    if ng > 1:
        _thin_ticks(ax, list(range(ng)), order)
        ax.set_xlabel("delta" + (" (bins of equal counts)" if order and order[0].startswith("[") else ""))
    else:
        ax.set_xticks([])
    ax.set_xlim(-0.6, ng - 0.4)
    return handles


def _running_median(x: np.ndarray, y: np.ndarray, window: int) -> tuple[np.ndarray, np.ndarray]:
    o = np.argsort(x)
    xs, ys = x[o], y[o]
    if len(xs) < window:
        return xs, ys
    med = np.array([np.median(ys[max(0, i - window // 2): i + window // 2 + 1]) for i in range(len(xs))])
    return xs, med


def median_figure(s: pd.DataFrame, kinds: dict, cells: list, continuous: bool, folder: Path) -> list[Path]:
    """Each run's median error after the blackout against delta, per controller; a running
    median through the points of seeded draws. Line style per cell."""
    plt = _setup_matplotlib()
    fig, axes = plt.subplots(3, 3, figsize=(13, 9.5), sharex=True, layout="constrained")
    dashes = ["-", "--", ":", "-."]
    for ax, ch in zip(axes.flat, CHANNELS, strict=True):
        sub = s[s.channel == ch.column]
        for (v, cell), grp in sub.groupby(["variant", "cell"], sort=False):
            col = _kind_color(kinds.get(v, ""))
            ls = dashes[cells.index(cell) % len(dashes)]
            label = v + (f" ({cell})" if cell else "")
            x, y = grp["delta"].to_numpy(), np.maximum(grp["median"].to_numpy(), FLOOR)
            if continuous:
                ax.scatter(x, y, s=5, color=col, alpha=0.4)
                xs, med = _running_median(x, y, max(5, len(x) // 10))
                ax.plot(xs, med, color=col, ls=ls, lw=1.2, label=label)
            else:
                med = grp.groupby("delta")["median"].median()
                ax.plot(med.index, np.maximum(med.to_numpy(), FLOOR), color=col, ls=ls, marker="o", ms=2.5, lw=1,
                        label=label)
        _log(ax)
        ax.set_title(ch.label, fontsize=9, loc="left")
        ax.set_ylabel(f"median |{ch.column}| [{ch.unit}]", fontsize=8)
    for ax in axes[-1]:
        ax.set_xlabel("delta")
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, fontsize=7, loc="outside right center")
    fig.suptitle("Median error after the blackout versus delta" + (" (dots: runs; lines: running median)"
                                                                   if continuous else ""))
    files = _save(fig, folder, "fig13_median_vs_delta")
    plt.close(fig)
    return files


def sweep_tasks(runs: pd.DataFrame, summary: pd.DataFrame, cell_keys: list[str], ctrl_keys: list[str],
                folder: Path) -> list:
    """For each swept setting, the medians against its value; for swept controller weights, the
    trade-off between rigid error and the deflection left at the end."""
    if summary.empty:
        return []
    tasks = []
    s = summary.join(runs.set_index("run_id")[["kind"]], on="run_id")  # summary has the cell and sweep values
    params = {}
    for k in ctrl_keys:  # the same parameter swept for several controllers is one axis
        params.setdefault(_param_name(k), []).append(k)
    axes = [(k, [k]) for k in cell_keys] + [(f"{p} (controller parameter)", ks) for p, ks in params.items()]
    for i, (label, keys) in enumerate(axes):
        x = s[keys].bfill(axis=1).iloc[:, 0]  # a run has a value for its own controller's key only
        others = [k for k in cell_keys if k not in keys]
        d = s.assign(_x=x)[["controller", "kind", "_x", "channel", "median", "q1", "q3", *others]]
        d = d[d["_x"].notna()]
        tasks.append((sweep_figure, (label, d, others, f"fig14_{i + 1}_sweep_{_slug(label)}", folder)))
    if ctrl_keys:
        runs_ok = runs[runs.status == "ok"]
        tasks.append((tradeoff_figure, (runs_ok[["variant", "controller", "kind", "cell", *ctrl_keys, "e_xb_median",
                                                 "e_theta0_median", "e_xe_median", "u1_tip_tail_max",
                                                 "u2_tip_tail_max"]].copy(), ctrl_keys, folder)))
    return tasks


def _slug(text: str) -> str:
    return "".join(c if c.isalnum() else "_" for c in text.split(" (")[0]).strip("_")


def _vector(text) -> np.ndarray | None:
    """A list-valued setting from its label ("[-0.4, 0.4]"), else None."""
    if not (isinstance(text, str) and text.startswith("[") and text.endswith("]")):
        return None
    try:
        return np.array([float(x) for x in text[1:-1].split(",")])
    except ValueError:
        return None


def sweep_order(values) -> list:
    """The distinct swept values in the order they are drawn: numbers ascending; vectors (a
    list-valued setting such as impact.velocity, labelled "[-0.4, 0.4]") by their norm, then
    component by component; any other text in the order found."""
    distinct = list(dict.fromkeys(values))
    if pd.to_numeric(pd.Series(distinct, dtype=object), errors="coerce").notna().all():
        return sorted(distinct, key=float)
    vectors = [_vector(v) for v in distinct]
    if all(v is not None for v in vectors):
        keyed = sorted(zip(distinct, vectors, strict=True), key=lambda p: (float(np.linalg.norm(p[1])), tuple(p[1])))
        return [label for label, _ in keyed]
    return distinct


def _count_text(n: pd.Series) -> str:
    return f"{n.min()}" if n.min() == n.max() else f"{n.min()}-{n.max()}"


def sweep_spread(agg) -> tuple[pd.Series, pd.Series, str]:
    """The spread drawn about a controller's medians at each swept value, and what it spans:
    with four runs or more at a value, the interquartile range of the runs' medians (over
    delta); with fewer, the median over the runs of each run's interquartile range over time."""
    n = agg.size()
    if n.max() >= 4:
        return agg["median"].quantile(0.25), agg["median"].quantile(0.75), \
            f"interquartile range over delta ({_count_text(n)} runs)"
    what = "one run" if n.max() == 1 else f"median of {_count_text(n)} runs"
    return agg["q1"].median(), agg["q3"].median(), f"interquartile range over time ({what})"


SWEEP_ROWS = 4  # panel rows (combinations of the other cell keys) per sweep figure; more rows, more figures


def sweep_figure(label: str, d: pd.DataFrame, others: list[str], stem: str, folder: Path) -> list[Path]:
    """Each channel's median against the swept value, one line per controller (markers and bars
    on a categorical axis where the values are not numbers), with the spread of
    :func:`sweep_spread`; the combinations of the other cell keys as panel rows, at most
    SWEEP_ROWS to a figure (``stem``, then ``stem_part02``, ...), every one drawn."""
    plt = _setup_matplotlib()
    combos = list(dict.fromkeys(tuple(r) for r in d[others].astype(str).itertuples(index=False))) if others else [()]
    pages = _pages(combos, SWEEP_ROWS)
    files, first = [], 1
    for k, page in enumerate(pages):
        fig = _sweep_page(plt, label, d, others, page)
        if len(pages) > 1:
            fig.suptitle(fig.get_suptitle() + f"\npanel rows {first}-{first + len(page) - 1} of {len(combos)} "
                         f"(combinations of {', '.join(others)}), figure {k + 1} of {len(pages)}", fontsize=10)
        files += _save(fig, folder, _page_stem(stem, k))
        plt.close(fig)
        first += len(page)
    return files


def _sweep_page(plt, label: str, d: pd.DataFrame, others: list[str], combos: list[tuple]):
    numeric = pd.to_numeric(d["_x"], errors="coerce").notna().all()
    order = [] if numeric else sweep_order(d["_x"].astype(str))
    fig, axes = plt.subplots(len(combos), len(CHANNELS), figsize=(2.6 * len(CHANNELS), 2.4 * len(combos) + 1.0),
                             squeeze=False, sharex=True, layout="constrained")
    controllers = list(dict.fromkeys(d["controller"]))
    for i, combo in enumerate(combos):
        sel = d
        for k, v in zip(others, combo, strict=True):
            sel = sel[sel[k].astype(str) == v]
        for j, ch in enumerate(CHANNELS):
            ax = axes[i, j]
            sub = sel[sel.channel == ch.column]
            for controller, g in sub.groupby("controller", sort=False):
                col = _kind_color(g["kind"].iloc[0])
                agg = g.assign(_xs=g["_x"].astype(float) if numeric else g["_x"].astype(str)).groupby("_xs")
                med = agg["median"].median()
                lo, hi, spans = sweep_spread(agg)
                if numeric:
                    xv = med.index.to_numpy()
                    ax.plot(xv, np.maximum(med.to_numpy(), FLOOR), color=col, marker="o", ms=3, lw=1, label=controller)
                    ax.fill_between(xv, np.maximum(lo.to_numpy(), FLOOR), np.maximum(hi.to_numpy(), FLOOR), color=col,
                                    alpha=0.2, lw=0, label=f"{controller}: {spans}")
                else:  # categories: no line between them, the controllers side by side at each
                    at = [order.index(x) for x in med.index]
                    xv = np.array(at) + 0.12 * (controllers.index(controller) - (len(controllers) - 1) / 2)
                    y, ylo, yhi = (np.maximum(x.reindex(med.index).to_numpy(), FLOOR) for x in (med, lo, hi))
                    ax.errorbar(xv, y, yerr=[y - np.minimum(ylo, y), np.maximum(yhi, y) - y], color=col, marker="o",
                                ms=3, ls="none", elinewidth=0.8, capsize=2, label=f"{controller} (bar: {spans})")
            _log(ax)
            if not numeric:
                _thin_ticks(ax, list(range(len(order))), list(order), rotation=45)
                ax.set_xlim(-0.5, len(order) - 0.5)
            elif (d["_x"].astype(float) > 0).all() and d["_x"].astype(float).max() / d["_x"].astype(float).min() > 20:
                _log(ax, "x")
            if i == 0:
                ax.set_title(f"{ch.label} [{ch.unit}]", fontsize=7)
            if j == 0:
                ax.set_ylabel(", ".join(f"{k} = {v}" for k, v in zip(others, combo, strict=True)) or "median",
                              fontsize=7)
        axes[i, -1].legend(fontsize=6, loc="upper left", bbox_to_anchor=(1.02, 1.0))
    for ax in axes[-1]:
        ax.set_xlabel(label, fontsize=7)
    spread = "band" if numeric else "bar"
    fig.suptitle(f"Median error after the blackout against {label} ({spread}: interquartile range, over what the "
                 "legend says)", fontsize=10)
    return fig


def tradeoff_figure(r: pd.DataFrame, ctrl_keys: list[str], folder: Path) -> list[Path]:
    """Rigid error against the tip deflection left over the tail window, one point per run, one
    colour per controller: the Pareto view of what damping the beams costs."""
    plt = _setup_matplotlib()
    r = r.assign(deflection=1e3 * np.maximum(r["u1_tip_tail_max"], r["u2_tip_tail_max"]))
    panels = (("e_xb_median", "median |e_xb| [m]", 1.0), ("e_theta0_median", "median |e_theta0| [deg]", DEG),
              ("e_xe_median", "median |e_xe| (slow) [m]", 1.0))
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.6), layout="constrained")
    markers = ["o", "s", "^", "D", "v", "P"]
    cells = list(dict.fromkeys(r["cell"]))
    for ax, (col, label, scale) in zip(axes, panels, strict=True):
        for (controller, cell), g in r.groupby(["controller", "cell"], sort=False):
            own = [k for k in ctrl_keys if k.split(".")[1] == controller]
            g = g.sort_values(own) if own else g  # along the swept weight
            c = _kind_color(g["kind"].iloc[0])
            mk = markers[cells.index(cell) % len(markers)]
            ax.plot(g["deflection"], np.maximum(g[col] * scale, FLOOR), ls="-", lw=0.6, color=c, marker=mk, ms=5,
                    label=controller + (f" ({cell})" if cell else ""))
            for _, row in g.iterrows():
                text = ",".join(_value_label(row[k]) for k in own)
                ax.annotate(text, (row["deflection"], max(row[col] * scale, FLOOR)), fontsize=5,
                            xytext=(3, 3), textcoords="offset points")
        _log(ax)
        ax.set(xlabel="tip deflection, max over the tail window [mm]", ylabel=label)
    axes[-1].legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1.0))
    params = ", ".join(dict.fromkeys(_param_name(k) for k in ctrl_keys))
    fig.suptitle(f"What damping costs: rigid error against the deflection left (labels: {params})", fontsize=10)
    files = _save(fig, folder, "fig15_tradeoff")
    plt.close(fig)
    return files


def motion_tasks(store_folder: Path, runs: pd.DataFrame, folder: Path) -> list:
    cell = _cells(runs)[0]
    chosen = [r for v in _variants(runs) if (r := _nominal_run(runs, v, cell)) is not None and r.status == "ok"]
    return [(strobe_figure, (store_folder, chosen, folder))] if chosen else []


def strobe_figure(store_folder: Path, chosen: list, folder: Path, exaggerate: float = 1.0) -> list[Path]:
    """The robot drawn at a few instants (start, impact, end of the blackout, middle, end) for
    the run of each controller nearest delta = 0: the base as a box, each link along its
    deflected shape, hub, payload, the object before and after the capture; one time label per
    place (instants drawn on top of each other share it) and the object in the legend."""
    from . import motion

    plt = _setup_matplotlib()
    store = StudyStore(store_folder)
    ncol = min(3, len(chosen))
    nrow = math.ceil(len(chosen) / ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(5.0 * ncol, 4.8 * nrow), squeeze=False, layout="constrained")
    scenes = []
    for ax, r in zip(axes.flat, chosen, strict=False):
        scene = motion.Scene.from_store(store, r.run_id, exaggerate=exaggerate)
        motion.draw_strobe(ax, scene)
        _legend_with_object(ax, scene)
        ax.set_title(r.variant + f" (delta = {r.delta:g})", fontsize=9)
        scenes.append(scene)
    for ax in axes.flat[len(chosen):]:
        ax.set_visible(False)
    fig.suptitle("The motion: the robot at the instants marked (darker: later)"
                 + (f"; deflections x {exaggerate:g}" if exaggerate != 1 else "; deflections to scale"), fontsize=10)
    fig.canvas.draw()  # the layout settled: the time labels are placed where they will be drawn
    for ax, scene in zip(axes.flat, scenes, strict=False):
        time_labels(ax, scene)
    files = _save(fig, folder, "fig16_motion")
    plt.close(fig)
    return files


def _legend_with_object(ax, scene) -> None:
    """The strobe's legend with an entry for the object (its circle far out is where it starts)."""
    from matplotlib.lines import Line2D

    handles, labels = ax.get_legend_handles_labels()
    if scene.capture_point is not None:
        handles.append(Line2D([], [], ls="none", marker="o", ms=7, color="tab:red", mfc="none"))
        labels.append("object: flying in from its start, carried from the capture")
    ax.legend(handles, labels, fontsize=6, loc="lower left")


def time_labels(ax, scene) -> list:
    """The strobe's time labels at the payload, one per place: an instant whose label would
    overlap one already placed joins it ("5.0, 5.3 s"). Replaces the labels of
    ``motion.draw_strobe``; call it once the figure's layout is settled (after a draw)."""
    for text in list(ax.texts):
        text.remove()
    renderer = ax.figure.canvas.get_renderer()
    placed: list[tuple] = []  # (annotation, times)
    for i in scene.instants():
        t = float(scene.t[i])
        ann = ax.annotate(f"{t:.1f} s", scene.pose(i).payload, fontsize=6, xytext=(4, -8), textcoords="offset points")
        ann.set_in_layout(False)
        box = ann.get_window_extent(renderer)
        hit = next((p for p in placed if p[0].get_window_extent(renderer).overlaps(box)), None)
        if hit is None:
            placed.append((ann, [t]))
            continue
        ann.remove()
        hit[1].append(t)
        hit[0].set_text(", ".join(f"{x:.1f}" for x in hit[1]) + " s")
    return [a for a, _ in placed]


def _run_task(f, args, formats: list[str]) -> list[Path]:
    FORMATS[:] = formats
    return f(*args)


class _Pool:
    """Figure tasks and the time-series scan on worker processes (loky's process pool, its own:
    joblib's reusable one is joblib's) when there are several cores, inline otherwise:
    matplotlib's drawing is single-threaded Python, and every figure and every group of runs is
    independent."""

    def __init__(self, jobs: int, formats: list[str]):
        self.formats = formats
        self.executor = None
        if jobs > 1:
            from joblib.externals.loky import ProcessPoolExecutor

            self.executor = ProcessPoolExecutor(max_workers=jobs)
        self.jobs = jobs

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        if self.executor is not None:
            self.executor.shutdown(wait=True)

    def submit(self, f, *args):
        if self.executor is None:
            value = f(*args)
            return _Done(value)
        return self.executor.submit(f, *args)

    def figures(self, tasks: list) -> list:
        return [self.submit(_run_task, f, a, self.formats) for f, a in tasks]

    def scan(self, store: StudyStore, runs: pd.DataFrame, progress) -> Scan:
        """The scan of :func:`scan_timeseries`, its groups split between the workers."""
        ok = runs[runs.status == "ok"]
        keys = list(ok.groupby(["cell", "variant", "dgroup"], sort=False).groups)
        if self.executor is None or len(keys) < 2:
            return scan_timeseries(store, runs, progress)
        chunks = [keys[i:: 2 * self.jobs] for i in range(min(len(keys), 2 * self.jobs))]
        index = ok.set_index(["cell", "variant", "dgroup"]).index
        parts = [self.submit(scan_timeseries, store.folder, ok[index.isin(chunk)], False) for chunk in chunks]
        scans = [p.result() for p in parts]
        return Scan(pd.concat([s.per_run for s in scans], ignore_index=True),
                    {k: v for s in scans for k, v in s.boxes.items()},
                    {k: v for s in scans for k, v in s.samples.items()})


class _Done:
    def __init__(self, value):
        self.value = value

    def result(self):
        return self.value


# ---------------------------------------------------------------- documents
SECTIONS = (("failed", "Failed runs"), ("paper", "Comparison with the paper"), ("distributions", "Distributions"),
            ("sweeps", "Sweeps and trade-offs"), ("worst", "Worst cases"), ("motion", "Motion"), ("runs", "Runs"))


def _section_of(name: str) -> str:
    if name.startswith(("fig02", "fig03", "fig04", "fig05")):
        return "paper"
    if name.startswith(("fig14", "fig15")):
        return "sweeps"
    if name.startswith("fig16"):
        return "motion"
    return "distributions"


def write_report(study_folder: str | Path, progress: bool = False, jobs: int = 0, svg: bool = False) -> ReportResult:
    """Draw every figure and table of one study folder; returns what was written.
    ``jobs``: processes drawing figures (0: every core); ``svg``: every figure as SVG too."""
    store = StudyStore(study_folder)
    runs, cell_keys, ctrl_keys = _load_runs(store)
    sweep_keys = [*cell_keys, *ctrl_keys]
    out = store.folder / "report"
    figs, tabs = out / "figures", out / "tables"
    for old in (*figs.glob("*"), *tabs.glob("*")) if out.exists() else ():
        old.unlink()
    files: list[Path] = []
    ok = runs[runs.status == "ok"]
    bad = runs[runs.status != "ok"]
    # unexpected errors first: they are defects of srfm, not results
    bad = bad.assign(_e=(bad.status != "error")).sort_values(["_e", "status"], kind="stable").drop(columns="_e")
    failed = bad[["run_id", "controller", "delta", *sweep_keys, "status", "error"]]
    files += _write_table(failed, tabs, "failed_runs")
    with _Pool(jobs if jobs else (os.cpu_count() or 1), ["png", "svg"] if svg else ["png"]) as pool:
        # the figures that need no statistics are drawn while the workers scan the time series
        early = pool.figures([*timeseries_tasks(store.folder, runs, figs), *motion_tasks(store.folder, runs, figs)])
        scan = pool.scan(store, runs, progress)
        summary = summary_table(runs, scan, sweep_keys)
        late = pool.figures([*distribution_tasks(runs, scan, summary, figs),
                             *sweep_tasks(runs, summary, cell_keys, ctrl_keys, figs)])
        tables: dict[str, pd.DataFrame] = {}
        if not summary.empty:
            files += _write_table(summary, tabs, "summary", parquet=True)
            files += _write_table(inputs_table(runs, sweep_keys), tabs, "inputs", parquet=True)
            tables["aggregate"] = aggregate_table(runs, summary)
            tables["comparison"] = paired_comparison(runs, summary)
            tables["paper"] = paper_table(runs, summary)
            tables["worst_cases"] = worst_cases(runs, summary, sweep_keys, store.folder)
            for name, df in tables.items():
                if not df.empty:
                    files += _write_table(df, tabs, name)
            tables["comparison"] = comparison_digest(tables["comparison"])
        figure_files = [p for future in (*early, *late) for p in future.result()]
        files += figure_files
    pngs = sorted((p for p in figure_files if p.suffix == ".png"), key=lambda p: p.name)

    title = store.folder.name
    message = "" if len(ok) else f"{title}: no run finished ok ({len(bad)} failed or diverged); see the failed-runs table"
    counts = ", ".join(f"{n} {s}" for s, n in runs.status.value_counts().items())
    intro = ("Errors are those of the slow task state p_s(q_R, q_F = 0) against the desired one (the paper's "
             "errors); `_actual` channels include the beam deflection. Statistics are taken over the samples after "
             "the control blackout; the tail window is the last `scenario.tail` seconds of that record.")
    grouping = (f"Cells (sweep values): {', '.join(cell_keys)}. " if cell_keys else "") + \
        (f"Controller variants: {', '.join(ctrl_keys)}. " if ctrl_keys else "") + \
        ("Delta in bins of equal counts. " if runs.delta.nunique() > MAX_GROUPS_PER_VALUE else "")
    content = {key: [] for key, _ in SECTIONS}
    for p in pngs:
        content[_section_of(p.stem)].append(("figure", p))
    placement = {"paper": "paper", "comparison": "paper", "aggregate": "distributions", "worst_cases": "worst"}
    for name in ("paper", "comparison", "aggregate", "worst_cases"):
        df = tables.get(name)
        if df is not None and not df.empty:
            content[placement[name]].insert(0 if name != "aggregate" else len(content[placement[name]]),
                                            ("table", name, df))
    content["failed"].append(("table", "failed_runs", failed))
    content["runs"].append(("links", [("per run and channel (summary)", "tables/summary.csv", "tables/summary.parquet"),
                                      ("inputs per run", "tables/inputs.csv", "tables/inputs.parquet")]))
    table_titles = {"paper": paper_table_title(runs),
                    "comparison": "Paired comparison: SMC / NMPC ratio of the median errors per channel (95% "
                                  "bootstrap interval over runs paired by delta)",
                    "aggregate": "Median |error| per controller, delta group and cell",
                    "worst_cases": "Worst run per controller and channel, and the command that runs it again",
                    "failed_runs": "Runs that did not finish ok (unexpected errors first)"}

    md = [f"# Study `{title}`\n", f"{len(runs)} runs: {counts}.\n"]
    if message:
        md.append(f"**{message}.**\n")
    md.append(intro + (" " + grouping if grouping else "") + "\n")
    md.append("Contents: " + " · ".join(f"[{t}](#{k})" for k, t in SECTIONS if content[k]) + "\n")
    body = [f"<h1>Study {html.escape(title)}</h1>", f"<p>{len(runs)} runs: {html.escape(counts)}.</p>"]
    if message:
        body.append(f"<p><strong>{html.escape(message)}</strong></p>")
    body.append(f"<p>{html.escape(intro + (' ' + grouping if grouping else ''))}</p>")
    body.append("<nav><strong>Contents</strong><ul>" + "".join(
        f'<li><a href="#{k}">{html.escape(t)}</a></li>' for k, t in SECTIONS if content[k]) + "</ul></nav>")
    for key, head in SECTIONS:
        items = content[key]
        if not items:
            continue
        md.append(f'<a id="{key}"></a>\n\n## {head}\n')
        body.append(f'<h2 id="{key}">{html.escape(head)}</h2>')
        for item in items:
            if item[0] == "figure":
                p = item[1]
                md.append(f"![{p.stem}](figures/{p.name})\n")
                body.append(f'<figure><img src="figures/{p.name}" alt="{p.stem}"><figcaption>{p.stem}</figcaption>'
                            "</figure>")
            elif item[0] == "table":
                _, name, df = item
                md.append(f"### {table_titles[name]}\n")
                body.append(f"<h3>{html.escape(table_titles[name])}</h3>")
                if df.empty:
                    md.append("None: every run finished ok.\n")
                    body.append("<p>None: every run finished ok.</p>")
                    continue
                md.append(f"(also [CSV](tables/{name}.csv), [LaTeX](tables/{name}.tex))\n")
                md.append(df.to_markdown(index=False, floatfmt=".3g") + "\n")
                body.append(f'<p><a href="tables/{name}.csv">CSV</a> · <a href="tables/{name}.tex">LaTeX</a></p>'
                            + df.to_html(index=False, float_format=lambda v: f"{v:.3g}", border=0))
            else:
                for label, csv, parquet in item[1]:
                    md.append(f"- {label}: [CSV]({csv}), [Parquet]({parquet})\n")
                    body.append(f'<p>{html.escape(label)}: <a href="{csv}">CSV</a> · <a href="{parquet}">Parquet</a></p>')
    report_md = out / "report.md"
    report_md.write_text("\n".join(md))
    files.append(report_md)
    style = ("body{font-family:sans-serif;max-width:1200px;margin:auto;padding:0 1em}"
             "nav ul{columns:2}img{max-width:100%;height:auto}figure{margin:1em 0}"
             "table{border-collapse:collapse;font-size:12px;margin-bottom:1em}td,th{border:1px solid #ccc;"
             "padding:2px 6px}th{background:#f3f3f3}h2{border-bottom:1px solid #ddd;margin-top:2em}")
    index = out / "index.html"
    index.write_text("<!doctype html><html><head><meta charset='utf-8'><title>srfm report: "
                     f"{html.escape(title)}</title><style>{style}</style></head><body>" + "\n".join(body)
                     + "</body></html>")
    files.append(index)
    return ReportResult(out, files, len(ok), len(bad), message)

