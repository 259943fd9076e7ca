"""The report's channels and shared constants, the current study's runs and how they are grouped
(cells, controller variants, delta groups), and the scan of the time series group by group."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from ..errors import StoreError
from ..metrics import tail_mask
from ..store import StudyStore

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


FLOOR = 1e-12  # log axes: |e| below this is drawn at the floor
MAX_GROUPS_PER_VALUE = 25  # more distinct deltas than this: equal-count bins
DELTA_BINS = 10
OUTLIERS = 24  # drawn per box at most, always the extremes


RUN_COLUMNS = ["run_id", "controller", "kind", "delta", "status", "error", "warning", "config_json", "t_reached",
               "effort", "effort_all", *[f"{u}_{what}" for u, _ in INPUTS for what in ("peak", "rms", "peak_all", "rms_all")]]
PALETTE = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22",
           "#17becf")  # a colour per controller variant, in the study's order (then repeated, dashed)


def rerun_command(study_folder: Path, run_id: str) -> str:
    """The command that runs one stored case again, prints it and draws its Figs. 2-5."""
    return f"srfm simulate --run {study_folder} {run_id}"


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
    drawn = [c for c in names if c.startswith("draw.")] + (["sample"] if "sample" in names else [])
    wanted = [*RUN_COLUMNS, *sweep_keys, *drawn, *metric_cols, *(["in_study"] if "in_study" in names else [])]
    runs = store.runs(list(dict.fromkeys(wanted)))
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
    colors = {v: PALETTE[i % len(PALETTE)] for i, v in enumerate(dict.fromkeys(runs["variant"]))}
    runs["color"] = runs["variant"].map(colors)
    # the actual end-effector's settled error, the larger axis (NaN in a store without the channels)
    runs["actual_tail"] = np.fmax(runs.get("e_xe_actual_tail_max", np.nan), runs.get("e_ye_actual_tail_max", np.nan))
    ccolors = {c: PALETTE[i % len(PALETTE)] for i, c in enumerate(dict.fromkeys(runs["controller"]))}
    runs["controller_color"] = runs["controller"].map(ccolors)  # figures that group by controller
    labels, order = delta_groups(runs["delta"].to_numpy())
    runs["dgroup"] = labels
    runs["dgroup_pos"] = runs["dgroup"].map({g: i for i, g in enumerate(order)})
    return runs, cell_keys, ctrl_keys


@dataclass(frozen=True)
class StudySettings:
    """What the report takes from the stored study file: whether the runs are random draws (of
    delta, ``{ samples = ... }``, or of ``[uncertainty.plant]``) rather than a grid, the baseline
    controller of the comparisons and the plant draws' sampling (None: no plant draws)."""

    draws: bool = False
    baseline: str | None = None
    sampling: str | None = None
    samples: int = 0  # [uncertainty] samples (sobol: the base samples N)


def study_settings(store: StudyStore) -> StudySettings:
    """The :class:`StudySettings` of the study file kept in the store (defaults if unreadable)."""
    import tomllib

    try:
        doc = tomllib.loads((store.folder / "study.toml").read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError):
        return StudySettings()
    delta = doc.get("uncertainty", {}).get("delta") if isinstance(doc.get("uncertainty"), dict) else None
    report = doc.get("report") if isinstance(doc.get("report"), dict) else {}
    baseline = report.get("baseline")
    unc = doc.get("uncertainty") if isinstance(doc.get("uncertainty"), dict) else {}
    sampling = unc.get("sampling", "lhs") if isinstance(unc.get("plant"), dict) else None
    samples = unc.get("samples", 0) if isinstance(unc.get("samples"), int) else 0
    return StudySettings((isinstance(delta, dict) and "samples" in delta) or sampling is not None,
                         baseline if isinstance(baseline, str) else None, sampling, samples)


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


@dataclass
class Scan:
    """What the figures and tables need of the time series, reduced group by group."""

    per_run: pd.DataFrame  # run_id, channel: median, q1, q3, max, rms, tail_max of |x| (report units)
    boxes: dict  # (cell, variant, dgroup, channel) -> matplotlib boxplot stats (see scan_timeseries)
    samples: dict  # (cell, variant, dgroup, channel) -> number of values in the box
    per_run_boxes: bool = False  # the boxes are over runs (one value per run), not over time samples


def boxes_over_runs(runs: pd.DataFrame) -> bool:
    """Whether a study's boxes are over runs: some group (cell x variant x delta group) of its ok
    runs holds more than one run."""
    ok = runs[runs.status == "ok"]
    return bool(len(ok)) and int(ok.groupby(["cell", "variant", "dgroup"], sort=False).size().max()) > 1


def scan_timeseries(store: StudyStore | Path, runs: pd.DataFrame, progress=False, per_run: bool | None = None) -> Scan:
    """Per group of ok runs (cell x variant x delta group): read each run's error channels after
    the blackout, keep its statistics and box them, then go on to the next group with nothing of
    this one's samples kept. A box is over the time samples after the blackout when every group
    holds one run (a delta grid), and over the runs (one value per run, its median |x| after the
    blackout) when a group holds several (seeded draws in bins): pooling the samples of several
    runs would mix their time courses."""
    from matplotlib import cbook

    if not isinstance(store, StudyStore):
        store = StudyStore(store)
    cols = ["t", *[c.column for c in CHANNELS]]
    ok = runs[runs.status == "ok"]
    rows = []
    boxes, counts = {}, {}
    groups = list(ok.groupby(["cell", "variant", "dgroup"], sort=False))
    if per_run is None:
        per_run = boxes_over_runs(runs)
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
                pooled[c.column].append(np.array([med]) if per_run else x)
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
    table = pd.DataFrame(rows, columns=["run_id", "channel", "median", "q1", "q3", "max", "rms", "tail_max"])
    return Scan(table, boxes, counts, per_run)
