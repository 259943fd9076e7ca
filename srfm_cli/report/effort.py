"""Control effort against accuracy (fig17): one point per run, one colour per controller variant,
so that a comparison of errors never hides what the inputs cost."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from .drawing import _log, _save, _setup_matplotlib
from .grouping import DEG, FLOOR

EFFORT_PANELS = (
    ("effort", "effort after the blackout, int sum u^2 dt [N^2 s + (N m)^2 s]", "actual_tail",
     "actual end-effector error, max over the tail [m]"),
    ("Fx_peak", "peak |Fx| after the blackout [N]", "e_xb_median", "median |e_xb| after the blackout [m]"),
    ("tau_b_peak", "peak |tau_b| after the blackout [N m]", "attitude_deg",
     "median |e_theta0| after the blackout [deg]"),
)


def effort_tasks(runs: pd.DataFrame, folder: Path) -> list:
    ok = runs[runs.status == "ok"]
    needed = ["variant", "color", "effort", "Fx_peak", "tau_b_peak", "e_xb_median", "e_theta0_median", "actual_tail"]
    if ok.empty or any(c not in ok.columns for c in needed):
        return []
    return [(effort_figure, (ok[needed].copy(), folder))]


def effort_figure(r: pd.DataFrame, folder: Path) -> list[Path]:
    """Each run's effort against its accuracy, three pairings of an input measure and an error."""
    plt = _setup_matplotlib()
    r = r.assign(attitude_deg=r["e_theta0_median"] * DEG)
    fig, axes = plt.subplots(1, len(EFFORT_PANELS), figsize=(16, 4.8), layout="constrained")
    for ax, (xcol, xlabel, ycol, ylabel) in zip(axes, EFFORT_PANELS, strict=True):
        for variant, g in r.groupby("variant", sort=False):
            ax.scatter(np.maximum(g[xcol], FLOOR), np.maximum(g[ycol], FLOOR), s=14, color=g["color"].iloc[0],
                       alpha=0.8, linewidths=0, label=variant)
        _log(ax, "x")
        _log(ax, "y")
        ax.set(xlabel=xlabel, ylabel=ylabel)
    axes[-1].legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1.0))
    fig.suptitle("What the accuracy costs: effort against error, one point per run (lower left is better)",
                 fontsize=10)
    files = _save(fig, folder, "fig17_effort_accuracy")
    plt.close(fig)
    return files
