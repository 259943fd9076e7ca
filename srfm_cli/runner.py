"""Fan-out of a study's runs: joblib over local cores (loky) or a Dask cluster, resume from the
store, failures stored as status rows (DESIGN 9-10).

Runs are short (tens to hundreds of milliseconds), so they travel in batches: a worker pays
for its start and for loading the compiled code once, then simulates a batch and writes each
run's files as it finishes it.
"""

from __future__ import annotations

import json
import math
import os
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

from joblib import Parallel, delayed, parallel_config

from . import __version__
from .errors import StudyError
from .simulate import simulate
from .store import StudyStore
from .study import ResolvedRun, Study


@dataclass(frozen=True)
class RunReport:
    """What `srfm run` did."""

    folder: Path
    total: int
    computed: int
    skipped: int
    statuses: dict[str, int]
    wall_s: float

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
        **{key: (list(v) if isinstance(v, tuple) else v) for key, v in run.sweep.items()},
        "status": result.status,
        "error": result.reason,
        **{k: result.stats.get(k) for k in ("wall_s", "rhs_evaluations", "steps", "rejected_steps", "t_reached",
                                            "steps_explicit", "steps_implicit", "method_switch_t")},
        "warning": result.warning,
        "traceback": result.traceback,
        **result.metrics,
        "config_json": json.dumps(run.resolved, sort_keys=True),
        "version": __version__,
    }
    return row


def _run_batch(folder: str, study: str, runs: list[ResolvedRun]) -> list[tuple[str, str]]:
    store = StudyStore(folder)
    out = []
    for run in runs:
        result = simulate(run.config)
        store.write_run(run.run_id, result.timeseries, summary_row(study, run, result))
        out.append((run.run_id, result.status))
    return out


def _batches(runs: list[ResolvedRun], jobs: int) -> list[list[ResolvedRun]]:
    """Four batches per worker (more when a batch would exceed 25 runs, for a lively progress
    bar), filled round-robin so that every batch mixes controllers and deltas alike and the
    workers finish together."""
    if not runs:
        return []
    count = min(len(runs), max(4 * jobs, math.ceil(len(runs) / 25)))
    return [runs[i::count] for i in range(count)]


def resolve_jobs(jobs: int | None) -> int:
    if jobs is None or jobs == 0:
        return os.cpu_count() or 1
    if jobs < 0:
        return max(1, (os.cpu_count() or 1) + 1 + jobs)
    return jobs


def run_study(
    study: Study,
    root: Path,
    jobs: int | None = None,
    backend: str = "loky",
    scheduler: str | None = None,
    force: bool = False,
    progress: bool = True,
) -> RunReport:
    """Compute every run of ``study`` that the store does not hold yet (all with ``force``)."""
    t0 = time.perf_counter()
    store = StudyStore(root / study.name)
    store.prepare(study.text, study.resolved_document())
    ids = [r.run_id for r in study.runs]
    if force:
        store.forget(ids)
    stored = store.stored_ids()
    todo = [r for r in study.runs if r.run_id not in stored]
    skipped = len(study.runs) - len(todo)
    n_jobs = resolve_jobs(jobs)
    counts: Counter = Counter()
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(study.runs), initial=skipped, unit="run", desc=study.name, dynamic_ncols=True)
    try:
        if todo:
            for status_list in _execute(store.folder, study.name, todo, n_jobs, backend, scheduler):
                for _, status in status_list:
                    counts[status] += 1
                if bar is not None:
                    failed = sum(v for k, v in counts.items() if k != "ok")
                    bar.set_postfix(failed=failed, refresh=False)
                    bar.update(len(status_list))
    finally:
        if bar is not None:
            bar.close()
        index = store.rebuild_index()
    statuses = Counter(index.loc[index.run_id.isin(ids), "status"]) if len(index) else Counter()
    return RunReport(store.folder, len(ids), len(todo), skipped, dict(statuses), time.perf_counter() - t0)


def _execute(folder: Path, name: str, todo: list[ResolvedRun], n_jobs: int, backend: str, scheduler: str | None):
    batches = _batches(todo, n_jobs)
    tasks = (delayed(_run_batch)(str(folder), name, b) for b in batches)
    if backend == "loky":
        if n_jobs == 1:
            for b in batches:
                yield _run_batch(str(folder), name, b)
            return
        yield from Parallel(n_jobs=n_jobs, backend="loky", return_as="generator_unordered")(tasks)
    elif backend == "dask":
        try:
            from dask.distributed import Client
        except ImportError:
            raise StudyError("--backend dask needs dask.distributed: pip install 'srfm-cli[dask]'") from None
        if not scheduler:
            raise StudyError("--backend dask needs --scheduler ADDRESS (e.g. tcp://10.0.0.5:8786)")
        try:
            client = Client(scheduler, timeout="10s")
        except OSError as exc:
            raise StudyError(f"--scheduler {scheduler}: cannot connect ({exc})") from None
        try:
            with parallel_config(backend="dask"):
                yield from Parallel(n_jobs=-1, return_as="generator_unordered")(tasks)
        finally:
            client.close()
    else:
        raise StudyError(f"--backend: expected loky or dask, got {backend!r}")
