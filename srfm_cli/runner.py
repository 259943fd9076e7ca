"""Fan-out of a study's runs: threads of this process (the default), joblib's loky processes,
or a Dask cluster; resume from the store; failures stored as status rows.

The compiled integration releases the GIL, so a study's runs integrate on threads of one
process in parallel, with nothing to start or to load per worker. What holds the GIL between
the compiled segments (the fast part's design, building a run's table, its metrics) is a
fraction of a run. loky (separate processes) serves what threads cannot, e.g. a law in pure
Python; Dask sends batches to a cluster. Process workers pay for their start and for loading
the compiled code once, so their runs travel in batches.

Every argument is checked before the store is touched, and a study folder is locked while a
``srfm run`` writes it: a second one on the same study is refused with a clear message, so no
run is ever computed twice at once.
"""

from __future__ import annotations

import contextlib
import importlib
import itertools
import math
import os
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterator
from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait
from dataclasses import dataclass
from pathlib import Path

from . import __version__
from .errors import SrfmError, StudyError
from .store import SUMMARY_DIR, StudyStore
from .study import ResolvedRun, Study

BACKENDS = ("threads", "loky", "dask")


@dataclass(frozen=True)
class RunReport:
    """What `srfm run` did."""

    folder: Path
    total: int
    computed: int
    skipped: int
    statuses: dict[str, int]
    wall_s: float
    reused: int = 0  # runs taken from another study of the results root (the same run id)

    @property
    def all_ok(self) -> bool:
        return self.statuses.get("ok", 0) == self.total


def summary_row(study: str, run: ResolvedRun, result) -> dict:
    """The run's row of runs.parquet."""
    row = {
        "run_id": run.run_id,
        "study": study,
        "controller": run.controller,
        "kind": run.kind,
        "delta": run.delta,
        **run.labels(),
        "status": result.status,
        "error": result.reason,
        **{k: result.stats.get(k) for k in ("wall_s", "rhs_evaluations", "steps", "rejected_steps", "t_reached",
                                            "steps_explicit", "steps_implicit", "method_switch_t")},
        "warning": result.warning,
        "traceback": result.traceback,
        **result.metrics,
        "config_json": run.resolved_json,
        "version": __version__,
    }
    return row


def _compute(study: str, run: ResolvedRun) -> tuple:
    """One run, as it goes to the store: (run id, status, summary row, columns, block)."""
    from .simulate import simulate  # (the compiled code: not loaded by a run that computes nothing)

    result = simulate(run.config)
    return run.run_id, result.status, summary_row(study, run, result), result.columns, result.block


def _run_batch(study: str, runs: list[ResolvedRun]) -> list[tuple]:
    """A batch of runs in a worker process (loky, Dask), returned to the study's process, which
    stores them (a worker needs no access to the results root). Each run has one BLAS thread,
    whatever the worker was started with (a Dask worker without a nanny, say, lets BLAS use
    every core), so that the fast part's designs and with them the runs are equal to the bit on
    every worker."""
    from . import lapack

    global _BLAS_LIMITED
    if not _BLAS_LIMITED:  # for the worker's whole life: batches on threads of one worker overlap
        # (scipy's OpenBLAS loaded first, so that the limit covers it)
        lapack.blas_controller(fresh=True).limit(limits=1, user_api="blas")
        _BLAS_LIMITED = True
    return [_compute(study, run) for run in runs]


_BLAS_LIMITED = False


def _batches(runs: list[ResolvedRun], jobs: int) -> list[list[ResolvedRun]]:
    """Four batches per worker (more when a batch would exceed 25 runs, for a lively progress
    bar), filled round-robin so that every batch mixes controllers and deltas alike and the
    workers finish together."""
    if not runs:
        return []
    count = min(len(runs), max(4 * jobs, math.ceil(len(runs) / 25)))
    return [runs[i::count] for i in range(count)]


def resolve_jobs(jobs: int | None) -> int:
    """Workers for ``--jobs``: 0 (or None) every core, -k all but k - 1 cores."""
    if jobs is None or jobs == 0:
        return os.cpu_count() or 1
    if jobs < 0:
        return max(1, (os.cpu_count() or 1) + 1 + jobs)
    return jobs


def check_engine(backend: str, scheduler: str | None) -> None:
    """Refuse an engine set-up that cannot run, before anything is written."""
    if backend not in BACKENDS:
        raise StudyError(f"--backend: expected one of {', '.join(BACKENDS)}, got {backend!r}")
    if backend == "dask":
        try:
            import dask.distributed  # noqa: F401
        except ImportError:
            raise StudyError("--backend dask needs dask.distributed: pip install 'srfm-cli[dask]'") from None
        if not scheduler:
            raise StudyError("--backend dask needs --scheduler ADDRESS (e.g. tcp://10.0.0.5:8786)")
    elif scheduler:
        raise StudyError(f"--scheduler is for --backend dask only (got --backend {backend})")


