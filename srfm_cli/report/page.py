"""``write_report``: the report's assembly, from the runs and the scan to the tables and figures on
disk, and the two documents that show them (report.md and index.html, in sections)."""

from __future__ import annotations

import html
import os
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from ..errors import OutputError
from ..files import cause
from ..store import StudyStore
from .distributions import distribution_tasks
from .effort import effort_tasks
from .grouping import MAX_GROUPS_PER_VALUE, _load_runs, study_settings
from .motion_figures import motion_tasks
from .pool import _Pool
from .sensitivity import (
    OUTPUTS,
    failure_tasks,
    plant_keys,
    sensitivity_digest,
    sensitivity_parts,
    sensitivity_rows,
    sensitivity_tasks,
    sensitivity_title,
    tidy,
)
from .statistics import (
    aggregate_table,
    comparison_digest,
    inputs_table,
    paired_comparison,
    pairing_rule,
    paper_table,
    paper_table_title,
    summary_table,
    worst_cases,
)
from .sweeps import sweep_tasks
from .tables import _write_table, write_text
from .timeseries import timeseries_tasks


@dataclass
class ReportResult:
    folder: Path
    files: list[Path]
    ok_runs: int
    failed_runs: int
    message: str = ""


SECTIONS = (("failed", "Failed and flagged runs"), ("comparison", "Controllers compared: errors and effort"),
            ("paper", "Comparison with the paper"), ("distributions", "Distributions"),
            ("sensitivity", "Sensitivity to the plant's parameters"),
            ("sweeps", "Sweeps and trade-offs"), ("worst", "Worst cases"), ("motion", "Motion"), ("runs", "Runs"))


def _section_of(name: str) -> str:
    if name.startswith(("fig02", "fig03", "fig04", "fig05")):
        return "paper"
    if name.startswith(("fig14", "fig15")):
        return "sweeps"
    if name.startswith("fig17"):
        return "comparison"
    if name.startswith("fig16"):
        return "motion"
    if name.startswith(("fig18", "fig19")):
        return "sensitivity"
    return "distributions"


def comparison_title(settings, runs) -> str:
    """What the comparison table's numbers are, said in its heading."""
    paired = "paired by delta and plant draw" if settings.sampling else "paired by delta"
    what = (f"B / A of per-run values {paired} (errors: each run's median |x| after the blackout or its max "
            "over the tail window; effort: peak and RMS of each input after the blackout, `_all` over the whole run, "
            "and the integral of the squared inputs)")
    if settings.draws:
        drawn = "the plant" if settings.sampling else "delta"
        how = (f"over random draws of {drawn}: the ratio of the medians over the draws with a 95% paired bootstrap "
               "interval (draws resampled with their pairs), and P(B < A), the fraction of draws where B's value is "
               "smaller (better)")
    else:
        how = (f"over the grid of {runs.delta.nunique()} delta values: the median of the per-delta ratios and, in "
               "brackets, their min and max over the grid (no interval: the grid is not a sample)")
    return (f"Controllers compared, {pairing_rule(runs, settings.baseline)}: {what}, {how}. The table shows "
            "headline metrics; tables/comparison.csv holds every one (the peak and RMS of each input, after the "
            "blackout and over the whole run, each side's medians and, for draws, P95)")


