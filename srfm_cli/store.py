"""The results store (docs/results-store.md): the only module that reads or writes Parquet.

One folder per study under the results root::

    <root>/<study>/
        study.toml          the study file as given
        resolved.json       the run grid: every run's id, controller, delta and sweep values; the version
        runs.parquet        the run index: one row per run (rebuilt from runs/ after every change)
        runs/<batch>.parquet        the summary rows of a batch of runs (written last: the batch's
                                    completion mark)
        timeseries/<batch>.parquet  the batch's time series: a ``run_id`` column, each run's
                                    samples contiguous, row groups of whole runs

Runs are stored in batches (up to :data:`BATCH_RUNS` runs, or :data:`BATCH_SECONDS` of work,
whichever comes first), so that a study of 100,000 runs is a few thousand files, not 200,000.
Every file is written to a temporary name in the same folder and renamed into place, so a
study killed at any instant leaves only complete files (and stray ``*.tmp`` files and time
series that no summary names, removed on the next run); a killed run loses the runs of the
batch it had not written yet. A run stored twice (``--force``) is the one of the later batch;
a batch none of whose runs is current any more is removed once the index no longer names it.
A writer holds ``<study>/.lock`` (an advisory lock, released when its process ends, however it
ends): a second writer of the same study is refused.

Stores of srfm 0.3 and earlier (one ``runs/<id>.json`` and one ``timeseries/<id>.parquet`` per
run) are read as they are, and converted to batches by the next ``srfm run`` of the study.
"""

from __future__ import annotations

import contextlib
import itertools
import json
import math
import os
import threading
import time
from collections import OrderedDict
from collections.abc import Mapping
from datetime import datetime
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from .errors import StoreError
from .files import write_whole

if TYPE_CHECKING:
    import pandas as pd

RUNS_FILE = "runs.parquet"
TS_DIR = "timeseries"
SUMMARY_DIR = "runs"
LOCK_FILE = ".lock"
FORCE_FILE = ".force"  # a `srfm run --force` under way (or interrupted): older runs are to be redone

BATCH_RUNS = 100  # runs per batch (two files: at most one file per 50 runs)
BATCH_SECONDS = 60.0  # a batch is written once its first run has waited this long (what a kill can lose)
BATCH_SAMPLES = 400_000  # or once it holds this many samples (a bound on its file: ~60 columns x 8 bytes each)
KEPT_SUMMARIES = 100  # summary batches a writer keeps in memory for the index's rebuild (~10,000 runs, ~22 MB)
GROUP_SAMPLES = 4096  # a row group closes after the run that brings it to this many samples
# where a run's samples are in its batch file (null in a store of srfm 0.3: a file per run)
LOCATION = ("timeseries_group", "timeseries_offset", "timeseries_rows")
BATCH_COLUMN = "batch"  # the index's column naming each run's summary batch


def results_root(option: str | Path | None = None) -> Path:
    """The results root: the option, else $SRFM_RESULTS, else ./results."""
    if option is not None:
        return Path(option)
    return Path(os.environ.get("SRFM_RESULTS", "results"))


def _atomic_write_bytes(path: Path, data: bytes) -> None:
    # rename makes the file appear whole or not at all to any reader, a killed process
    # included; no fsync (it cost ~20 ms per file here): after a power loss a batch truncated
    # before it was indexed is caught by stored_ids(), which opens every batch the index does
    # not name, and its runs are computed again (an indexed batch is trusted: it was read whole)
    def write(tmp):
        with open(tmp, "wb") as fh:
            fh.write(data)

    _written(path, write)


def _written(path: Path, write) -> None:
    """``write(tmp)`` to a temporary file beside ``path``, then rename it to ``path``. A failure (a
    full disk, a read-only root) leaves neither a torn file nor the temporary one, and raises
    StoreError naming the path and the cause (pyarrow's IO errors are OSErrors too)."""
    write_whole(path, write, _temporary(path), StoreError)


def _temporary(path: Path) -> Path:
    """A temporary name beside ``path``, unique per process and thread (``*.tmp``: what
    :meth:`StudyStore.prepare` clears)."""
    return path.with_name(f"{path.name}.{os.getpid()}-{threading.get_ident()}.tmp")


INDEX_GROUP = 4096  # rows of a row group of the run index (one run's row is read with its group)


def _atomic_write_table(path: Path, table: pa.Table) -> None:
    # (no dictionary encoding: a summary's columns are mostly distinct numbers and each run's own
    # configuration text, which zstd alone packs smaller; measured on 600 short runs' index of
    # 119 columns, 16.7 -> 9.8 ms to write, 548 -> 471 kB, and 10.1 -> 7.1 ms, 129 -> 115 kB, for
    # a batch of 100 summary rows)
    _written(path, lambda tmp: pq.write_table(table, tmp, compression="zstd", use_dictionary=False,
                                              row_group_size=INDEX_GROUP))


# pyarrow's array() from Python lists or numpy arrays imports pandas (~0.5 s a process); the
# builders below use Arrow's buffer layout directly, so that `srfm run` never loads pandas

def _float_array(values: np.ndarray) -> pa.Array:
    """A float64 Arrow array over ``values`` (contiguous; no copy, NaN stays NaN)."""
    values = np.ascontiguousarray(values, dtype=np.float64)
    return pa.Array.from_buffers(pa.float64(), len(values), [None, pa.py_buffer(values)])


def _int_array(values: np.ndarray) -> pa.Array:
    """An int64 Arrow array over ``values``."""
    values = np.ascontiguousarray(values, dtype=np.int64)
    return pa.Array.from_buffers(pa.int64(), len(values), [None, pa.py_buffer(values)])