def _connect(scheduler: str):
    from dask.distributed import Client

    try:
        return Client(scheduler, timeout="10s")
    except Exception as exc:  # noqa: BLE001 - OSError, TimeoutError, dask's own comm errors alike
        raise StudyError(f"--scheduler {scheduler}: cannot connect ({type(exc).__name__}: {exc})") from None


def run_study(
    study: Study,
    root: Path,
    jobs: int | None = None,
    backend: str = "threads",
    scheduler: str | None = None,
    force: bool = False,
    progress: bool = True,
    grid: bytes | None = None,
) -> RunReport:
    """Compute every run of ``study`` that the store does not hold yet (all with ``force``).

    ``grid``: the run grid stored as the study's (``resolved.json``) when ``study.runs`` are not
    the study file's own (the candidates of ``srfm worst``); default, ``study``'s.

    Raises StudyError for a bad engine set-up and StoreError for an unusable results root or a
    study folder that another ``srfm run`` holds, before anything is written."""
    t0 = time.perf_counter()
    check_engine(backend, scheduler)
    n_jobs = resolve_jobs(jobs)
    client = _connect(scheduler) if backend == "dask" else None
    try:
        store = StudyStore(root / study.name)
        with store.lock():
            return _run_locked(study, store, n_jobs, backend, force, progress, t0, grid)
    finally:
        if client is not None:
            client.close()


def _run_locked(study: Study, store: StudyStore, n_jobs: int, backend: str, force: bool, progress: bool,
                t0: float, grid: bytes | None = None) -> RunReport:
    changed = store.prepare(study.text, study.resolved_bytes() if grid is None else grid)
    ids = [r.run_id for r in study.runs]
    # --force: every run again, stored in new batches (a run's later batch wins; the old batches go
    # once the new index is written), so that a report or a query meanwhile reads the old index's
    # whole runs (a --force that was interrupted leaves its marker: the runs it had not redone yet
    # count as not stored, so that a later plain run redoes them instead of keeping the old ones)
    if force:
        store.mark_force()
    stored, stale = store.stored()
    if force:
        stored = set()
    todo = [r for r in study.runs if r.run_id not in stored]
    skipped = len(study.runs) - len(todo)
    reused = 0
    counts: Counter = Counter()
    bar = None
    try:
        with store.batches() as writer:  # (its last batch is written however the loop ends)
            if todo and not force:  # a run another study of the root has computed is not computed again
                todo, reused = _reuse(store, study.name, todo, writer)
            if progress:
                from tqdm import tqdm

                bar = tqdm(total=len(study.runs), initial=skipped + reused, unit="run", desc=study.name,
                           dynamic_ncols=True)
            def keep(computed: tuple) -> str:  # (on a run's thread, or on this one for loky and Dask)
                run_id, status, row, columns, block = computed
                writer.add(run_id, row, columns, block)
                return status

            on_threads = _on_threads(backend, n_jobs)
            if todo and not on_threads:  # (the runs load their code in other processes)
                _import_meanwhile("pyarrow.compute")
            for statuses in _execute(study.name, todo, n_jobs, backend, keep) if todo else ():
                if on_threads and not counts:  # (the first run is in: the threads have loaded their code)
                    _import_meanwhile("pyarrow.compute")
                counts.update(statuses)
                if bar is not None:
                    failed = sum(v for k, v in counts.items() if k != "ok")
                    bar.set_postfix(failed=failed, refresh=False)
                    bar.update(len(statuses))
    except BaseException:  # (a full disk, Ctrl-C): index what is stored, then the first error goes on
        if bar is not None:
            bar.close()
        with contextlib.suppress(SrfmError):
            store.rebuild_index()
        raise
    if bar is not None:
        bar.close()
    # the index as it was if nothing changed (every run stored, the same study file)
    index = store.rebuild_index(writer.written) if changed or stale or writer.added or force else \
        store.index_table()
    store.clear_force()
    wanted = set(ids)
    statuses = Counter(s for r, s in zip(index.column("run_id").to_pylist(), index.column("status").to_pylist(),
                                         strict=True) if r in wanted) if index.num_rows else Counter()
    return RunReport(store.folder, len(ids), len(todo), skipped, dict(statuses), time.perf_counter() - t0, reused)


def _import_meanwhile(name: str) -> None:
    """Import the module ``name`` on a thread of its own while the runs compute: the index's
    rebuild after the last run sorts and marks its rows with pyarrow.compute, whose import
    (~60 ms: it wraps ~290 kernels and parses their docstrings) would otherwise follow the last
    run; meanwhile the runs' threads are mostly in compiled code, free of the GIL. Where the runs
    are on this process's threads it starts once the first run is in, not before: beside the
    first runs' loads of the compiled code and the BLAS libraries' scan, which hold the GIL, it
    delayed the first runs by 60-130 ms (a 2-run study, 5 of 6 pairs); where they are in other
    processes (loky, Dask) it starts with them. A failed import is left to the later import by
    name, which raises as usual."""
    if name in sys.modules:
        return

    def load():
        with contextlib.suppress(Exception):
            importlib.import_module(name)

    threading.Thread(target=load, name="srfm-import", daemon=True).start()