def write_report(study_folder: str | Path, progress: bool = False, jobs: int = 0, svg: bool = False) -> ReportResult:
    """Draw every figure and table of one study folder; returns what was written.
    ``jobs``: processes drawing figures (0: every core); ``svg``: every figure as SVG too."""
    store = StudyStore(study_folder)
    runs, cell_keys, ctrl_keys = _load_runs(store)
    sweep_keys = [*cell_keys, *ctrl_keys]
    out = store.folder / "report"
    figs, tabs = out / "figures", out / "tables"
    for old in (*figs.glob("*"), *tabs.glob("*")) if out.exists() else ():
        try:
            old.unlink()
        except OSError as exc:
            raise OutputError(f"{old}: cannot remove the earlier report's file ({cause(exc)})") from None
    files: list[Path] = []
    ok = runs[runs.status == "ok"]
    bad = runs[runs.status != "ok"]
    # unexpected errors first: they are defects of srfm, not results
    bad = bad.assign(_e=(bad.status != "error")).sort_values(["_e", "status"], kind="stable").drop(columns="_e")
    drawn = [c for c in runs.columns if c.startswith("draw.")]  # a plant draw's values
    failed = bad[["run_id", "controller", "delta", *sweep_keys, *drawn, "status", "error"]]
    files += _write_table(failed, tabs, "failed_runs")
    # what a run should not be read without (a model-validity flag, an unreachable beam mode)
    flagged = runs[runs["warning"].fillna("").astype(str) != ""]
    warnings = flagged[["run_id", "controller", "delta", *sweep_keys, *drawn, "status", "warning"]]
    files += _write_table(warnings, tabs, "warnings")
    settings = study_settings(store)
    with _Pool(jobs if jobs else (os.cpu_count() or 1), ["png", "svg"] if svg else ["png"]) as pool:
        # the figures that need no statistics are drawn while the workers scan the time series
        early = pool.figures([*timeseries_tasks(store.folder, runs, figs), *motion_tasks(store.folder, runs, figs)])
        indices = [pool.submit(sensitivity_rows, part, settings.sampling, OUTPUTS, 0, settings.samples)
                   for part in sensitivity_parts(runs)] if settings.sampling else []
        scan = pool.scan(store, runs, progress)
        summary = summary_table(runs, scan, sweep_keys)
        sensitivity = tidy(pd.concat([p.result() for p in indices], ignore_index=True)) if indices else pd.DataFrame()
        late = pool.figures([*sensitivity_tasks(runs, sensitivity, settings.sampling, figs),
                             *failure_tasks(runs, sensitivity, figs),
                             *distribution_tasks(runs, scan, summary, figs), *effort_tasks(runs, figs),
                             *sweep_tasks(runs, summary, cell_keys, ctrl_keys, figs)])
        tables: dict[str, pd.DataFrame] = {}
        if not summary.empty:
            files += _write_table(summary, tabs, "summary", parquet=True)
            files += _write_table(inputs_table(runs, sweep_keys), tabs, "inputs", parquet=True)
            tables["aggregate"] = aggregate_table(runs, summary)
            tables["comparison"] = paired_comparison(runs, summary, settings.draws, settings.baseline)
            tables["paper"] = paper_table(runs, summary)
            tables["worst_cases"] = worst_cases(runs, summary, sweep_keys, store.folder)
            tables["sensitivity"] = sensitivity
            for name, df in tables.items():
                if not df.empty:
                    files += _write_table(df, tabs, name)
            tables["comparison"] = comparison_digest(tables["comparison"])
            tables["sensitivity"] = sensitivity_digest(sensitivity, settings.sampling or "")
        figure_files = [p for future in (*early, *late) for p in future.result()]
        files += figure_files
    pngs = sorted((p for p in figure_files if p.suffix == ".png"), key=lambda p: p.name)

    title = store.folder.name
    message = "" if len(ok) else f"{title}: no run finished ok ({len(bad)} failed or diverged); see the failed-runs table"
    counts = ", ".join(f"{n} {s}" for s, n in runs.status.value_counts().items())
    intro = ("Errors are those of the slow task state p_s(q_R, q_F = 0) against the desired one (the paper's "
             "errors); `_actual` channels include the beam deflection. Statistics are taken over the samples after "
             "the control blackout; the tail window is the last `scenario.tail` seconds of that record. Units: "
             "lengths in m except the tip deflections in mm, angles in deg, inputs in N and N m (the store holds SI "
             "units and radians).")
    grouping = (f"Cells (sweep values): {', '.join(cell_keys)}. " if cell_keys else "") + \
        (f"Controller variants: {', '.join(ctrl_keys)}. " if ctrl_keys else "") + \
        ("Delta in bins of equal counts. " if runs.delta.nunique() > MAX_GROUPS_PER_VALUE else "")
    content = {key: [] for key, _ in SECTIONS}
    for p in pngs:
        content[_section_of(p.stem)].append(("figure", p))
    placement = {"paper": "paper", "comparison": "comparison", "aggregate": "distributions", "worst_cases": "worst",
                 "sensitivity": "sensitivity"}
    for name in ("paper", "comparison", "aggregate", "worst_cases", "sensitivity"):
        df = tables.get(name)
        if df is not None and not df.empty:
            content[placement[name]].insert(0 if name != "aggregate" else len(content[placement[name]]),
                                            ("table", name, df))
    content["failed"].append(("table", "failed_runs", failed))
    content["failed"].append(("table", "warnings", warnings))
    content["runs"].append(("links", [("per run and channel (summary)", "tables/summary.csv", "tables/summary.parquet"),
                                      ("inputs per run", "tables/inputs.csv", "tables/inputs.parquet")]))
    table_titles = {"paper": paper_table_title(runs),
                    "comparison": comparison_title(settings, runs),
                    "warnings": "Runs flagged by the model-validity check or the fast part's design (the `warning` "
                                "column)",
                    "aggregate": "Median |error| per controller, delta group and cell",
                    "worst_cases": "Worst run per controller and channel, and the command that runs it again",
                    "sensitivity": sensitivity_title(settings.sampling or "", plant_keys(runs)),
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
                    none = "None: every run finished ok." if name == "failed_runs" else "None."
                    md.append(none + "\n")
                    body.append(f"<p>{none}</p>")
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
    write_text(report_md, "\n".join(md))
    files.append(report_md)
    style = ("body{font-family:sans-serif;max-width:1200px;margin:auto;padding:0 1em}"
             "nav ul{columns:2}img{max-width:100%;height:auto}figure{margin:1em 0}"
             "table{border-collapse:collapse;font-size:12px;margin-bottom:1em}td,th{border:1px solid #ccc;"
             "padding:2px 6px}th{background:#f3f3f3}h2{border-bottom:1px solid #ddd;margin-top:2em}")
    index = out / "index.html"
    write_text(index, "<!doctype html><html><head><meta charset='utf-8'><title>srfm report: "
               f"{html.escape(title)}</title><style>{style}</style></head><body>" + "\n".join(body)
               + "</body></html>")
    files.append(index)
    return ReportResult(out, files, len(ok), len(bad), message)
