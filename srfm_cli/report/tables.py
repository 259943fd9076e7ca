"""The report's tables as files: CSV always, Markdown and LaTeX for the short tables, Parquet for
the per-run ones."""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from ..files import make_folder, write_whole


def _write_table(df: pd.DataFrame, folder: Path, name: str, floatfmt: str = ".3g", parquet=False) -> list[Path]:
    """Each file written whole or not at all (OutputError names the file that could not be)."""
    make_folder(folder)
    out = []
    csv = folder / f"{name}.csv"
    write_whole(csv, lambda tmp: df.to_csv(tmp, index=False))
    out.append(csv)
    if parquet:
        pq_path = folder / f"{name}.parquet"
        write_whole(pq_path, lambda tmp: df.to_parquet(tmp, index=False))
        out.append(pq_path)
    else:
        md, tex = folder / f"{name}.md", folder / f"{name}.tex"
        write_text(md, df.to_markdown(index=False, floatfmt=floatfmt) + "\n")
        write_text(tex, df.to_latex(index=False, float_format=lambda v: format(v, floatfmt), escape=True))
        out += [md, tex]
    return out


def write_text(path: Path, text: str) -> None:
    """``text`` into ``path`` (UTF-8), whole or not at all."""
    write_whole(path, lambda tmp: tmp.write_text(text, encoding="utf-8"))
