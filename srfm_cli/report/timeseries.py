"""Figs. 2-5 analogues: the end-effector path and the time series of errors, deflections and
inputs of the runs nearest delta = 0, one panel per group of comparable controllers."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd

from ..errors import StoreError
from ..store import StudyStore
from .drawing import _kind_color, _log, _save, _setup_matplotlib
from .grouping import BY_NAME, FLOOR, INPUTS, _cells, _variants
from .statistics import _nominal_run

SHIFT_LABELS = {"s_xe": "reference shift, end-effector x", "s_ye": "reference shift, end-effector y"}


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
    """Colour per controller variant (the study's order); line style tells runs of one colour apart."""
    dashes = ["-", "--", ":", "-."]
    seen: dict[str, int] = {}
    out = {}
    for r in runs_in_panel:
        col = getattr(r, "color", None) or _kind_color(r.kind)
        i = seen.get(col, 0)
        seen[col] = i + 1
        out[r.run_id] = (col, dashes[i % len(dashes)])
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
