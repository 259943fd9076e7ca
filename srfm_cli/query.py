"""The results root as one database: DuckDB views over every study's files (``srfm query``).

Two views:

* ``runs``: one row per run of every study in the root (runs.parquet of each study folder, its
  columns united by name: a study's sweep keys are NULL in the others);
* ``timeseries``: one row per recorded sample of those runs, with the columns ``run_id`` and
  ``study``.

Runs of an earlier version of a study (``in_study = false``) are left out unless
``all_versions``; the views ``runs_all`` and ``timeseries_all`` always hold every stored run.
The files are read in place, nothing is copied or written.
"""

from __future__ import annotations

from pathlib import Path

from .errors import StoreError
from .store import RUNS_FILE, TS_DIR, list_studies


def _sql_list(paths: list[str]) -> str:
    return "[" + ", ".join("'" + p.replace("'", "''") + "'" for p in paths) + "]"


def connect(root: Path, all_versions: bool = False):
    """An in-memory DuckDB connection with the views of the module's docstring over ``root``."""
    try:
        import duckdb
    except ImportError:  # pragma: no cover - a dependency of srfm
        raise StoreError("srfm query needs duckdb: pip install duckdb") from None
    import pyarrow.parquet as pq

    # (an index without columns, of a study interrupted before its first run, holds nothing)
    studies = [s for s in list_studies(root) if len(pq.read_schema(s / RUNS_FILE).names)]
    if not studies:
        raise StoreError(f"{root}: no studies in the results root (srfm run STUDY.toml writes one)")
    con = duckdb.connect()
    con.execute(f"CREATE VIEW runs_all AS SELECT * FROM read_parquet({_sql_list([str(s / RUNS_FILE) for s in studies])}, "
                "union_by_name = true)")
    columns = {row[0] for row in con.execute("DESCRIBE runs_all").fetchall()}
    current = "WHERE in_study IS NOT FALSE" if "in_study" in columns and not all_versions else ""
    con.execute(f"CREATE VIEW runs AS SELECT * FROM runs_all {current}")
    files = [str(p) for s in studies for p in sorted((s / TS_DIR).glob("*.parquet"))]
    # a sample belongs to the run whose index row names its file (a batch may still hold an older
    # summary's samples of a run stored again since); the study is the one the index names
    if files and "timeseries" in columns:
        keys = "run_id, study" + (", in_study" if "in_study" in columns else "")
        con.execute(f"CREATE VIEW _files_all AS SELECT {keys}, "
                    f"regexp_replace(filename, '[^/\\\\]+$', '') || timeseries AS _file "
                    f"FROM read_parquet({_sql_list([str(s / RUNS_FILE) for s in studies])}, union_by_name = true, "
                    f"filename = true) WHERE timeseries IS NOT NULL")
        for name, where in (("timeseries_all", ""), ("timeseries", current)):
            con.execute(f"CREATE VIEW {name} AS SELECT t.* EXCLUDE (filename), f.study "
                        f"FROM read_parquet({_sql_list(files)}, union_by_name = true, filename = true) t "
                        f"JOIN (SELECT * FROM _files_all {where}) f ON t.run_id = f.run_id AND t.filename = f._file")
    else:
        for name in ("timeseries_all", "timeseries"):
            con.execute(f"CREATE VIEW {name} AS SELECT NULL::VARCHAR AS run_id, NULL::VARCHAR AS study LIMIT 0")
    return con


def query(root: Path, sql: str, all_versions: bool = False):
    """The result of ``sql`` over the views of :func:`connect`, as a pandas DataFrame. A bad
    query raises StoreError with DuckDB's message."""
    import duckdb

    try:
        con = connect(root, all_versions)
    except duckdb.Error as exc:  # the studies' files do not form the views (e.g. one column's types differ)
        raise StoreError(f"{root}: the studies' run indexes cannot be read as one table ({_first(exc)})") from None
    try:
        return con.execute(sql).df()
    except duckdb.Error as exc:
        raise StoreError(f"query: {_first(exc)}") from None
    finally:
        con.close()


def _first(exc: Exception) -> str:
    return str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