def _run_id_array(ids: list[str], counts: list[int]) -> pa.Array:
    """A string Arrow array of ``counts[i]`` copies of ``ids[i]``, one id after the other."""
    data = [s.encode() for s in ids]
    lengths = np.repeat(np.array([len(d) for d in data], dtype=np.int64), counts)
    offsets = np.zeros(len(lengths) + 1, dtype=np.int64)
    np.cumsum(lengths, out=offsets[1:])
    small = offsets[-1] < 2**31
    kind = pa.string() if small else pa.large_string()
    body = b"".join(d * c for d, c in zip(data, counts, strict=True))
    return pa.Array.from_buffers(kind, len(lengths), [None, pa.py_buffer(offsets.astype(np.int32) if small else offsets),
                                                      pa.py_buffer(body)])


def _rows_table(rows: list[dict]) -> pa.Table:
    """A table of JSON-able rows (columns in the first row's key order, a missing key null, a
    non-finite number null), every column's type inferred from all rows: ints among floats
    become float64, ints with nulls stay int64, a column of strings stays a string column.

    A column of numbers, booleans or strings is built from its buffers (110-240 us a summary
    row of ~110 values; ``pa.array`` would import pandas, ~0.5 s a process); any other column
    (lists, tables, values of different kinds, an int beyond int64 or a float's range, text that
    is not UTF-8 or over 2 GiB) sends the whole batch through Arrow's JSON reader as before
    (460-700 us a row), whose rules decide then."""
    if not rows:
        return pa.table({})
    keys = dict.fromkeys(k for row in rows for k in row)
    if not keys:
        return _rows_table_json(rows, keys)
    columns = {}
    for key in keys:
        column = _column([row.get(key) for row in rows])
        if column is None:
            return _rows_table_json(rows, keys)
        columns[key] = column
    return pa.table(columns)


def _column(values: list) -> pa.Array | None:
    """One column of :func:`_rows_table` from its buffers, or None where the JSON reader's rules
    are needed: null, bool, int64, float64 (NaN and infinities null) or string."""
    values = [None if isinstance(v, float) and not math.isfinite(v) else v for v in values]
    kinds = {type(v) for v in values} - {type(None)}
    n = len(values)
    valid = np.array([v is not None for v in values], dtype=bool)
    if not kinds:
        return pa.nulls(n)
    if kinds == {str}:
        return _strings([v if v is not None else "" for v in values], valid)
    if kinds == {bool}:
        data = np.array([v is True for v in values], dtype=bool)
        return pa.Array.from_buffers(pa.bool_(), n, [_bits(valid), _bits(data)])
    if kinds == {int}:
        try:
            data = np.array([v if v is not None else 0 for v in values], dtype=np.int64)
        except OverflowError:
            return None
        return pa.Array.from_buffers(pa.int64(), n, [_bits(valid), pa.py_buffer(data)])
    if kinds <= {int, float, np.float64}:
        try:
            data = np.array([v if v is not None else np.nan for v in values], dtype=float)
        except OverflowError:
            return None
        return pa.Array.from_buffers(pa.float64(), n, [_bits(valid), pa.py_buffer(data)])
    return None


def _bits(mask: np.ndarray) -> pa.Buffer:
    """Arrow's bitmap (validity or boolean values) of the boolean ``mask``."""
    return pa.py_buffer(np.packbits(mask, bitorder="little"))


def _strings(values: list[str], valid: np.ndarray) -> pa.Array | None:
    """A string column, or None for text that is not UTF-8 (a lone surrogate) or over 2 GiB."""
    try:
        data = [v.encode() for v in values]
    except UnicodeEncodeError:
        return None
    offsets = np.zeros(len(data) + 1, dtype=np.int64)
    np.cumsum([len(d) for d in data], out=offsets[1:])
    if offsets[-1] >= 2**31:
        return None
    return pa.Array.from_buffers(pa.string(), len(data), [_bits(valid), pa.py_buffer(offsets.astype(np.int32)),
                                                          pa.py_buffer(b"".join(data))])


def _rows_table_json(rows: list[dict], keys: dict) -> pa.Table:
    """:func:`_rows_table` by Arrow's JSON reader, reading the rows as one block (up to 1 GiB, a
    few hundred thousand runs) so that every column's type is inferred from all rows (with the
    strings typed explicitly: the reader would take date-like strings for timestamps)."""
    import io

    import pyarrow.json as pj

    # (a NaN is null there too: a date-like text column with a NaN stays text)
    values = {k: [row[k] for row in rows if _json_safe(row.get(k)) is not None] for k in keys}
    text = [k for k, v in values.items() if v and all(isinstance(x, str) for x in v)]
    schema = pa.schema([(k, pa.string()) for k in text])
    data = "\n".join(json.dumps(_json_safe(row)) for row in rows).encode() + b"\n"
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


def _read(path: Path, columns: list[str] | None = None) -> pa.Table:
    """A whole Parquet file (pq.read_table imports pyarrow.dataset: ~0.8 s a process)."""
    with pq.ParquetFile(path) as fh:
        return fh.read(columns=columns)


def _json_bytes(doc) -> bytes:
    """``doc`` as JSON, a non-finite number as null (the fast path when it holds none)."""
    try:
        return json.dumps(doc, allow_nan=False).encode()
    except ValueError:
        return json.dumps(_json_safe(doc)).encode()


