"""Distributions after the blackout: the boxplots per channel, cell, controller variant and delta
group (Figs. 6-12 analogues), and each run's median against delta (fig13)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from .drawing import OTHER_COLOR, _log, _page_stem, _pages, _save, _setup_matplotlib, _thin_ticks, _wrapped, panel_grid
from .grouping import CHANNELS, FLOOR, MAX_GROUPS_PER_VALUE, OUTLIERS, Channel, Scan, _cells, _variants
from .statistics import _running_median

FIG_NUMBER = {"e_theta0": 6, "e_xb": 7, "e_yb": 8, "e_xe": 9, "e_ye": 10, "u1_tip": 11, "u2_tip": 12}


def distribution_tasks(runs: pd.DataFrame, scan: Scan, summary: pd.DataFrame, folder: Path) -> list:
    """The boxplot figures (Figs. 6-12 analogues) and the medians against delta."""
    if not scan.boxes:
        return []
    cells, variants = _cells(runs), _variants(runs)
    order = list(runs.drop_duplicates("dgroup").sort_values("dgroup_pos")["dgroup"])
    kinds = runs.drop_duplicates("variant").set_index("variant")["color"].to_dict()  # a colour per variant
    tasks = []
    for ch in CHANNELS:
        sub = {k[:3]: v for k, v in scan.boxes.items() if k[3] == ch.column}
        if sub:
            tasks.append((boxplot_figure, (ch, cells, variants, order, kinds, sub, folder, scan.per_run_boxes)))
    if not summary.empty:
        s = summary.join(runs.set_index("run_id")[["dgroup", "dgroup_pos"]], on="run_id")
        tasks.append((median_figure, (s[["variant", "cell", "delta", "channel", "median"]], kinds, cells,
                                      runs.delta.nunique() > MAX_GROUPS_PER_VALUE, folder)))
    return tasks


BOX_PANELS = 12  # cells (panels) per boxplot figure at most; more cells, more figures


def boxplot_figure(ch: Channel, cells, variants, order, kinds, boxes, folder: Path, over_runs: bool = False) -> list[Path]:
    """One channel after the blackout: a panel per cell, the controllers side by side at each
    delta group (Figs. 6-12); the panels in a grid about as tall as wide, at most BOX_PANELS to
    a figure (``fig07_box_e_xb``, then ``fig07_box_e_xb_part02``, ...)."""
    plt = _setup_matplotlib()
    n = FIG_NUMBER.get(ch.column)
    stem = f"fig{n:02d}_box_{ch.column}" if n else f"fig{9 if 'xe' in ch.column else 10:02d}b_box_{ch.column}"
    heading = (f"{ch.label} after the blackout, per delta (plant masses and inertias x (1 + delta))"
               + (f" - Fig. {n} analogue" if n else "") + "\nbox: quartiles "
               + ("over the runs of each delta bin (one value per run: its median |x| after the blackout)"
                  if over_runs else "of the time samples after the blackout of the run at each delta")
               + f", black line: median, whiskers: 1.5 IQR, dots: outliers (at most {OUTLIERS} drawn)")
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
        col = kinds.get(v, OTHER_COLOR)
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


def median_figure(s: pd.DataFrame, kinds: dict, cells: list, continuous: bool, folder: Path) -> list[Path]:
    """Each run's median error after the blackout against delta, per controller; a running
    median through the points of seeded draws. Line style per cell."""
    plt = _setup_matplotlib()
    fig, axes = plt.subplots(3, 3, figsize=(13, 9.5), sharex=True, layout="constrained")
    dashes = ["-", "--", ":", "-."]
    for ax, ch in zip(axes.flat, CHANNELS, strict=True):
        sub = s[s.channel == ch.column]
        for (v, cell), grp in sub.groupby(["variant", "cell"], sort=False):
            col = kinds.get(v, OTHER_COLOR)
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
