"""Sweeps and trade-offs: each channel's median against a swept setting (fig14) and, for swept
controller parameters, rigid error against the deflection left (fig15)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from .drawing import _log, _page_stem, _pages, _save, _setup_matplotlib, _thin_ticks
from .grouping import CHANNELS, DEG, FLOOR, _param_name
from .statistics import sweep_spread


def sweep_tasks(runs: pd.DataFrame, summary: pd.DataFrame, cell_keys: list[str], ctrl_keys: list[str],
                folder: Path) -> list:
    """For each swept setting, the medians against its value; for swept controller weights, the
    trade-off between rigid error and the deflection left at the end."""
    if summary.empty:
        return []
    tasks = []
    s = summary.join(runs.set_index("run_id")[["kind", "controller_color"]].rename(columns={"controller_color": "color"}),
                     on="run_id")  # summary has the cell and sweep values
    params = {}
    for k in ctrl_keys:  # the same parameter swept for several controllers is one axis
        params.setdefault(_param_name(k), []).append(k)
    axes = [(k, [k]) for k in cell_keys] + [(f"{p} (controller parameter)", ks) for p, ks in params.items()]
    for i, (label, keys) in enumerate(axes):
        x = s[keys].bfill(axis=1).iloc[:, 0]  # a run has a value for its own controller's key only
        others = [k for k in cell_keys if k not in keys]
        d = s.assign(_x=x)[["controller", "kind", "color", "_x", "channel", "median", "q1", "q3", *others]]
        d = d[d["_x"].notna()]
        tasks.append((sweep_figure, (label, d, others, f"fig14_{i + 1}_sweep_{_slug(label)}", folder)))
    if ctrl_keys:
        runs_ok = runs[runs.status == "ok"]
        tasks.append((tradeoff_figure, (runs_ok[["variant", "controller", "kind", "controller_color", "warning", "cell",
                                                 *ctrl_keys,
                                                 "e_xb_median", "e_theta0_median", "actual_tail", "u1_tip_tail_max",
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


SWEEP_ROWS = 4  # panel rows (combinations of the other cell keys) per sweep figure; more rows, more figures


def sweep_figure(label: str, d: pd.DataFrame, others: list[str], stem: str, folder: Path) -> list[Path]:
    """Each channel's median against the swept value, one line per controller (markers and bars
    on a categorical axis where the values are not numbers), with the spread of
    :func:`sweep_spread`; the combinations of the other cell keys as panel rows, at most
    SWEEP_ROWS to a figure (``stem``, then ``stem_part02``, ...), every one drawn."""
    if d.empty:  # no run of the sweep finished ok: the failed-runs table says why
        return []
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
                col = g["color"].iloc[0]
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
            elif (d["_x"].astype(float) >= 0).all() and (d["_x"].astype(float) > 0).sum():
                positive = d["_x"].astype(float)[d["_x"].astype(float) > 0]
                if positive.max() / positive.min() > 20:  # decades and a zero (a noise level, say): linear below
                    ax.set_xscale("symlog", linthresh=float(positive.min()), linscale=0.5)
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


def pareto_front(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Indices of the points no other point beats in both x and y (smaller is better), by x."""
    order = np.lexsort((y, x))
    keep, best = [], np.inf
    for i in order:
        if y[i] < best:
            keep.append(i)
            best = y[i]
    return np.array(keep, dtype=int)


def kind_defaults(kinds) -> dict[str, dict]:
    """Each controller kind's default parameters (to mark the default's point of a trade-off)."""
    import dataclasses

    from ..controllers import REGISTRY

    return {k: {f.name: f.default for f in dataclasses.fields(REGISTRY[k])} for k in set(kinds) if k in REGISTRY}


TRADEOFF_PANELS = (("e_xb_median", "median |e_xb| after the blackout [m]", 1.0),
                   ("e_theta0_median", "median |e_theta0| after the blackout [deg]", DEG),
                   ("actual_tail", "actual end-effector error, max over the tail [m]", 1.0))


def tradeoff_figure(r: pd.DataFrame, ctrl_keys: list[str], folder: Path) -> list[Path]:
    """Accuracy against the tip deflection left over the tail window, one point per run, one colour
    per controller, and each controller's front (the runs no other run of it beats on both); the
    run at the kind's default parameters is marked: the Pareto view of what damping costs."""
    plt = _setup_matplotlib()
    r = r.assign(deflection=1e3 * np.maximum(r["u1_tip_tail_max"], r["u2_tip_tail_max"]))
    defaults = kind_defaults(r["kind"])
    fig, axes = plt.subplots(1, len(TRADEOFF_PANELS), figsize=(16, 4.8), layout="constrained")
    markers = ["o", "s", "^", "D", "v", "P"]
    cells = list(dict.fromkeys(r["cell"]))
    for ax, (col, label, scale) in zip(axes, TRADEOFF_PANELS, strict=True):
        for (controller, cell), g in r.groupby(["controller", "cell"], sort=False):
            own = [k for k in ctrl_keys if k.split(".")[1] == controller]
            c, mk = g["controller_color"].iloc[0], markers[cells.index(cell) % len(markers)]
            x, y = g["deflection"].to_numpy(), np.maximum(g[col].to_numpy() * scale, FLOOR)
            name = controller + (f" ({cell})" if cell else "")
            ax.scatter(x, y, s=9, color=c, marker=mk, alpha=0.35, linewidths=0)
            flagged = g["warning"].fillna("").astype(str).str.contains("model validity").to_numpy()
            if flagged.any():
                ax.scatter(x[flagged], y[flagged], s=22, color=c, marker="x", linewidths=0.8,
                           label=f"{name}: beyond the small-deflection range")
            inside = np.flatnonzero(~flagged)  # the front of the runs the model holds for
            front = inside[pareto_front(x[inside], y[inside])] if len(inside) else inside
            ax.plot(x[front], y[front], color=c, lw=1.2, marker=mk, ms=3, label=f"{name}: front")
            base = defaults.get(g["kind"].iloc[0], {})
            at_default = np.ones(len(g), dtype=bool)
            for k in own:
                at_default &= g[k].to_numpy() == base.get(_param_name(k), np.nan)
            if own and at_default.any():
                ax.scatter(x[at_default], y[at_default], s=90, facecolors="none", edgecolors=c, linewidths=1.8,
                           marker=mk, zorder=5, label=f"{name}: the defaults")
        _log(ax)
        ax.set(xlabel="tip deflection, max over the tail window [mm]", ylabel=label)
    axes[-1].legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1.0))
    params = ", ".join(dict.fromkeys(_param_name(k) for k in ctrl_keys))
    fig.suptitle(f"What damping costs: accuracy against the deflection left, one point per run (swept: {params})\n"
                 "lines: each controller's front (of the runs within the small-deflection range); circled: the run "
                 "at the defaults; x: runs flagged beyond that range", fontsize=10)
    files = _save(fig, folder, "fig15_tradeoff")
    plt.close(fig)
    return files