def _concat(tables: list[pa.Table]) -> pa.Table:
    """Summary tables of several batches as one (columns united by name; a column null in one
    batch takes the type of the others, ints among floats become float64)."""
    tables = [t for t in tables if t.num_columns]
    if not tables:
        return pa.table({})
    try:
        return pa.concat_tables(tables, promote_options="permissive")
    except (pa.ArrowInvalid, pa.ArrowTypeError):
        pass
    # a batch of srfm 0.6.0 or earlier may hold a date-like text column read as timestamps (the
    # JSON reader's inference): srfm writes no dates, so such a column is text again, beside the
    # text of the other batches
    tables = [_temporal_as_text(t) for t in tables]
    try:
        return pa.concat_tables(tables, promote_options="permissive")
    except (pa.ArrowInvalid, pa.ArrowTypeError):
        # e.g. a sweep key that holds numbers in one batch and lists in another: as rows
        return _rows_table([row for t in tables for row in t.to_pylist()])


def _without_batches(table: pa.Table, gone: set[str]) -> pa.Table:
    """``table``'s rows whose batch is not in ``gone``."""
    if not gone:
        return table
    import pyarrow.compute as pc  # (its import, ~60 ms, is not paid where nothing is gone)

    return table.filter(pc.invert(pc.is_in(table.column(BATCH_COLUMN),
                                           value_set=_run_id_array(sorted(gone), [1] * len(gone)))))


def _outlives(old: pa.Table, fresh: list[tuple[Path, pa.Table]]) -> bool:
    """Whether some row of ``old`` (run_id, batch: the index's rows) has no later summary in the
    batches ``fresh``, by :meth:`StudyStore._current`'s rule (the later batch name wins, and the
    new batch against an indexed one of the same name)."""
    latest: dict[str, str] = {}
    for path, table in fresh:
        for rid in table.column("run_id").to_pylist():
            latest[rid] = max(latest.get(rid, path.name), path.name)
    return any(rid not in latest or b > latest[rid]
               for rid, b in zip(old.column("run_id").to_pylist(), old.column(BATCH_COLUMN).to_pylist(), strict=True))


def _temporal_as_text(table: pa.Table) -> pa.Table:
    """``table`` with its timestamp and date columns as text: "2024-01-01" where every value is a
    midnight (the text the JSON reader read such a value from; its original spelling is not
    kept), ISO 8601 ("2024-01-01T12:30:00") otherwise."""
    import pyarrow.compute as pc

    for i, field in enumerate(table.schema):
        if pa.types.is_timestamp(field.type) or pa.types.is_date(field.type):
            column = table.column(i)
            days = column.cast(pa.date32())
            midnight = pa.types.is_date(field.type) or pc.all(pc.equal(column, days.cast(field.type))).as_py() \
                is not False
            text = pc.strftime(days if midnight else column, format="%Y-%m-%d" if midnight else "%Y-%m-%dT%H:%M:%S")
            table = table.set_column(i, field.name, text)
    return table