def _identity(study: str, run: ResolvedRun) -> dict:
    """What names a run in its study, in its row of runs.parquet (see :func:`summary_row`)."""
    return {"run_id": run.run_id, "study": study, "controller": run.controller, "kind": run.kind, "delta": run.delta,
            **run.labels(),
            "config_json": run.resolved_json}


def _reuse(store: StudyStore, name: str, todo: list[ResolvedRun], writer) -> tuple[list[ResolvedRun], int]:
    """Take the runs of ``todo`` that another study of the results root holds complete (into
    ``writer``); returns the runs still to compute and the number taken."""
    others = [StudyStore(p) for p in sorted(store.folder.parent.iterdir())
              if p != store.folder and (p / SUMMARY_DIR).is_dir()]
    wanted = {run.run_id: run for run in todo}
    for other in others:
        if not wanted:
            break
        for rid in store.adopt(other, wanted, lambda rid: _identity(name, wanted[rid]), __version__, writer):
            del wanted[rid]
    left = [run for run in todo if run.run_id in wanted]
    return left, len(todo) - len(left)


def _execute(name: str, todo: list[ResolvedRun], n_jobs: int, backend: str,
             keep: Callable[[tuple], str]) -> Iterator[list[str]]:
    """Compute the runs of ``todo``, hand each to ``keep`` (see :func:`_compute`) and yield their
    statuses in lists as they finish. On threads, each run's thread hands it over itself, so that
    the runs under way when the study is interrupted are kept too."""
    if _on_threads(backend, n_jobs):
        yield from _threads(lambda run: keep(_compute(name, run)), todo, n_jobs)
        return
    from joblib import Parallel, delayed, parallel_config

    batches = _batches(todo, n_jobs)
    tasks = (delayed(_run_batch)(name, b) for b in batches)
    if backend == "loky":
        results = Parallel(n_jobs=n_jobs, backend="loky", return_as="generator_unordered")(tasks)
        for computed in results:
            yield [keep(c) for c in computed]
    else:
        with parallel_config(backend="dask"):
            for computed in Parallel(n_jobs=-1, return_as="generator_unordered")(tasks):
                yield [keep(c) for c in computed]


def _on_threads(backend: str, n_jobs: int) -> bool:
    """Whether :func:`_execute` computes the runs on threads of this process (one loky job too)."""
    return backend == "threads" or n_jobs == 1 and backend == "loky"


def _threads(work: Callable[[ResolvedRun], str], todo: list[ResolvedRun], n_jobs: int) -> Iterator[list[str]]:
    """Runs on ``n_jobs`` threads of this process, one run per task, results as they finish.

    On Ctrl-C (or when the consumer stops early) the runs not started are cancelled and the
    ones under way finish and are stored (each takes a fraction of a second), then the
    interrupt goes on."""
    from . import lapack

    # one BLAS thread per run: OpenBLAS's own threads spin beside the runs' threads (measured:
    # --jobs 1 took 22 s of CPU for 16 s of wall time, --jobs 2 10% longer than with one); the
    # command line sets the same limit for the whole process before numpy loads. (scipy's
    # OpenBLAS loaded first, so that the limit covers it; the controller is the one the fast
    # part's designs check)
    with lapack.blas_controller(fresh=True).limit(limits=1, user_api="blas"):
        yield from _thread_pool(work, todo, n_jobs)


def _thread_pool(work: Callable[[ResolvedRun], str], todo: list[ResolvedRun],
                 n_jobs: int) -> Iterator[list[str]]:
    if n_jobs == 1:
        for run in todo:
            yield [work(run)]
        return
    stop = threading.Event()

    def guarded(run):
        return None if stop.is_set() else work(run)

    # a window of 4 runs a thread in flight, not the whole study: ``wait`` takes the lock of every
    # pending future at each call, once per finished run (measured: 0.41 ms a call with 600
    # pending, 8 us with 8), so with every run submitted the study's thread spent O(runs^2)
    # holding the GIL that the runs' threads need between their compiled parts (0.25 s at 600
    # runs, hours at 100,000)
    window = 4 * n_jobs
    queue = iter(todo)
    pool = ThreadPoolExecutor(max_workers=n_jobs, thread_name_prefix="srfm-run")

    def refill(pending: set) -> set:
        for run in itertools.islice(queue, max(0, window - len(pending))):
            pending.add(pool.submit(guarded, run))
        return pending

    try:
        pending = refill(set())
        while pending:
            done, pending = wait(pending, timeout=0.25, return_when=FIRST_COMPLETED)
            for future in done:
                out = future.result()
                if out is not None:
                    yield [out]
            pending = refill(pending)
    finally:
        stop.set()
        pool.shutdown(wait=True, cancel_futures=True)
