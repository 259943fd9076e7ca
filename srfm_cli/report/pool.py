"""The report's worker pool: figure tasks and the time-series scan on worker processes when there
are several cores, inline otherwise."""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from ..store import StudyStore
from .drawing import FORMATS
from .grouping import Scan, boxes_over_runs, scan_timeseries


def _run_task(f, args, formats: list[str]) -> list[Path]:
    FORMATS[:] = formats
    return f(*args)


class _Pool:
    """Figure tasks and the time-series scan on worker processes (loky's process pool, its own:
    joblib's reusable one is joblib's) when there are several cores, inline otherwise:
    matplotlib's drawing is single-threaded Python, and every figure and every group of runs is
    independent."""

    def __init__(self, jobs: int, formats: list[str]):
        self.formats = formats
        self.executor = None
        if jobs > 1:
            from joblib.externals.loky import ProcessPoolExecutor

            self.executor = ProcessPoolExecutor(max_workers=jobs)
        self.jobs = jobs

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        if self.executor is not None:
            self.executor.shutdown(wait=True)

    def submit(self, f, *args):
        if self.executor is None:
            value = f(*args)
            return _Done(value)
        return self.executor.submit(f, *args)

    def figures(self, tasks: list) -> list:
        return [self.submit(_run_task, f, a, self.formats) for f, a in tasks]

    def scan(self, store: StudyStore, runs: pd.DataFrame, progress) -> Scan:
        """The scan of :func:`scan_timeseries`, its groups split between the workers."""
        ok = runs[runs.status == "ok"]
        keys = list(ok.groupby(["cell", "variant", "dgroup"], sort=False).groups)
        if self.executor is None or len(keys) < 2:
            return scan_timeseries(store, runs, progress)
        chunks = [keys[i:: 2 * self.jobs] for i in range(min(len(keys), 2 * self.jobs))]
        index = ok.set_index(["cell", "variant", "dgroup"]).index
        per_run = boxes_over_runs(runs)
        parts = [self.submit(scan_timeseries, store.folder, ok[index.isin(chunk)], False, per_run) for chunk in chunks]
        scans = [p.result() for p in parts]
        return Scan(pd.concat([s.per_run for s in scans], ignore_index=True),
                    {k: v for s in scans for k, v in s.boxes.items()},
                    {k: v for s in scans for k, v in s.samples.items()}, per_run)


class _Done:
    def __init__(self, value):
        self.value = value

    def result(self):
        return self.value