class StudyStore:
    """Read and write one study's folder."""

    def __init__(self, folder: str | Path):
        self.folder = Path(folder)
        self._where: _Locations | None = None  # run id -> (file, group, offset, rows), from the index
        self._groups: OrderedDict = OrderedDict()  # the last row groups read (the report reads runs of a group)
        self._guard = threading.Lock()

    @property
    def runs_path(self) -> Path:
        return self.folder / RUNS_FILE

    def _batches(self, kind: str) -> list[Path]:
        """The batch files of ``runs/`` or ``timeseries/``, oldest first (batch names sort by time).
        A batch name has dashes (see :meth:`BatchWriter._name`); a run id has none, so the file of
        a run of srfm 0.3 whose id starts with "b" (``timeseries/b1f....parquet``) is no batch."""
        folder = self.folder / (SUMMARY_DIR if kind == "runs" else TS_DIR)
        return sorted(p for p in folder.glob("b*-*.parquet")) if folder.is_dir() else []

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

    def prepare(self, study_text: str, resolved: dict | bytes) -> bool:
        """Create the folder, keep the study file as given and its resolved form; drop stray
        temporary files and time-series batches that no summary batch names (a run killed
        between the two); convert a store of srfm 0.3 (a file per run) to batches. Under the
        lock. Returns whether the index is to be rebuilt even if no run is stored now (the study
        file's runs changed, a file was removed or converted, or there is no index)."""
        changed = not self.runs_path.exists()
        try:
            (self.folder / TS_DIR).mkdir(parents=True, exist_ok=True)
            (self.folder / SUMMARY_DIR).mkdir(parents=True, exist_ok=True)
            for tmp in self.folder.rglob("*.tmp"):
                tmp.unlink(missing_ok=True)
            named = {p.name for p in self._batches("runs")}
            for path in self._batches("timeseries"):
                if path.name not in named:
                    path.unlink(missing_ok=True)
                    changed = True
            if not isinstance(resolved, bytes):
                resolved = _json_bytes(resolved)
            for name, data in (("study.toml", study_text.encode()), ("resolved.json", resolved)):
                try:
                    same = (self.folder / name).read_bytes() == data
                except OSError:
                    same = False
                if not same:
                    _atomic_write_bytes(self.folder / name, data)
                    changed = True
        except OSError as exc:
            raise StoreError(f"{self.folder}: cannot write the study folder ({exc.strerror or exc})") from None
        return self._convert_per_run_files() > 0 or changed

    def _convert_per_run_files(self) -> int:
        """Move the runs of a store of srfm 0.3 (``runs/<id>.json``, ``timeseries/<id>.parquet``)
        into batches, then remove their files; returns the runs moved. Killed part-way, the files
        not removed yet are moved again next time (the later batch wins)."""
        summaries = sorted((self.folder / SUMMARY_DIR).glob("*.json"))
        if not summaries:
            return 0
        since = self._force_since()
        moved = []
        with self.batches() as writer:
            for path in summaries:
                try:
                    if since is not None and path.stat().st_mtime_ns < since:
                        continue  # stored before an interrupted --force: to be computed again
                    row = json.loads(path.read_text())
                    series = row.pop("timeseries", None)
                    columns, block = (), None
                    if series is not None:
                        table = _read(self.folder / series)
                        columns = tuple(c for c in table.column_names if c != "run_id")
                        block = np.column_stack([table.column(c).to_numpy() for c in columns]) if columns else None
                except Exception:  # noqa: BLE001 - torn or unreadable: that run is computed again
                    continue
                writer.add(path.stem, row, columns, block)
                moved.append(path)
        self.rebuild_index()  # a reader of the index finds the batches before the files go
        for path in summaries:
            with contextlib.suppress(OSError):
                path.unlink()
                (self.folder / TS_DIR / f"{path.stem}.parquet").unlink(missing_ok=True)
        return len(moved)

    @contextlib.contextmanager
    def batches(self):
        """A :class:`BatchWriter` of this study, whose last batch is written when the context
        ends (also on an exception: the runs computed are kept)."""
        writer = BatchWriter(self)
        try:
            yield writer
        finally:
            writer.flush()

    def write_run(self, run_id: str, summary: dict, columns: tuple[str, ...] = (),
                  block: np.ndarray | None = None) -> None:
        """Store one run as a batch of its own (tests, a single run)."""
        with self.batches() as writer:
            writer.add(run_id, summary, columns, block)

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
        # the marker holds a time on the batch names' clock, later than every batch already there
        # (a file's mtime is the file system's clock: up to ms apart, a server's on NFS)
        batches = self._batches("runs")
        since = max(time.time_ns(), int(batches[-1].name[1:17], 16) + 1 if batches else 0)
        _atomic_write_bytes(self.folder / FORCE_FILE, str(since).encode())

    def clear_force(self) -> None:
        with contextlib.suppress(OSError):
            (self.folder / FORCE_FILE).unlink(missing_ok=True)

    def _force_since(self) -> int | None:
        """When the interrupted ``--force`` began, on the batch names' clock (None: no marker)."""
        path = self.folder / FORCE_FILE
        try:
            text = path.read_text().strip()
        except OSError:
            return None
        try:
            return int(text)
        except ValueError:  # a marker of srfm 0.3 (a date): its mtime
            try:
                return path.stat().st_mtime_ns
            except OSError:
                return None

    def _summaries(self, paths: list[Path], columns: list[str] | None = None,
                   written: Mapping[str, pa.Table] | None = None) -> list[tuple[Path, pa.Table]]:
        """The summary batches of ``paths`` that read and whose time-series batch (if they name
        one) opens with the row groups they name, oldest first (only ``columns`` and the
        location's if given). ``written``: summary tables by batch name that this process wrote
        (complete: the files were renamed into place), taken as they are instead of read."""
        def wanted(names: list[str]) -> list[str] | None:
            return None if columns is None else \
                [c for c in dict.fromkeys([*columns, "timeseries", *LOCATION]) if c in names]

        out = []
        for path in paths:
            if written is not None and path.name in written:
                table = written[path.name]
                if columns is not None:
                    table = table.select(wanted(table.column_names))
                out.append((path, table))
                continue
            try:
                with pq.ParquetFile(path) as fh:
                    table = fh.read(wanted(fh.schema_arrow.names))
                if "timeseries" in table.column_names:
                    names = {x for x in table.column("timeseries").to_pylist() if x is not None}
                    groups = (max((g for g in table.column(LOCATION[0]).to_pylist() if g is not None), default=-1)
                              if LOCATION[0] in table.column_names else -1)
                    for name in names:
                        if pq.read_metadata(self.folder / name).num_row_groups <= groups:
                            raise ValueError("fewer row groups than named")
            except Exception:  # noqa: BLE001 - torn or unreadable (a power loss): its runs are computed again
                continue
            out.append((path, table))
        return out

    def _current(self, columns: list[str] | None = None, seen: set | None = None,
                 written: Mapping[str, pa.Table] | None = None) -> tuple[pa.Table, bool]:
        """The latest stored summary of every run (``columns`` of it, and ``run_id`` and
        ``batch``, its summary batch), from the run index and the summary batches it does not
        hold yet (every batch when there is no index of this format), and whether that differs
        from the index on disk; ``seen`` collects the names of the batches read or indexed.
        Building the index from the 1,000 summary batches of 100,000 runs takes 14-15 s
        (`bench_store.py`); the index is one file."""
        on_disk = {p.name: p for p in self._batches("runs")}
        with contextlib.ExitStack() as stack:
            old, index, narrow = None, None, False
            try:
                index = stack.enter_context(pq.ParquetFile(self.runs_path))
                names = index.schema_arrow.names
                if BATCH_COLUMN in names:
                    # the rebuild after a run that wrote at least as many runs as the index holds
                    # (a --force) reads the index's names first, and the rest of the same file only
                    # if some old row outlives the new batches: after a --force none may, and 600
                    # short runs' index of 119 columns was read for nothing (~25 ms of the end)
                    narrow = columns is None and bool(written) and \
                        sum(t.num_rows for t in written.values()) >= index.metadata.num_rows
                    want = ["run_id", BATCH_COLUMN] if narrow else None if columns is None else \
                        [c for c in dict.fromkeys(["run_id", *columns, BATCH_COLUMN]) if c in names]
                    old = index.read(want)
            except Exception:  # noqa: BLE001 - missing, unreadable or of srfm 0.3: from the batches
                old = None
            tables, changed = [], old is None
            gone: set[str] = set()
            if old is not None:
                known = set(old.column(BATCH_COLUMN).to_pylist())
                gone = known - on_disk.keys()  # (removed since, e.g. by hand): their runs are not stored
                old = _without_batches(old, gone)
                changed = bool(gone)
                new = [p for name, p in on_disk.items() if name not in known]
                if seen is not None:
                    seen.update(known)
            else:
                new = list(on_disk.values())
            fresh = self._summaries(new, columns, written)
            if narrow:
                # (no old row outlives: the index's columns still take part, as its schema's empty
                # table; Schema.empty_table would import pandas, ~0.5 s)
                old = _without_batches(index.read(), gone) if _outlives(old, fresh) else \
                    pa.Table.from_batches([], schema=index.schema_arrow)
        if old is not None:
            tables.append(old.drop_columns([c for c in ("in_study",) if c in old.column_names]))
        for path, table in fresh:
            if seen is not None:
                seen.add(path.name)
            table = table.drop_columns([c for c in ("in_study", BATCH_COLUMN) if c in table.column_names])
            tables.append(table.append_column(BATCH_COLUMN, _run_id_array([path.name], [table.num_rows])))
            changed = True
        try:
            table = _concat(tables)
        except (pa.ArrowInvalid, pa.ArrowTypeError) as exc:
            raise StoreError(f"{self.folder}/{SUMMARY_DIR}: run summaries that do not form one table ({exc})") from None
        if table.num_rows and len(tables) > 1:  # a run's latest summary: the one of its latest batch
            ids = table.column("run_id").to_pylist()
            batch = table.column(BATCH_COLUMN).to_pylist()
            best: dict[str, int] = {}
            for i, (rid, b) in enumerate(zip(ids, batch, strict=True)):
                j = best.get(rid)
                if j is None or b >= batch[j]:
                    best[rid] = i
            if len(best) < len(ids):
                table = table.take(_int_array(np.array(sorted(best.values()), dtype=np.int64)))
        return table, changed

    def stored_ids(self) -> set[str]:
        """Ids of the runs stored complete (see :meth:`stored`)."""
        return self.stored()[0]

    def stored(self) -> tuple[set[str], bool]:
        """Ids of the runs stored complete (their summary batch read when it was indexed, their
        time-series batch is there; after an interrupted ``--force``, stored since it began),
        and whether the index on disk is out of date (batches it does not name, e.g. after a
        ``srfm run`` killed while it wrote the index)."""
        table, stale = self._current(["run_id", "timeseries"])
        if not table.num_rows:
            return set(), stale
        since = self._force_since()
        present: dict[str, bool] = {}
        out = set()
        series = table.column("timeseries").to_pylist() if "timeseries" in table.column_names else \
            [None] * table.num_rows
        for rid, batch, name in zip(table.column("run_id").to_pylist(), table.column(BATCH_COLUMN).to_pylist(),
                                    series, strict=True):
            if since is not None and int(batch[1:17], 16) < since:
                continue  # stored before the interrupted --force began
            if name is not None:
                if name not in present:
                    present[name] = (self.folder / name).is_file()
                if not present[name]:
                    continue
            out.add(rid)
        return out, stale

    def complete_summary(self, run_id: str) -> dict | None:
        """The latest stored summary of ``run_id`` if it is stored complete, else None."""
        import pyarrow.compute as pc

        table, _ = self._current()
        if not table.num_rows:
            return None
        hit = table.filter(pc.equal(table.column("run_id"), run_id))
        return hit.drop_columns([BATCH_COLUMN]).to_pylist()[0] if hit.num_rows else None

    def adopt(self, other: StudyStore, wanted, identity, version: str, writer: BatchWriter) -> set[str]:
        """Take the runs of ``wanted`` (ids) as ``other`` (another study of the results root)
        stored them: the same run id is the same configuration, so its time series and results
        are this study's too, if this ``version`` of srfm computed it, it is no srfm defect
        (status ``error``), and no ``srfm run`` is writing ``other`` now. A run's
        ``identity(run_id)`` replaces what names it in its study (study, controller, sweep values, configuration:
        first, in the order of a computed row); keys of the other study's sweep (dotted) are
        dropped. Returns the ids taken (into ``writer``)."""
        if other.writer() is not None:
            return set()
        ids, _ = other._current(["run_id"])
        rows = [i for i, rid in enumerate(ids.column("run_id").to_pylist()) if rid in wanted] if ids.num_rows else []
        if not rows:
            return set()
        table, _ = other._current()
        taken = set()
        for summary in table.take(_int_array(np.array(rows, dtype=np.int64))).to_pylist():
            run_id = summary["run_id"]
            if summary.get("version") != version or summary.get("status") == "error":
                continue
            columns, block = (), None
            try:
                if summary.get("timeseries") is not None:
                    series = other._series_table(summary, None)
                    columns = tuple(c for c in series.column_names if c != "run_id")
                    block = np.column_stack([series.column(c).to_numpy() for c in columns])
            except (OSError, StoreError, pa.ArrowException):
                continue
            ident = identity(run_id)
            skip = {"timeseries", BATCH_COLUMN, "in_study", *LOCATION}
            row = {**ident, **{k: v for k, v in summary.items() if "." not in k and k not in ident and k not in skip}}
            writer.add(run_id, row, columns, block)
            taken.add(run_id)
        return taken

    def rebuild_index(self, written: Mapping[str, pa.Table] | None = None) -> pa.Table:
        """Rebuild runs.parquet: every stored run's latest summary (the index's rows and the
        summary batches it does not hold yet), in the study's run order, and return it; the
        column ``in_study`` tells the current study's runs from those of earlier versions (which
        stay on disk and in the index: reports show the current study's runs only). Then remove
        the batches that hold no run the index names. Built with pyarrow alone: `srfm run` never
        imports pandas. ``written``: the summary batches this process wrote, by name
        (:attr:`BatchWriter.written`), which are not read back (600 short runs: 0.1 s after the
        last run)."""
        import pyarrow.compute as pc

        order = {}
        resolved = self.folder / "resolved.json"
        if resolved.exists():
            order = {r["run_id"]: i for i, r in enumerate(json.loads(resolved.read_text())["runs"])}
        seen: set[str] = set()
        table, _ = self._current(seen=seen, written=written)
        if table.num_rows:
            ids = table.column("run_id").to_pylist()
            keep = sorted(range(len(ids)), key=lambda i: (order.get(ids[i], len(order)), str(ids[i])))
            table = table.take(_int_array(np.array(keep, dtype=np.int64)))
            table = table.select([*(c for c in table.column_names if c != BATCH_COLUMN), BATCH_COLUMN])
            known = _run_id_array(list(order), [1] * len(order))
            in_study = pc.is_in(table.column("run_id"), value_set=known) if order else pc.is_valid(table.column("run_id"))
            table = table.append_column("in_study", in_study)
            live = set(table.column(BATCH_COLUMN).to_pylist())
        else:
            live = set()
        _atomic_write_table(self.runs_path, table)
        self._where = None
        for path in self._batches("runs"):  # batches read whose every run has a later summary
            if path.name in seen and path.name not in live:  # (not one that failed to read now)
                with contextlib.suppress(OSError):
                    path.unlink()
                    (self.folder / TS_DIR / path.name).unlink(missing_ok=True)
        return table

    def index_table(self, columns: tuple[str, ...] = ("run_id", "status")) -> pa.Table:
        """The run index's ``columns`` as it is (rebuilt if it does not read)."""
        try:
            names = pq.read_schema(self.runs_path).names
            return _read(self.runs_path, [c for c in columns if c in names])
        except Exception:  # noqa: BLE001 - missing or unreadable: build it again
            table = self.rebuild_index()
            return table.select([c for c in columns if c in table.column_names])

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
            return _read(self.runs_path, columns=cols).to_pandas()
        except Exception as exc:  # noqa: BLE001
            raise StoreError(f"{self.runs_path}: unreadable run index ({exc})") from None

    def _locations(self, reload: bool = False) -> _Locations:
        """Run id -> (time-series file, row group, offset, rows) from the run index (the group
        None for a file per run); read once, again with ``reload``. A mapping that builds each
        entry when asked (100,000 runs: ~50 ms, not 0.5 s for every entry as Python objects)."""
        with self._guard:
            if self._where is None or reload:
                self._require_index()
                try:
                    names = pq.read_schema(self.runs_path).names
                    cols = ["run_id", "timeseries", *LOCATION]
                    t = _read(self.runs_path, [c for c in cols if c in names])
                except Exception as exc:  # noqa: BLE001
                    raise StoreError(f"{self.runs_path}: unreadable run index ({exc})") from None
                self._where = _Locations(t)
            return self._where

    def _series_table(self, where: dict | None, run_id: str | None, columns: list[str] | None = None) -> pa.Table:
        """One run's time series as an Arrow table: from its summary row ``where`` (timeseries,
        group, offset, rows), else looked up in the index by ``run_id`` (and looked up again
        once if the run is not in the index as read, or the file it names has gone: a ``srfm
        run`` rewrote the study meanwhile)."""
        for attempt in (0, 1):
            if where is None:
                loc = self._locations(reload=attempt == 1).get(run_id)
                if loc is None:
                    if attempt == 0:
                        continue  # a run stored since the index was read (a later `srfm run`): read it again
                    self._require_study()
                    raise StoreError(f"{self.folder}: no run {run_id!r} in this study folder")
                name, group, offset, rows = (list(loc) + [None] * 4)[:4]
            else:
                name, group, offset, rows = (where.get(k) for k in ("timeseries", *LOCATION))
            if name is None:
                raise StoreError(f"{self.folder}: run {run_id or where.get('run_id')} has no time series "
                                 "(it failed before its first sample)")
            path = self.folder / name
            try:
                if group is None:  # a file per run (a store of srfm 0.3)
                    return _read(path, columns=columns)
                return self._row_group(path, int(group), columns).slice(int(offset), int(rows))
            except FileNotFoundError:
                if where is not None or attempt == 1:
                    raise StoreError(f"{path}: missing time series of run {run_id}") from None
            except Exception as exc:  # noqa: BLE001
                raise StoreError(f"{path}: unreadable time series ({exc})") from None
        raise AssertionError("unreachable")

    def _row_group(self, path: Path, group: int, columns: list[str] | None) -> pa.Table:
        """A row group of a batch file, kept among the last few read (the runs of a report's
        group often share one)."""
        key = (path, group, None if columns is None else tuple(columns))
        with self._guard:
            hit = self._groups.get(key)
            if hit is not None:
                self._groups.move_to_end(key)
                return hit
        table = pq.ParquetFile(path).read_row_group(group, columns=columns)
        with self._guard:
            self._groups[key] = table
            while len(self._groups) > 8:
                self._groups.popitem(last=False)
        return table

    def timeseries_arrays(self, run_id: str, columns: list[str]) -> dict[str, np.ndarray]:
        """Columns of one run's time series as numpy arrays (no DataFrame: the report reads
        hundreds of runs one group at a time)."""
        table = self._series_table(None, run_id, columns)
        return {c: table.column(c).to_numpy() for c in columns}

    def _require_index(self) -> None:
        if not self.runs_path.exists():
            raise StoreError(f"{self.folder}: not a study folder (no {RUNS_FILE}); run `srfm run STUDY.toml` first")

    def _require_study(self) -> None:
        """A study folder has its run index, or at least the summaries of a first run under way."""
        if not (self.folder / SUMMARY_DIR).is_dir():
            self._require_index()

    def run_row(self, run_id: str) -> dict:
        """One run's row: from the run index, else (a run stored since the index was last built)
        from its latest summary batch."""
        if self.runs_path.exists():
            try:
                import pyarrow.compute as pc

                with pq.ParquetFile(self.runs_path) as fh:  # the run id column, then the run's row group
                    i = pc.index(fh.read(["run_id"]).column("run_id"), run_id).as_py()
                    row = None
                    if i >= 0:
                        start = 0
                        for g in range(fh.metadata.num_row_groups):
                            n = fh.metadata.row_group(g).num_rows
                            if i < start + n:
                                row = fh.read_row_group(g).slice(i - start, 1).to_pylist()[0]
                                break
                            start += n
            except Exception as exc:  # noqa: BLE001
                raise StoreError(f"{self.runs_path}: unreadable run index ({exc})") from None
            if row is not None:
                return row
        row = self.complete_summary(run_id)
        if row is None:
            self._require_study()
            raise StoreError(f"{self.folder}: no run {run_id!r} in this study folder")
        return row

    def timeseries(self, run_id: str, columns: list[str] | None = None) -> pd.DataFrame:
        """One run's time series (only ``columns`` if given)."""
        return self._series_table(None, run_id, columns).to_pandas()


