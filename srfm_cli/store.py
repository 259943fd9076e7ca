"""The results store (docs/results-store.md): the only module that reads or writes Parquet.

One folder per study under the results root::

    <root>/<study>/
        study.toml          the study file as given
        resolved.json       the expanded runs, their ids and configurations, the package version
        runs.parquet        the run index: one row per run (rebuilt from runs/ after every change)
        runs/<id>.json      one run's summary row (written last: its presence marks the run done)
        timeseries/<id>.parquet   one run's time series (a ``run_id`` column, SI units, radians)

Every file is written to a temporary name in the same folder and renamed into place, so a
study killed at any instant leaves only complete files (and stray ``*.tmp`` files that are
removed on the next run). A writer holds ``<study>/.lock`` (an advisory lock, released when its
process ends, however it ends): a second writer of the same study is refused.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import threading
from datetime import datetime
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from .errors import StoreError

if TYPE_CHECKING:
    import pandas as pd

RUNS_FILE = "runs.parquet"
TS_DIR = "timeseries"
SUMMARY_DIR = "runs"
LOCK_FILE = ".lock"
FORCE_FILE = ".force"  # a `srfm run --force` under way (or interrupted): older runs are to be redone


def results_root(option: str | Path | None = None) -> Path:
    """The results root: the option, else $SRFM_RESULTS, else ./results."""
    if option is not None:
        return Path(option)
    return Path(os.environ.get("SRFM_RESULTS", "results"))


def _atomic_write_bytes(path: Path, data: bytes) -> None:
    # rename makes the file appear whole or not at all to any reader, a killed process
    # included; no fsync (it cost ~20 ms per run here): after a power loss a truncated file
    # is caught by stored_ids(), which parses every summary and opens every time series, and
    # that run is computed again
    def write(tmp):
        with open(tmp, "wb") as fh:
            fh.write(data)

    _written(path, write)


def _written(path: Path, write) -> None:
    """``write(tmp)`` to a temporary file beside ``path``, then rename it to ``path``. A failure (a
    full disk, a read-only root) leaves neither a torn file nor the temporary one, and raises
    StoreError naming the path and the cause."""
    tmp = _temporary(path)
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException as exc:  # (pyarrow's IO errors are OSErrors too; Ctrl-C leaves no temporary file)
        with contextlib.suppress(OSError):
            tmp.unlink(missing_ok=True)
        if isinstance(exc, OSError):
            raise StoreError(f"{path}: cannot write ({getattr(exc, 'strerror', None) or exc})") from None
        raise


def _temporary(path: Path) -> Path:
    """A temporary name beside ``path``, unique per process and thread."""
    return path.with_name(f"{path.name}.{os.getpid()}-{threading.get_ident()}.tmp")


def _atomic_write_table(path: Path, table: pa.Table, dictionary=True) -> None:
    _written(path, lambda tmp: pq.write_table(table, tmp, compression="zstd", use_dictionary=dictionary))


# pyarrow's array() from Python lists or numpy arrays imports pandas (~0.5 s a process); the
# builders below use Arrow's buffer layout directly, so that `srfm run` never loads pandas

def _float_array(values: np.ndarray) -> pa.Array:
    """A float64 Arrow array over ``values`` (contiguous; no copy, NaN stays NaN)."""
    values = np.ascontiguousarray(values, dtype=np.float64)
    return pa.Array.from_buffers(pa.float64(), len(values), [None, pa.py_buffer(values)])


def _repeated_string(value: str, n: int) -> pa.Array:
    """A string Arrow array of ``n`` copies of ``value`` (64-bit offsets past 2^31 bytes)."""
    data = value.encode()
    small = n * len(data) < 2**31
    offsets = np.arange(n + 1, dtype=np.int32 if small else np.int64) * len(data)
    kind = pa.string() if small else pa.large_string()
    return pa.Array.from_buffers(kind, n, [None, pa.py_buffer(offsets), pa.py_buffer(data * n)])


def _rows_table(rows: list[dict]) -> pa.Table:
    """A table of JSON-able rows (columns in the first row's key order, a missing key null):
    Arrow's JSON reader, reading them as one block (up to 1 GiB, a few hundred thousand runs)
    so that every column's type is inferred from all rows: ints among floats become float64,
    ints with nulls stay int64, and a column of strings stays a string column (the reader
    would otherwise take date-like strings for timestamps)."""
    import io

    import pyarrow.json as pj

    if not rows:
        return pa.table({})
    keys = dict.fromkeys(k for row in rows for k in row)
    values = {k: [row[k] for row in rows if row.get(k) is not None] for k in keys}
    text = [k for k, v in values.items() if v and all(isinstance(x, str) for x in v)]
    schema = pa.schema([(k, pa.string()) for k in text])
    data = "\n".join(json.dumps(row) for row in rows).encode() + b"\n"
    table = pj.read_json(io.BytesIO(data), read_options=pj.ReadOptions(block_size=min(len(data) + 1, 2**30)),
                         parse_options=pj.ParseOptions(explicit_schema=schema))
    return table.select(list(keys))  # the reader puts the explicitly typed columns first


def _same_file(fh, path: Path) -> bool:
    """Whether the open file ``fh`` is still the file at ``path`` (not removed or replaced)."""
    try:
        return os.fstat(fh.fileno()).st_ino == os.stat(path).st_ino
    except OSError:
        return False


def _json_safe(v):
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, dict):
        return {k: _json_safe(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_json_safe(x) for x in v]
    return v


class StudyStore:
    """Read and write one study's folder."""

    def __init__(self, folder: str | Path):
        self.folder = Path(folder)

    @property
    def runs_path(self) -> Path:
        return self.folder / RUNS_FILE

    def timeseries_path(self, run_id: str) -> Path:
        return self.folder / TS_DIR / f"{run_id}.parquet"

    def summary_path(self, run_id: str) -> Path:
        return self.folder / SUMMARY_DIR / f"{run_id}.json"

    # ------------------------------------------------------------------ writing
    @contextlib.contextmanager
    def lock(self):
        """Hold the study folder for writing (creating it); StoreError if the results root is
        unusable or another process holds the folder."""
        import fcntl

        root = self.folder.parent
        if root.exists() and not root.is_dir():
            raise StoreError(f"{root}: the results root is a file, not a folder (give --results a folder)")
        path = self.folder / LOCK_FILE
        fh = None
        held = False  # only the holder removes the lock file (a refused run leaves it to the holder)
        try:
            for _ in range(10):
                try:
                    self.folder.mkdir(parents=True, exist_ok=True)
                    fh = open(path, "a+")  # noqa: SIM115 - held for the context
                except OSError as exc:
                    raise StoreError(f"{self.folder}: cannot write the study folder ({exc.strerror or exc})") from None
                try:
                    fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
                except OSError:
                    fh.seek(0)
                    holder = fh.read().strip() or "another process"
                    fh.close()
                    fh = None
                    raise StoreError(f"{self.folder}: another `srfm run` of this study is writing it ({holder}); "
                                     "wait for it to finish (its runs will then be kept)") from None
                if _same_file(fh, path):
                    held = True
                    break
                fh.close()  # the holder removed the file between our open and our lock: take the new one
                fh = None
            if fh is None:
                raise StoreError(f"{self.folder}: cannot take the study folder's lock {path}")
            fh.seek(0)
            fh.truncate()
            fh.write(f"pid {os.getpid()}, since {datetime.now().isoformat(timespec='seconds')}\n")
            fh.flush()
            yield self
        finally:
            if fh is not None:
                with contextlib.suppress(OSError):
                    if held and _same_file(fh, path):
                        path.unlink()  # no lock file names a process that has ended
                fh.close()  # releases the lock

    def prepare(self, study_text: str, resolved: dict) -> None:
        """Create the folder, keep the study file as given and its resolved form; drop stray temp files."""
        try:
            (self.folder / TS_DIR).mkdir(parents=True, exist_ok=True)
            (self.folder / SUMMARY_DIR).mkdir(parents=True, exist_ok=True)
            for tmp in self.folder.rglob("*.tmp"):
                tmp.unlink(missing_ok=True)
            _atomic_write_bytes(self.folder / "study.toml", study_text.encode())
            _atomic_write_bytes(self.folder / "resolved.json", json.dumps(_json_safe(resolved), indent=1).encode())
        except OSError as exc:
            raise StoreError(f"{self.folder}: cannot write the study folder ({exc.strerror or exc})") from None

    def write_run(self, run_id: str, summary: dict, columns: tuple[str, ...] = (),
                  block: np.ndarray | None = None) -> None:
        """Store one run: its time series first (``block``, shape (samples, len(columns)),
        best column-major: pyarrow then takes every column as it is), then its summary row
        (the completion mark)."""
        if block is not None and len(block):
            if block.ndim != 2 or block.shape[1] != len(columns):
                raise ValueError(f"run {run_id}: {len(columns)} column names for a block of shape {block.shape}")
            table = {"run_id": _repeated_string(run_id, len(block))}
            block = np.asfortranarray(block, dtype=float)
            table.update({c: _float_array(block[:, i]) for i, c in enumerate(columns)})
            # float samples do not repeat: dictionary-encode only the run id (smaller and faster)
            _atomic_write_table(self.timeseries_path(run_id), pa.table(table), dictionary=["run_id"])
            summary = {**summary, "timeseries": f"{TS_DIR}/{run_id}.parquet"}
        else:
            summary = {**summary, "timeseries": None}
        _atomic_write_bytes(self.summary_path(run_id), json.dumps(_json_safe(summary)).encode())
        # a run that has no time series now keeps its old file until the index no longer names
        # it (rebuild_index removes it): a reader of the index meanwhile finds what it names

    def writer(self) -> str | None:
        """Who is writing this study now: the line of the ``srfm run`` that holds its lock (whose
        process is alive on this machine), or None. Reading it takes no lock, so it never makes a
        starting ``srfm run`` refuse."""
        try:
            text = (self.folder / LOCK_FILE).read_text().strip()
        except OSError:
            return None
        try:
            pid = int(text.split(",")[0].removeprefix("pid").strip())
            os.kill(pid, 0)
        except (ValueError, ProcessLookupError):
            return None  # a lock file left by a process that has ended
        except PermissionError:
            pass  # alive, another user's
        return text

    def mark_force(self) -> None:
        """Mark the start of a ``--force`` rerun: until :meth:`clear_force`, a run stored before
        it does not count as stored (an interrupted ``--force`` is completed by the next run)."""
        _atomic_write_bytes(self.folder / FORCE_FILE, datetime.now().isoformat().encode())

    def clear_force(self) -> None:
        with contextlib.suppress(OSError):
            (self.folder / FORCE_FILE).unlink(missing_ok=True)

    def stored_ids(self) -> set[str]:
        """Ids of runs whose summary is complete and whose time series (if any) opens (and, after
        an interrupted ``--force``, that were stored since it began)."""
        out = set()
        folder = self.folder / SUMMARY_DIR
        if not folder.is_dir():
            return out
        try:
            since = (self.folder / FORCE_FILE).stat().st_mtime_ns
        except OSError:
            since = None
        for path in folder.glob("*.json"):
            try:
                if since is not None and path.stat().st_mtime_ns < since:
                    continue
            except OSError:
                continue
            if self.complete_summary(path.stem) is not None:  # unreadable: compute the run again
                out.add(path.stem)
        return out

    def complete_summary(self, run_id: str) -> dict | None:
        """The stored summary of ``run_id`` if the run is complete (its summary reads and its time
        series, if any, opens), else None."""
        try:
            summary = json.loads(self.summary_path(run_id).read_text())
            if summary.get("timeseries") is not None:
                pq.read_metadata(self.folder / summary["timeseries"])
        except Exception:  # noqa: BLE001 - missing, torn or being rewritten: not there
            return None
        return summary

    def adopt(self, other: StudyStore, run_id: str, identity: dict, version: str) -> bool:
        """Take run ``run_id`` as ``other`` (another study of the results root) stored it: the same
        run id is the same configuration, so its time series and results are this study's too, if
        this ``version`` of srfm computed it and it is no srfm defect (status ``error``), and no
        ``srfm run`` is writing ``other`` now. ``identity`` replaces what names the run in its study
        (study, controller, sweep values, configuration: first, in the order of a computed row);
        keys of the other study's sweep (dotted) are dropped. False if the run is not taken (the
        copy is atomic: a failure leaves no file, but a full disk raises StoreError)."""
        if other.writer() is not None:
            return False
        summary = other.complete_summary(run_id)
        if summary is None or summary.get("version") != version or summary.get("status") == "error":
            return False
        try:
            data = (other.folder / summary["timeseries"]).read_bytes() if summary.get("timeseries") else None
        except OSError:
            return False
        if data is not None:
            _atomic_write_bytes(self.timeseries_path(run_id), data)
        row = {**identity, **{k: v for k, v in summary.items() if "." not in k and k not in identity}}
        _atomic_write_bytes(self.summary_path(run_id), json.dumps(_json_safe(row)).encode())
        return True

    def rebuild_index(self) -> list[dict]:
        """Rebuild runs.parquet from the run summaries on disk, in the study's run order, and
        return its rows; the column ``in_study`` tells the current study's runs from those of
        earlier versions (which stay on disk and in the index: reports show the current
        study's runs only). Built with pyarrow alone: `srfm run` never imports pandas."""
        rows = []
        order = {}
        resolved = self.folder / "resolved.json"
        if resolved.exists():
            order = {r["run_id"]: i for i, r in enumerate(json.loads(resolved.read_text())["runs"])}
        for path in (self.folder / SUMMARY_DIR).glob("*.json"):
            try:
                rows.append(json.loads(path.read_text()))
            except (OSError, ValueError):
                continue
        rows.sort(key=lambda r: (order.get(r.get("run_id"), len(order)), str(r.get("run_id"))))
        names = [*dict.fromkeys(k for row in rows for k in row if k != "in_study"), "in_study"]
        rows = [{k: row.get(k) for k in names[:-1]} | {"in_study": row.get("run_id") in order if order else True}
                for row in rows]
        try:
            table = _rows_table(rows)
        except (pa.ArrowInvalid, pa.ArrowTypeError) as exc:
            raise StoreError(f"{self.folder}/{SUMMARY_DIR}: run summaries that do not form one table ({exc})") from None
        _atomic_write_table(self.runs_path, table)
        for row in rows:  # time series that no summary names any more (a run that now has none)
            if row.get("timeseries") is None and row.get("run_id"):
                with contextlib.suppress(OSError):
                    self.timeseries_path(str(row["run_id"])).unlink(missing_ok=True)
        return rows

    # ------------------------------------------------------------------ reading
    def runs_columns(self) -> list[str]:
        """Column names of the run index (reads only its schema)."""
        self._require_index()
        try:
            return pq.read_schema(self.runs_path).names
        except Exception as exc:  # noqa: BLE001
            raise StoreError(f"{self.runs_path}: unreadable run index ({exc})") from None

    def runs(self, columns: list[str] | None = None) -> pd.DataFrame:
        """The run index (only ``columns`` if given)."""
        self._require_index()
        try:
            schema = pq.read_schema(self.runs_path)
            cols = None if columns is None else [c for c in columns if c in schema.names]
            return pq.read_table(self.runs_path, columns=cols).to_pandas()
        except Exception as exc:  # noqa: BLE001
            raise StoreError(f"{self.runs_path}: unreadable run index ({exc})") from None

    def timeseries_arrays(self, run_id: str, columns: list[str]) -> dict[str, np.ndarray]:
        """Columns of one run's time series as numpy arrays (no DataFrame: the report reads
        hundreds of runs one group at a time)."""
        path = self.timeseries_path(run_id)
        try:
            table = pq.read_table(path, columns=columns)
        except FileNotFoundError:
            raise StoreError(f"{path}: missing time series of run {run_id}") from None
        except Exception as exc:  # noqa: BLE001
            raise StoreError(f"{path}: unreadable time series ({exc})") from None
        return {c: table.column(c).to_numpy() for c in columns}

    def _require_index(self) -> None:
        if not self.runs_path.exists():
            raise StoreError(f"{self.folder}: not a study folder (no {RUNS_FILE}); run `srfm run STUDY.toml` first")

    def _require_study(self) -> None:
        """A study folder has its run index, or at least the summaries of a first run under way."""
        if not (self.folder / SUMMARY_DIR).is_dir():
            self._require_index()

    def run_row(self, run_id: str) -> dict:
        """One run's row of the index, from its summary file."""
        path = self.summary_path(run_id)
        try:
            return json.loads(path.read_text())
        except FileNotFoundError:
            self._require_study()
            raise StoreError(f"{self.folder}: no run {run_id!r} in this study folder") from None
        except (OSError, ValueError) as exc:
            raise StoreError(f"{path}: unreadable run summary ({exc})") from None

    def timeseries(self, run_id: str, columns: list[str] | None = None) -> pd.DataFrame:
        """One run's time series (only ``columns`` if given)."""
        path = self.timeseries_path(run_id)
        try:
            return pq.read_table(path, columns=columns).to_pandas()
        except FileNotFoundError:
            raise StoreError(f"{path}: missing time series of run {run_id}") from None
        except Exception as exc:  # noqa: BLE001
            raise StoreError(f"{path}: unreadable time series ({exc})") from None


def list_studies(root: Path) -> list[Path]:
    """Study folders under the results root (those with a run index)."""
    if root.exists() and not root.is_dir():
        raise StoreError(f"{root}: the results root is a file, not a folder")
    if not root.is_dir():
        return []
    return sorted(p for p in root.iterdir() if (p / RUNS_FILE).exists())
