"""Sensitivity of each error, deflection and effort to the drawn plant parameters (fig18 and the
sensitivity table), per controller variant, cell and delta.

- ``sampling = "sobol"``: Sobol first-order (S1) and total (ST) indices from the Saltelli design
  (SALib's ``sobol.analyze``; 95% intervals by its bootstrap).
- ``sampling = "lhs"`` or ``"random"``: given-data first-order indices by RBD-FAST (SALib's
  ``rbd_fast.analyze``) and Spearman's rank correlation (the sign says which way the output moves).

How failures enter: only runs with status ``ok`` and a finite value count. A Saltelli design is
analysed over its complete blocks (a base sample and its D + 2 evaluations); a block with a failed
run is left out whole, so the estimator keeps its structure. Given-data methods use the ok runs.
Either way the indices are those of the runs that finished, conditioned on finishing; the table
says how many were used and left out, and where runs failed an extra output, the failure
indicator (1: not ok) over every run, says which parameter drives the failures. RBD-FAST needs
``MIN_USED`` ok runs, the rank correlation ``MIN_RANK``, Sobol ``MIN_BLOCKS`` complete blocks;
with fewer an index is not computed. RBD-FAST's spread on Ishigami's function from
Latin-hypercube draws: about 0.1-0.2 at 32 runs, 0.03 at 256.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pandas as pd

from ..study import DRAW_PREFIX
from .drawing import _save, _setup_matplotlib

# the outputs analysed: (run-index column, label)
OUTPUTS = (
    ("e_xb_median", "base x error, median"),
    ("e_yb_median", "base y error, median"),
    ("e_theta0_median", "attitude error, median"),
    ("e_xe_actual_tail_max", "end-effector x error (actual), tail max"),
    ("e_ye_actual_tail_max", "end-effector y error (actual), tail max"),
    ("u1_tip_max", "tip deflection link 1, max"),
    ("u2_tip_max", "tip deflection link 2, max"),
    ("effort", "control effort"),
)
FAILED = "not_ok"  # the failure indicator's output
MIN_USED = 16  # RBD-FAST: fewest ok runs
MIN_RANK = 5  # the rank correlation: fewest ok runs
MIN_BLOCKS = 8  # Sobol: fewest complete Saltelli blocks
RESAMPLES = 100  # the bootstrap's resamples for the 95% intervals (SALib's default)
RBD_M = 6  # RBD-FAST's harmonics (10 is SALib's default: a larger spread below a few hundred runs)


def plant_keys(runs: pd.DataFrame) -> list[str]:
    """The drawn keys of the study, from the run index's ``draw.`` columns."""
    return [c[len(DRAW_PREFIX):] for c in runs.columns if c.startswith(DRAW_PREFIX)]


def sensitivity_table(runs: pd.DataFrame, sampling: str, outputs=OUTPUTS, seed: int = 0, base: int = 0) -> pd.DataFrame:
    """One row per cell, controller variant, delta, output and drawn key: the indices, their
    95% intervals and the runs used and left out (see the module's text). ``base``: a Saltelli
    design's base samples N (a block missing from the store counts as left out)."""
    return tidy(sensitivity_rows(runs, sampling, outputs, seed, base))


def sensitivity_parts(runs: pd.DataFrame, outputs=OUTPUTS) -> list[pd.DataFrame]:
    """What :func:`sensitivity_rows` needs of the runs, a part per controller variant (the
    report's workers analyse them in parallel with the scan of the time series)."""
    keys = plant_keys(runs)
    if not keys or "sample" not in runs.columns:
        return []
    cols = ["cell", "variant", "delta", "status", "sample", *(DRAW_PREFIX + k for k in keys),
            *(c for c, _ in outputs if c in runs.columns)]
    return [g[cols] for _, g in runs.groupby("variant", sort=False)]


def tidy(out: pd.DataFrame) -> pd.DataFrame:
    """The table without a cell or delta column that says nothing (one value)."""
    if len(out) and not (out["cell"] != "").any():
        out = out.drop(columns="cell")
    if len(out) and out["delta"].nunique() == 1:
        out = out.drop(columns="delta")
    return out.reset_index(drop=True)