class _Locations:
    """Run id -> (file, group, offset, rows) over the index's columns (see StudyStore._locations)."""

    def __init__(self, table: pa.Table):
        self.row = {rid: i for i, rid in enumerate(table.column("run_id").to_pylist())}
        self.columns = [table.column(c) if c in table.column_names else None for c in ("timeseries", *LOCATION)]

    def get(self, run_id: str):
        i = self.row.get(run_id)
        if i is None:
            return None
        return tuple(None if c is None else c[i].as_py() for c in self.columns)


_FLAT = (pa.null(), pa.bool_(), pa.int64(), pa.float64(), pa.string())


class BatchWriter:
    """Collects finished runs and writes them in batches: the time series of a batch in one
    Parquet file (runs with the same columns together; row groups of whole runs, up to
    :data:`GROUP_SAMPLES` samples), then its summary rows in another, the batch's completion
    mark. Threads may add at once (a lock; the one whose run fills a batch writes it).

    A batch's row groups are compressed and written as they fill, to a temporary file that the
    batch's completion renames into place: the study's last batch has at most one group left
    to write when the runs end (the main job's 42 runs of 2,001 samples: 0.64 s of compression
    after the last run, before this)."""

    _names = itertools.count()

    def __init__(self, store: StudyStore):
        self.store = store
        self.pending: dict[tuple[str, ...], _OpenBatch] = {}  # column names -> the batch being filled
        self.samples = 0
        self.since = None  # when the oldest pending run was added (not exact after a set's batch: earlier)
        self.added = 0  # runs added in all
        # the first KEPT_SUMMARIES summary batches written, by name; only those of flat columns
        # (null, bool, int64, float64, text), which read back as they are: Arrow's JSON reader
        # types a list as list<item: ...> and date-like text as timestamp[s], which a Parquet
        # file gives back as list<element: ...> and timestamp[ms]
        self.written: dict[str, pa.Table] = {}
        self._lock = threading.Lock()
        existing = store._batches("runs")
        self._last = int(existing[-1].name[1:17], 16) if existing else 0

    def add(self, run_id: str, summary: dict, columns: tuple[str, ...] = (), block: np.ndarray | None = None) -> None:
        """Keep one finished run: ``block`` of shape (samples, len(columns)), best column-major
        (each column goes to pyarrow as it is), or None without a time series."""
        if block is not None and len(block):
            if block.ndim != 2 or block.shape[1] != len(columns):
                raise ValueError(f"run {run_id}: {len(columns)} column names for a block of shape {block.shape}")
            key = tuple(columns)
        else:
            key, block = (), None
        with self._lock:
            batch = self.pending.get(key)
            if batch is None:
                batch = self.pending[key] = _OpenBatch(self.store.folder, key, next(self._names))
            self.samples += 0 if block is None else len(block)
            self.added += 1
            if self.since is None:
                self.since = time.monotonic()
            try:
                batch.add(run_id, summary, block)
            except Exception:  # (a full disk): the batch is lost, its runs are computed again next time
                del self.pending[key]
                batch.discard()
                self.samples = sum(b.samples for b in self.pending.values())
                if not self.pending:
                    self.since = None
                raise
            # (an interrupt (Ctrl-C) while a group is written leaves the batch whole and pending:
            # the writer's last flush stores it)
            if self.samples >= BATCH_SAMPLES or time.monotonic() - self.since >= BATCH_SECONDS:
                self._flush()
            elif len(batch.entries) >= BATCH_RUNS:  # this set of columns is a full batch: the others wait
                del self.pending[key]
                self.samples -= batch.samples
                if not self.pending:
                    self.since = None
                self._write(batch)

    def flush(self) -> None:
        """Write what is pending (a batch per set of columns)."""
        with self._lock:
            self._flush()

    def _flush(self) -> None:
        pending, self.pending = self.pending, {}
        self.samples, self.since = 0, None
        batches = iter(pending.values())
        try:
            for batch in batches:
                self._write(batch)
        finally:  # (after a failure: the other batches' temporary files go too)
            for batch in batches:
                batch.discard()

    def _name(self) -> str:
        # batch names sort in the order they were written: the time in ns (later than every
        # batch already there), the process, a counter
        self._last = max(time.time_ns(), self._last + 1)
        return f"b{self._last:016x}-{os.getpid()}-{next(self._names)}.parquet"

    def _write(self, batch: _OpenBatch) -> None:
        """Complete ``batch``: its time series file in place, then its summary rows."""
        name = self._name()
        rel = f"{TS_DIR}/{name}"
        if batch.columns:
            batch.close(self.store.folder / rel)
        rows = []
        for run_id, summary, loc, _ in batch.entries:
            where = {"timeseries": rel, **dict(zip(LOCATION, loc, strict=True))} if loc is not None else \
                {"timeseries": None, **dict.fromkeys(LOCATION)}
            # the run id first, as in a row of the index
            rows.append({"run_id": run_id, **{k: v for k, v in summary.items() if k != "run_id"}, **where})
        table = _rows_table(rows)
        _atomic_write_table(self.store.folder / SUMMARY_DIR / name, table)
        if len(self.written) < KEPT_SUMMARIES and all(f.type in _FLAT for f in table.schema):
            self.written[name] = table


