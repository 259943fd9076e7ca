"""The motion figure (fig16): the robot drawn at a few instants for the run of each controller
nearest delta = 0, with its time labels and the object in the legend."""

from __future__ import annotations

import math
from pathlib import Path

import pandas as pd

from ..store import StudyStore
from .drawing import _save, _setup_matplotlib
from .grouping import _cells, _variants
from .statistics import _nominal_run

MAX_PANELS = 9  # variants drawn at most (the first of the study's order); the title says how many were left out


def motion_tasks(store_folder: Path, runs: pd.DataFrame, folder: Path) -> list:
    cell = _cells(runs)[0]
    chosen = [r for v in _variants(runs) if (r := _nominal_run(runs, v, cell)) is not None and r.status == "ok"]
    left = max(0, len(chosen) - MAX_PANELS)
    return [(strobe_figure, (store_folder, chosen[:MAX_PANELS], folder, 1.0, left, cell))] if chosen else []


def strobe_figure(store_folder: Path, chosen: list, folder: Path, exaggerate: float = 1.0, left_out: int = 0,
                  cell: str = "") -> list[Path]:
    """The robot drawn at a few instants (start, impact, end of the blackout, middle, end) for
    the run of each controller nearest delta = 0: the base as a box, each link along its
    deflected shape, hub, payload, the object before and after the capture; one time label per
    place (instants drawn on top of each other share it) and the object in the legend."""
    from .. import motion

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
                 + (f"; deflections x {exaggerate:g}" if exaggerate != 1 else "; deflections to scale")
                 + (f"\nin the cell {cell}" if cell else "")
                 + (f"; the first {len(chosen)} controller variants, {left_out} more not drawn" if left_out else ""),
                 fontsize=10)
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
