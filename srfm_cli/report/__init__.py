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

Layout (one concern a module). ``grouping``: channels, shared constants, the runs and their
groups, the time-series scan; ``statistics``: the numbers computed from them; ``tables``: the
tables as files; ``drawing``: matplotlib's set-up and the axis helpers every figure uses; the
figures, each with its task builder: ``timeseries`` (Figs. 2-5), ``distributions`` (Figs. 6-13),
``sweeps`` (fig14, fig15), ``motion_figures`` (fig16), ``effort`` (fig17); ``pool``: the worker processes; ``page``:
:func:`write_report` and the documents. Imports go one way, grouping <- statistics <- figures <-
page (drawing, tables and pool beside them), with no cycles.
"""

from __future__ import annotations

from .distributions import boxplot_figure, distribution_tasks, median_figure
from .drawing import MAX_TICKS, LogLabels, LogTicks, _log, _tick_indices, panel_grid
from .grouping import (
    BY_NAME,
    CHANNELS,
    DEG,
    FLOOR,
    INPUTS,
    MAX_GROUPS_PER_VALUE,
    Channel,
    Scan,
    _load_runs,
    delta_groups,
    rerun_command,
    scan_timeseries,
)
from .motion_figures import motion_tasks, strobe_figure, time_labels
from .page import ReportResult, write_report
from .statistics import (
    PAPER,
    aggregate_table,
    comparison_digest,
    controller_pairs,
    inputs_table,
    paired_comparison,
    paper_table,
    paper_table_title,
    summary_table,
    sweep_spread,
    worst_cases,
)
from .sweeps import sweep_figure, sweep_order, sweep_tasks, tradeoff_figure
from .timeseries import draw_timeseries, timeseries_figures, timeseries_tasks

# what srfm_cli.cli, the tests and the docs import from srfm_cli.report (the private names: tests)
__all__ = [
    "BY_NAME", "CHANNELS", "Channel", "DEG", "FLOOR", "INPUTS", "LogLabels", "LogTicks", "MAX_GROUPS_PER_VALUE",
    "MAX_TICKS", "PAPER", "ReportResult", "Scan", "_load_runs", "_log", "_tick_indices", "aggregate_table",
    "boxplot_figure", "comparison_digest", "controller_pairs", "delta_groups", "distribution_tasks", "draw_timeseries",
    "inputs_table", "median_figure", "motion_tasks", "paired_comparison", "panel_grid", "paper_table",
    "paper_table_title", "rerun_command", "scan_timeseries", "strobe_figure", "summary_table", "sweep_figure",
    "sweep_order", "sweep_spread", "sweep_tasks", "time_labels", "timeseries_figures", "timeseries_tasks",
    "tradeoff_figure", "worst_cases", "write_report",
]