def sensitivity_rows(runs: pd.DataFrame, sampling: str, outputs=OUTPUTS, seed: int = 0, base: int = 0) -> pd.DataFrame:
    """:func:`sensitivity_table` before :func:`tidy`."""
    keys = plant_keys(runs)
    if not keys or "sample" not in runs.columns:
        return pd.DataFrame()
    cols = [DRAW_PREFIX + k for k in keys]
    rows = []
    groups = ["cell", "variant", "delta"]
    for (cell, variant, delta), g in runs.groupby(groups, sort=False):
        g = g.sort_values("sample")
        ok = g["status"].to_numpy() == "ok"
        # where runs failed, which parameter drives the failures (the 0/1 indicator over every run)
        for column, label in [*outputs, *([(FAILED, "run did not finish ok (0/1)")] if not ok.all() else [])]:
            if column == FAILED:
                y = (~ok).astype(float)
            elif column in g.columns:
                y = np.where(ok, pd.to_numeric(g[column], errors="coerce").to_numpy(float), np.nan)
            else:
                continue
            head = {"cell": cell, "controller": variant, "delta": delta, "output": label, "metric": column}
            if sampling == "sobol":
                found = _sobol(g["sample"].to_numpy(int), y, keys, seed, base)
            else:
                found = _given_data(g[cols].to_numpy(float), y, keys, seed)
            for key, values in found.items():
                rows.append({**head, "parameter": key, **values})
    return pd.DataFrame(rows)


