"""The report's tables as files: CSV always, Markdown and LaTeX for the short tables, Parquet for
the per-run ones."""

from __future__ import annotations

from pathlib import Path

import pandas as pd


def _write_table(df: pd.DataFrame, folder: Path, name: str, floatfmt: str = ".3g", parquet=False) -> list[Path]:
    folder.mkdir(parents=True, exist_ok=True)
    out = []
    csv = folder / f"{name}.csv"
    df.to_csv(csv, index=False)
    out.append(csv)
    if parquet:
        pq_path = folder / f"{name}.parquet"
        df.to_parquet(pq_path, index=False)
        out.append(pq_path)
    else:
        md, tex = folder / f"{name}.md", folder / f"{name}.tex"
        md.write_text(df.to_markdown(index=False, floatfmt=floatfmt) + "\n")
        tex.write_text(df.to_latex(index=False, float_format=lambda v: format(v, floatfmt), escape=True))
        out += [md, tex]
    return out