class _OpenBatch:
    """A batch being filled: its runs (summary, where their samples went, their block), and for
    runs with a time series a Parquet writer on a temporary file in ``timeseries/`` (opened with
    its first row group). The blocks stay until the batch is complete, as before groups were
    written as they fill: after an interrupt the batch is written again from them."""

    def __init__(self, folder: Path, columns: tuple[str, ...], number: int):
        self.columns = columns
        self.entries: list = []  # (run id, summary, (group, offset, rows) or None, block or None)
        self.samples = 0
        self._open = 0  # the first entry of the open row group
        self._open_samples = 0
        self._groups = 0
        self._out = None
        self._broken = False  # a group's write was interrupted: what the file holds is not known
        self._tmp = folder / TS_DIR / f"open-{os.getpid()}-{number}.parquet.tmp"

    def add(self, run_id: str, summary: dict, block: np.ndarray | None) -> None:
        self.entries.append((run_id, summary, None, block))  # (one step: an interrupt leaves the run in or out)
        if block is None:
            return
        self._open_samples += len(block)
        self.samples += len(block)
        if self._open_samples >= GROUP_SAMPLES and not self._broken:
            self._write_group()

    def _write_group(self, end: int | None = None) -> None:
        """The open group's runs (the entries up to ``end``) as one row group (float samples do not
        repeat: only the run id is dictionary-encoded; byte-stream split takes the floats' bytes
        apart for zstd (-10% here); statistics for the run id only: min/max of a float column per
        group would cost ~55 bytes a column and a group). zstd level 3: within 1% of level 9's
        size (12.2 against 12.1 kB a 2 s run), at a third of its time. An interrupt (Ctrl-C)
        anywhere from the write to the group's bookkeeping leaves the batch broken: it is then
        written again whole when it completes."""
        end = len(self.entries) if end is None else end
        group = [(i, e[3]) for i, e in enumerate(self.entries[self._open : end], self._open) if e[3] is not None]
        schema = pa.schema([("run_id", pa.string()), *[(c, pa.float64()) for c in self.columns]])
        counts = [len(b) for _, b in group]
        arrays = [_run_id_array([self.entries[i][0] for i, _ in group], counts)]
        for c in range(len(self.columns)):
            arrays.append(_float_array(np.concatenate([b[:, c] for _, b in group])))
        self._broken = True
        try:
            if self._out is None:
                self._out = pq.ParquetWriter(self._tmp, schema, compression="zstd", compression_level=3,
                                             use_dictionary=["run_id"], write_statistics=["run_id"],
                                             use_byte_stream_split=list(self.columns))
            self._out.write_table(pa.Table.from_arrays(arrays, schema=schema), row_group_size=sum(counts))
        except OSError as exc:
            raise StoreError(f"{self._tmp.parent}: cannot write a batch of time series "
                             f"({getattr(exc, 'strerror', None) or exc})") from None
        offset = 0
        for (i, _), n in zip(group, counts, strict=True):
            run_id, summary, _, block = self.entries[i]
            self.entries[i] = (run_id, summary, (self._groups, offset, n), block)
            offset += n
        self._groups += 1
        self._open = end
        self._open_samples = sum(len(e[3]) for e in self.entries[end:] if e[3] is not None)
        self._broken = False

    def close(self, path: Path) -> None:
        """Write the open group, close the file and rename it to ``path``. A failure leaves neither
        a torn file nor the temporary one, and raises StoreError naming the path and the cause."""
        try:
            if self._broken:  # from the start, in the same groups
                self.discard()
                self._broken, self._open, self._groups = False, 0, 0
                size = 0
                for j, entry in enumerate(self.entries):
                    size += 0 if entry[3] is None else len(entry[3])
                    if size >= GROUP_SAMPLES:
                        self._write_group(j + 1)
                        size = 0
            if any(e[3] is not None for e in self.entries[self._open :]):
                self._write_group()
            out, self._out = self._out, None
            out.close()
            os.replace(self._tmp, path)
        except BaseException as exc:
            self.discard()
            if isinstance(exc, OSError):
                raise StoreError(f"{path}: cannot write ({getattr(exc, 'strerror', None) or exc})") from None
            raise

    def discard(self) -> None:
        """Drop the batch's file: the temporary file goes (its runs are computed again by the next
        run, unless the batch is written again)."""
        out, self._out = self._out, None
        with contextlib.suppress(Exception):
            if out is not None:
                out.close()
        with contextlib.suppress(OSError):
            self._tmp.unlink(missing_ok=True)


def list_studies(root: Path) -> list[Path]:
    """Study folders under the results root (those with a run index)."""
    if root.exists() and not root.is_dir():
        raise StoreError(f"{root}: the results root is a file, not a folder")
    if not root.is_dir():
        return []
    return sorted(p for p in root.iterdir() if (p / RUNS_FILE).exists())
