"""A study on a local Dask cluster against the thread backend, and a worker killed mid-study.

    python benchmarks/bench_cluster.py [--runs 200] [--kill-after SECONDS]

A scheduler and two worker processes of one thread each are started on this machine with the
`dask` command line, as a cluster's would be: one worker under a nanny, one without (so its
BLAS is free to use every core). The study (N runs of 2 s with a capture at 0.5 s, both
composites) is run

1. with the thread backend, ``--jobs 2`` (the reference),
2. on the cluster (``--backend dask``), wall time of the `srfm run` process,
3. on the cluster again with ``--force``, the worker without a nanny killed (SIGKILL) after
   ``--kill-after`` seconds (default: half of 2.'s wall time): the study must complete with
   every run ``ok``; the line says whether the study was still running when the worker died
   (a kill after its end tests nothing),

and every run's time series of 2. and 3. is compared with the thread backend's, bit for bit.
"""

from __future__ import annotations

import argparse
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
from campaign import campaign_study  # noqa: E402


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def srfm(*args: str) -> float:
    t = time.perf_counter()
    subprocess.run([sys.executable, "-m", "srfm_cli", *args, "-q"], check=False, cwd=ROOT)
    return time.perf_counter() - t


def series(folder: Path) -> dict[str, np.ndarray]:
    import pyarrow.parquet as pq

    from srfm_cli.store import StudyStore

    store = StudyStore(folder)
    runs = pq.read_table(folder / "runs.parquet", columns=["run_id", "status"]).to_pylist()
    assert all(r["status"] == "ok" for r in runs), {r["status"] for r in runs}
    out = {}
    for r in runs:
        t = store._series_table(None, r["run_id"])
        out[r["run_id"]] = np.column_stack([t.column(c).to_numpy() for c in t.column_names if c != "run_id"])
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=200)
    ap.add_argument("--kill-after", type=float, default=None,
                    help="seconds into the forced run (default: half the first cluster run's wall time)")
    args = ap.parse_args()
    dask = shutil.which("dask", path=str(Path(sys.executable).parent)) or "dask"
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        study = tmp / "cluster.toml"
        study.write_text(campaign_study("cluster", args.runs))
        ref_root, dask_root = tmp / "threads", tmp / "dask"
        wall = srfm("run", str(study), "--results", str(ref_root), "--jobs", "2")
        print(f"threads --jobs 2: {wall:.1f} s for {args.runs} runs", flush=True)
        ref = series(ref_root / "cluster")
        port = free_port()
        address = f"tcp://127.0.0.1:{port}"
        env = {**os.environ, "DASK_DISTRIBUTED__WORKER__DAEMON": "False"}
        procs = [subprocess.Popen([dask, "scheduler", "--port", str(port), "--no-dashboard"], env=env,
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
        try:
            time.sleep(3)
            worker = [dask, "worker", address, "--nthreads", "1", "--no-dashboard"]
            procs.append(subprocess.Popen(worker, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
            bare = subprocess.Popen([*worker, "--no-nanny"], env=env, stdout=subprocess.DEVNULL,
                                    stderr=subprocess.DEVNULL)
            procs.append(bare)
            time.sleep(5)
            wall = srfm("run", str(study), "--results", str(dask_root), "--backend", "dask", "--scheduler", address)
            got = series(dask_root / "cluster")
            same = sum(np.array_equal(ref[k], got[k]) for k in ref)
            print(f"dask, 2 workers (one under a nanny, one without): {wall:.1f} s; runs equal bit for bit to "
                  f"threads: {same} of {len(ref)}", flush=True)
            t = time.perf_counter()
            run = subprocess.Popen([sys.executable, "-m", "srfm_cli", "run", str(study), "--results", str(dask_root),
                                    "--backend", "dask", "--scheduler", address, "--force", "-q"], cwd=ROOT)
            kill_after = wall / 2 if args.kill_after is None else args.kill_after
            time.sleep(kill_after)
            mid = run.poll() is None
            bare.send_signal(signal.SIGKILL)
            code = run.wait()
            wall = time.perf_counter() - t
            got = series(dask_root / "cluster")
            same = sum(np.array_equal(ref[k], got[k]) for k in ref)
            when = "mid-study" if mid else "after the study had ended: no kill was tested"
            print(f"dask --force, the worker without a nanny killed after {kill_after:.1f} s ({when}): exit {code}, "
                  f"{wall:.1f} s; {len(got)} runs ok, equal bit for bit to threads: {same} of {len(ref)}", flush=True)
        finally:
            for p in procs:
                p.kill()


if __name__ == "__main__":
    main()
