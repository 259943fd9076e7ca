"""What every figure of the report shares: matplotlib's set-up, saving in the formats asked for,
log axes with plain labels (LogTicks, LogLabels, _log), thinned ticks, colours per controller
kind, and laying out panels and pages."""

from __future__ import annotations

import math
import textwrap
from pathlib import Path

import numpy as np
from matplotlib.ticker import Formatter, LogLocator, MaxNLocator, NullLocator

from ..files import make_folder, write_whole

KIND_COLORS = {"nmpc_lqr": "#1f77b4", "smc_lqr": "#ff7f0e", "pd": "#2ca02c", "none": "#7f7f7f"}
OTHER_COLOR = "#9467bd"


MAX_TICKS = 12


def _kind_color(kind: str) -> str:
    return KIND_COLORS.get(kind, OTHER_COLOR)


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
    """The figure in every format of FORMATS, each file written whole or not at all (a full disk
    leaves whatever was there before, never an empty or partial file; OutputError names the
    file)."""
    make_folder(folder)
    out = []
    for ext in FORMATS:
        path = folder / f"{name}.{ext}"
        write_whole(path, lambda tmp: fig.savefig(tmp, dpi=100))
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