def _sobol(sample: np.ndarray, y: np.ndarray, keys: list[str], seed: int, base: int = 0) -> dict[str, dict]:
    """S1 and ST over the complete blocks of the Saltelli design (rows ``sample`` of it; ``base``
    blocks in all, if known)."""
    from SALib.analyze import sobol

    d = len(keys)
    block = d + 2
    n = max(base, int(sample.max()) // block + 1 if len(sample) else 0)
    full = np.full(n * block, np.nan)
    full[sample] = y
    blocks = full.reshape(n, block)
    keep = np.all(np.isfinite(blocks), axis=1)
    used, left = int(keep.sum()), int(n - keep.sum())
    count = {"runs used": used * block, "runs left out": (n - used) * block}
    if used < MIN_BLOCKS or np.ptp(blocks[keep]) == 0.0:
        why = f"{used} complete blocks of {n}" if used < MIN_BLOCKS else "the output does not vary"
        return {k: {"S1": np.nan, "S1 95%": np.nan, "ST": np.nan, "ST 95%": np.nan, **count, "note": why}
                for k in keys}
    problem = {"num_vars": d, "names": keys, "bounds": [[0.0, 1.0]] * d}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        si = sobol.analyze(problem, blocks[keep].ravel(), calc_second_order=False, num_resamples=RESAMPLES, seed=seed)
    note = f"{left} of {n} blocks left out (a failed run)" if left else ""
    return {k: {"S1": float(si["S1"][j]), "S1 95%": float(si["S1_conf"][j]), "ST": float(si["ST"][j]),
                "ST 95%": float(si["ST_conf"][j]), **count, "note": note} for j, k in enumerate(keys)}


def _given_data(x: np.ndarray, y: np.ndarray, keys: list[str], seed: int) -> dict[str, dict]:
    """RBD-FAST first-order indices and Spearman's rank correlation from the ok runs' draws."""
    from SALib.analyze import rbd_fast
    from scipy.stats import spearmanr

    ok = np.isfinite(y) & np.all(np.isfinite(x), axis=1)
    used = int(ok.sum())
    count = {"runs used": used, "runs left out": int((~ok).sum())}
    nan = {k: {"S1": np.nan, "S1 95%": np.nan, "rank correlation": np.nan, **count} for k in keys}
    if used < MIN_RANK or np.ptp(y[ok]) == 0.0:
        why = f"{used} ok runs (at least {MIN_RANK} needed)" if used < MIN_RANK else "the output does not vary"
        return {k: {**v, "note": why} for k, v in nan.items()}
    xs, ys = x[ok], y[ok]
    notes = [f"{count['runs left out']} runs left out (not ok)"] if count["runs left out"] else []
    si = None
    if used >= MIN_USED:
        problem = {"num_vars": len(keys), "names": keys, "bounds": [[float(c.min()), float(c.max())] for c in xs.T]}
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            si = rbd_fast.analyze(problem, xs, ys, M=RBD_M, num_resamples=RESAMPLES, seed=seed)
    else:
        notes.append(f"S1 not computed: {used} ok runs (at least {MIN_USED} needed)")
    out = {}
    for j, k in enumerate(keys):
        rho = spearmanr(xs[:, j], ys).statistic if np.ptp(xs[:, j]) > 0 else np.nan
        out[k] = {**nan[k], "rank correlation": float(rho), "note": "; ".join(notes)}
        if si is not None:
            out[k].update({"S1": float(si["S1"][j]), "S1 95%": float(si["S1_conf"][j])})
    return out


def sensitivity_title(sampling: str, keys: list[str] | None = None) -> str:
    if sampling == "sobol":
        how = ("Sobol indices from the Saltelli design (SALib): S1 first-order, ST total, with 95% bootstrap "
               "half-widths; a block of the design with a failed run is left out whole")
    else:
        how = ("given-data indices from the draws: S1 by RBD-FAST (SALib) with a 95% bootstrap half-width, and "
               "Spearman's rank correlation (its sign: the output grows or shrinks with the parameter); runs that "
               "did not finish ok are left out")
    drawn = f" ({', '.join(keys)})" if keys else ""
    return f"Which drawn plant parameter{drawn} drives each output, per controller: {how}"


def sensitivity_tasks(runs: pd.DataFrame, table: pd.DataFrame, sampling: str, folder: Path) -> list:
    if table.empty:
        return []
    return [(sensitivity_figure, (table, sampling, folder))]


def sensitivity_figure(table: pd.DataFrame, sampling: str, folder: Path) -> list[Path]:
    """A heat map per controller variant (and cell): parameters by outputs, the total index (Sobol)
    or the first-order one (given data)."""
    plt = _setup_matplotlib()
    import seaborn as sns

    value = "ST" if sampling == "sobol" else "S1"
    by = [c for c in ("cell", "delta") if c in table.columns] + ["controller"]
    panels = list(table.groupby(by, sort=False))
    keys = list(dict.fromkeys(table["parameter"]))
    outputs = list(dict.fromkeys(table["output"]))
    cols = min(len(panels), 3)
    rows = -(-len(panels) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(5.2 * cols + 1, 0.45 * len(keys) * rows + 3.2 * rows),
                             layout="constrained", squeeze=False)
    for ax, (name, g) in zip(axes.flat, panels, strict=False):
        shown = value if g[value].notna().any() else "rank correlation"  # (too few runs for RBD-FAST)
        grid = g.pivot_table(index="parameter", columns="output", values=shown, sort=False, dropna=False).reindex(
            index=keys, columns=outputs).dropna(axis=1, how="all")
        if shown == value:
            sns.heatmap(grid.clip(lower=0.0), ax=ax, vmin=0.0, vmax=1.0, cmap="rocket_r", annot=True, fmt=".2f",
                        annot_kws={"fontsize": 7})
        else:
            sns.heatmap(grid, ax=ax, vmin=-1.0, vmax=1.0, cmap="vlag", annot=True, fmt="+.2f", annot_kws={"fontsize": 7})
        title = " / ".join(str(x) for x in (name if isinstance(name, tuple) else (name,)))
        errors = g[g["metric"] != FAILED]
        used, left = int(errors["runs used"].min()), int(errors["runs left out"].max())
        title += f" ({used} runs used" + (f", {left} not ok left out)" if left else ")")
        ax.set_title(title + ("" if shown == value else " (rank correlation: too few runs for S1)"), fontsize=9)
        ax.set(xlabel="", ylabel="")
        ax.tick_params(axis="x", labelrotation=60, labelsize=7)
        ax.tick_params(axis="y", labelsize=8)
    for ax in list(axes.flat)[len(panels):]:
        ax.axis("off")
    what = "total Sobol index ST" if sampling == "sobol" else "first-order index S1 (RBD-FAST, given data)"
    fig.suptitle(f"Sensitivity to the drawn plant parameters: {what} (negative estimates drawn as 0)", fontsize=10)
    files = _save(fig, folder, "fig18_sensitivity")
    plt.close(fig)
    return files


def sensitivity_digest(table: pd.DataFrame, sampling: str, top: int = 3) -> pd.DataFrame:
    """The table as the documents show it: per controller (cell, delta) and output, the ``top``
    parameters by their index (ST for Sobol, S1 for given data), "key value"; the long form, every
    parameter with its intervals, stays in sensitivity.csv."""
    if table.empty:
        return table
    value = "ST" if sampling == "sobol" else "S1"
    by = [c for c in ("cell", "delta", "controller", "output") if c in table.columns]
    rows = []
    for name, g in table.groupby(by, sort=False):
        row = dict(zip(by, name, strict=True))
        g = g.assign(_rank=g[value] if g[value].notna().any() else g.get("rank correlation", g[value]).abs())
        ranked = g.dropna(subset=["_rank"]).sort_values("_rank", ascending=False)
        for i in range(top):
            text = "-"
            if i < len(ranked):
                r = ranked.iloc[i]
                parts = [f"{value} {r[value]:.2f}"] if np.isfinite(r[value]) else []
                if sampling == "sobol":
                    parts.append(f"S1 {r['S1']:.2f}")
                elif np.isfinite(r["rank correlation"]):
                    parts.append(f"rho {r['rank correlation']:+.2f}")
                text = f"{r['parameter']}: " + ", ".join(parts)
            row[f"#{i + 1}"] = text
        row["runs used"] = int(g["runs used"].iloc[0])
        row["left out"] = int(g["runs left out"].iloc[0])
        row["note"] = g["note"].iloc[0]
        rows.append(row)
    out = pd.DataFrame(rows)
    empty = [c for c in out.columns if c.startswith("#") and c != "#1" and (out[c] == "-").all()]
    return out.drop(columns=empty + ([] if (out["note"] != "").any() else ["note"]))


def failure_tasks(runs: pd.DataFrame, table: pd.DataFrame, folder: Path) -> list:
    """Where in the box the runs fail (fig19): per controller variant with failures, the draws
    over the two parameters with the largest failure index."""
    if table.empty or FAILED not in set(table["metric"]):
        return []
    panels = []
    for variant, g in table[table["metric"] == FAILED].groupby("controller", sort=False):
        rank = g["S1"] if g["S1"].notna().any() else g["rank correlation"].abs()
        top = list(g.assign(_r=rank).sort_values("_r", ascending=False)["parameter"][:2])
        if len(top) < 2:
            continue
        r = runs[runs["variant"] == variant]
        panels.append((variant, top, r[[DRAW_PREFIX + top[0], DRAW_PREFIX + top[1]]].to_numpy(float),
                       (r["status"] != "ok").to_numpy()))
    return [(failure_figure, (panels, folder))] if panels else []


def failure_figure(panels: list, folder: Path) -> list[Path]:
    plt = _setup_matplotlib()
    fig, axes = plt.subplots(1, len(panels), figsize=(max(7.0, 5.0 * len(panels)), 4.6), layout="constrained",
                             squeeze=False)
    for ax, (variant, top, xy, bad) in zip(axes[0], panels, strict=True):
        ax.scatter(xy[~bad, 0], xy[~bad, 1], s=12, color="#7f7f7f", alpha=0.7, linewidths=0, label="ok")
        ax.scatter(xy[bad, 0], xy[bad, 1], s=16, color="#d62728", marker="x", linewidths=1.0, label="not ok")
        ax.set(xlabel=top[0], ylabel=top[1], title=f"{variant}: {int(bad.sum())} of {len(bad)} runs not ok")
        ax.legend(fontsize=7, loc="upper right")
    fig.suptitle("Where the runs fail: each draw over the two parameters\nwith the largest failure index", fontsize=10)
    files = _save(fig, folder, "fig19_failures")
    plt.close(fig)
    return files
