"""The numbers the report computes from the runs and the scan: per-run summary, aggregates per
group, peak inputs, worst cases, the paired NMPC/SMC comparison, the comparison with the paper,
and the running median and spreads the figures draw."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from .grouping import BY_NAME, CHANNELS, FLOOR, INPUTS, Scan, _cells, _value_label, rerun_command

# what the paper reports without uncertainty (orders of magnitude, after the impact): docs/reproducing.md
PAPER = {
    "e_xb": (1e-6, 1e-3), "e_yb": (1e-6, 1e-3), "e_theta0": (1e-4, 0.02),
    "e_xe": (1e-5, 1e-3), "e_ye": (1e-5, 1e-3), "u1_tip": (1.0, 5.0), "u2_tip": (0.5, 3.0),
}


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


def paper_pairs(runs: pd.DataFrame) -> list[tuple[str, str]]:
    """(NMPC, SMC) variant names with the same slow model and fast part: the pairs the paper's
    table sets beside its figures."""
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


MAX_ALL_PAIRS = 6  # variants in a cell up to which every pair is compared; more: each against the baseline


def controller_pairs(runs: pd.DataFrame, baseline: str | None = None) -> list[tuple[str, str]]:
    """The pairs (A, B) of controller variants a comparison sets side by side, whatever their
    kinds: each variant against ``baseline`` (a controller's name, or one of its variants) when
    given; else every pair in the study's order when there are at most MAX_ALL_PAIRS variants,
    and each against the first otherwise."""
    variants = list(dict.fromkeys(runs["variant"]))
    if baseline is not None:
        base = [v for v in variants if v == baseline or v.startswith(baseline + "[")]
        if base:
            return [(base[0], v) for v in variants if v != base[0]]
    if len(variants) <= MAX_ALL_PAIRS:
        return [(a, b) for i, a in enumerate(variants) for b in variants[i + 1 :]]
    return [(variants[0], v) for v in variants[1:]]


def pairing_rule(runs: pd.DataFrame, baseline: str | None = None) -> str:
    """In words, which pairs :func:`controller_pairs` chooses for these runs."""
    n = runs["variant"].nunique()
    if baseline is not None:
        return f"each controller against {baseline}"
    if n <= MAX_ALL_PAIRS:
        return "every pair"
    return f"each of the {n} variants against the first (more than {MAX_ALL_PAIRS}: name a [report] baseline)"


def per_delta_ratios(a, b, floor: float = 0.0) -> tuple[float, float, float]:
    """(min, median, max) over a delta grid of the per-delta ratio b / a of paired per-run values,
    each value at least ``floor`` (a round-off error such as 1e-17 m is not a thousand-million-fold
    advantage; both at or below it: a ratio of 1; a = 0 alone: left out)."""
    a, b = np.maximum(np.asarray(a, float), floor), np.maximum(np.asarray(b, float), floor)
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.where((a == 0) & (b == 0), 1.0, b / a)
    r = r[np.isfinite(r)]
    if not len(r):
        return (np.nan, np.nan, np.nan)
    return float(np.min(r)), float(np.median(r)), float(np.max(r))


def paired_bootstrap_ratio(a, b, resamples: int = 4000, seed: int = 0, level: float = 0.95,
                           floor: float = 0.0) -> tuple[float, float, float]:
    """The ratio of medians median(b) / median(a) over paired draws (each value at least
    ``floor``), and a percentile bootstrap interval at ``level`` that resamples the draws with
    their pairs: (estimate, low, high)."""
    a, b = np.maximum(np.asarray(a, float), floor), np.maximum(np.asarray(b, float), floor)
    with np.errstate(divide="ignore", invalid="ignore"):
        est = float(np.median(b) / np.median(a))
        if len(a) < 2:
            return est, est, est
        idx = np.random.default_rng(seed).integers(0, len(a), size=(resamples, len(a)))
        boot = np.median(b[idx], axis=1) / np.median(a[idx], axis=1)
    lo, hi = np.nanpercentile(boot, [50.0 * (1.0 - level), 50.0 * (1.0 + level)])
    return est, float(lo), float(hi)


def probability_smaller(a, b) -> float:
    """P(A < B) over paired draws: the fraction of draws with a < b, ties counted half."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.mean((a < b) + 0.5 * (a == b))) if len(a) else np.nan


# the per-run values a comparison pairs: each error channel's median |x| after the blackout and its
# max over the tail window (from the scan), and the stored effort metrics of every input
EFFORT_METRICS = (*[(f"{u}_{what}", unit) for u, unit in INPUTS for what in ("peak", "rms", "peak_all", "rms_all")],
                  ("effort", "N^2 s + (N m)^2 s"), ("effort_all", "N^2 s + (N m)^2 s"))


def per_run_values(runs: pd.DataFrame, summary: pd.DataFrame) -> pd.DataFrame:
    """One value per ok run and metric (run_id, metric, unit, value): ``<channel> median`` and
    ``<channel> tail max`` in the report's units, and the effort metrics as stored (after the
    blackout; ``_all``: over the whole run)."""
    parts = []
    if not summary.empty:
        for col, what in (("median", "median"), ("tail_max", "tail max")):
            parts.append(pd.DataFrame({"run_id": summary["run_id"], "metric": summary["channel"] + f" {what}",
                                       "unit": summary["unit"], "value": summary[col]}))
    ok = runs[runs.status == "ok"]
    for name, unit in EFFORT_METRICS:
        if name in ok.columns:
            parts.append(pd.DataFrame({"run_id": ok["run_id"], "metric": name, "unit": unit, "value": ok[name]}))
    if not parts:
        return pd.DataFrame(columns=["run_id", "metric", "unit", "value"])
    out = pd.concat(parts, ignore_index=True)
    return out[np.isfinite(out["value"].astype(float))]  # a store of an earlier version may lack a metric


def paired_comparison(runs: pd.DataFrame, summary: pd.DataFrame, draws: bool, baseline: str | None = None,
                      resamples: int = 2000, seed: int = 0) -> pd.DataFrame:
    """Per cell, pair of controllers (A, B) and metric: the medians over runs, and B / A paired by
    delta. For a delta grid (``draws`` false: deterministic points) the per-delta ratios' min,
    median and max over the grid; for random draws the ratio of medians with a 95% paired
    bootstrap interval over the draws, P(B < A) (B smaller, i.e. better for errors and effort)
    and each side's 95th percentile over the runs."""
    values = per_run_values(runs, summary)
    if values.empty:
        return pd.DataFrame()
    pair = ["delta", "sample"] if "sample" in runs.columns else ["delta"]  # a plant draw: its row of the design
    meta = runs.set_index("run_id")[["cell", "variant", *pair]]
    v = values.join(meta, on="run_id")
    rows = []
    for cell in _cells(runs):
        vc = v[v.cell == cell]
        for a, b in controller_pairs(runs[runs.cell == cell], baseline):
            for metric, g in vc[vc.variant.isin([a, b])].groupby("metric", sort=False):
                m = g[g.variant == a].merge(g[g.variant == b], on=pair, suffixes=("_a", "_b"))
                if m.empty:
                    continue
                xa, xb = m["value_a"].to_numpy(float), m["value_b"].to_numpy(float)
                row = {"cell": cell, "A": a, "B": b, "metric": metric, "unit": m["unit_a"].iloc[0],
                       "A median": float(np.median(xa)), "B median": float(np.median(xb)), "pairs": len(m)}
                floor = FLOOR * BY_NAME[metric.split()[0]].scale if metric.split()[0] in BY_NAME else 0.0
                if draws:
                    est, lo, hi = paired_bootstrap_ratio(xa, xb, resamples, seed, floor=floor)
                    row.update({"B/A ratio of medians": est, "95% low": lo, "95% high": hi,
                                "P(B < A)": probability_smaller(xb, xa), "A P95": float(np.percentile(xa, 95)),
                                "B P95": float(np.percentile(xb, 95))})
                else:
                    lo, med, hi = per_delta_ratios(xa, xb, floor)
                    row.update({"B/A per delta: min": lo, "median": med, "max": hi})
                rows.append(row)
    out = pd.DataFrame(rows)
    if len(out) and not (out["cell"] != "").any():
        out = out.drop(columns="cell")
    return out


# the metrics the documents show per pair (the CSV holds every metric)
DIGEST = ("e_xb median", "e_theta0 median", "e_xe_actual tail max", "u1_tip tail max", "Fx_peak", "tau_b_peak",
          "tau_1_peak", "effort")


def comparison_digest(comp: pd.DataFrame) -> pd.DataFrame:
    """The paired comparison as the documents show it: a row per pair (and cell), per headline
    metric B / A as "median (min-max)" over the delta grid or "estimate (95% interval)" over the
    draws (the long form, every metric, stays in comparison.csv)."""
    if comp.empty:
        return comp
    keys = [k for k in ("cell", "A", "B") if k in comp.columns]
    if "B/A ratio of medians" in comp.columns:
        value = comp.apply(lambda r: f"{r['B/A ratio of medians']:.3g} ({r['95% low']:.3g}-{r['95% high']:.3g}); "
                                     f"P(B<A) {r['P(B < A)']:.2f}", axis=1)
    else:
        value = comp.apply(lambda r: f"{r['median']:.3g} ({r['B/A per delta: min']:.3g}-{r['max']:.3g})", axis=1)
    text = comp.assign(value=value)
    text = text[text.metric.isin(DIGEST)]
    out = text.pivot_table(index=keys, columns="metric", values="value", aggfunc="first", sort=False)
    out = out.reindex(columns=[m for m in DIGEST if m in out.columns])
    out.insert(0, "pairs", comp.groupby(keys, sort=False)["pairs"].max())
    return out.reset_index()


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
    pairs = paper_pairs(runs[runs.cell == cell])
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


def _running_median(x: np.ndarray, y: np.ndarray, window: int) -> tuple[np.ndarray, np.ndarray]:
    o = np.argsort(x)
    xs, ys = x[o], y[o]
    if len(xs) < window:
        return xs, ys
    med = np.array([np.median(ys[max(0, i - window // 2): i + window // 2 + 1]) for i in range(len(xs))])
    return xs, med


def _count_text(n: pd.Series) -> str:
    return f"{n.min()}" if n.min() == n.max() else f"{n.min()}-{n.max()}"


def sweep_spread(agg) -> tuple[pd.Series, pd.Series, str]:
    """The spread drawn about a controller's medians at each swept value, and what it spans:
    with four runs or more at a value, the interquartile range of the runs' medians (over
    delta, and the other swept settings where there are some); with fewer, the median over the
    runs of each run's interquartile range over time."""
    n = agg.size()
    if n.max() >= 4:
        return agg["median"].quantile(0.25), agg["median"].quantile(0.75), \
            f"interquartile range over the runs at each value ({_count_text(n)} runs)"
    what = "one run" if n.max() == 1 else f"median of {_count_text(n)} runs"
    return agg["q1"].median(), agg["q3"].median(), f"interquartile range over time ({what})"
