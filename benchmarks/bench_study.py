"""Engine benchmarks: whole studies from the shell, start-up included.

    python benchmarks/bench_study.py [--reps 3] [--only main,short,short600,mc]

Each study runs with ``--jobs 1`` and ``--jobs 2`` (the thread backend, the default),
alternating, ``--reps`` times each, every time a fresh `srfm run ... --force` process; the
best and the median wall time of each are printed with their ratio.

- main: `studies/uncertainty.toml`, the main job (2 composites x 21 deltas, 20 s runs).
- short: 8 runs of 10 s (2 controllers x 4 deltas) with a largest step of 1 ms.
- short600: a campaign's short runs, 600 seeded draws of delta of a 2 s run with the capture at
  0.5 s, recorded every 50 ms, both composites (``benchmarks/campaign.py``).
- mc: a Monte Carlo study of 400 runs: 100 seeded deltas x impact mass 1.0 / 2.5, NMPC and
  SMC without the fast part, otherwise defaults; its statuses are printed too.

- ceiling: the main job's runs in this one process with the compiled code loaded, on one
  thread and on two (alternating): what two cores give the runs' own work, without start-up,
  store or progress bar; the shell figures above cannot beat it. Then the same runs in one
  process alone against two processes at once, each computing all of them: what the machine's
  two cores give this work with no GIL shared (the threads' ceiling cannot beat that either).

Last, the engine's overhead per run with ``--jobs 1``: the main job's wall time minus the
runs' own simulate() time, per run (start-up included), and the cost of writing one run as a
batch of its own.

Two versions before and after a change: ``bench_versions.py OLD_CHECKOUT`` runs the main job,
short600 and mc under both, interleaved.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
from campaign import campaign_study  # noqa: E402

SHORT = """
[study]
name = "bench_short"
[scenario]
t_end = 10.0
dt = 0.001
[uncertainty]
delta = [-0.2, -0.1, 0.1, 0.2]
[controllers.nmpc_lqr]
kind = "nmpc_lqr"
[controllers.smc_lqr]
kind = "smc_lqr"
"""

MC = """
[study]
name = "bench_mc"
[uncertainty]
delta = { samples = 100, low = -0.2, high = 0.2, seed = 1 }
[controllers.nmpc]
kind = "nmpc_lqr"
lqr = false
[controllers.smc]
kind = "smc_lqr"
lqr = false
[sweep]
"impact.mass" = [1.0, 2.5]
"""


def srfm(*args: str) -> float:
    t = time.perf_counter()
    subprocess.run([sys.executable, "-m", "srfm_cli", *args, "-q"], check=True, cwd=ROOT,
                   stdout=subprocess.DEVNULL)
    return time.perf_counter() - t


def compare(study: Path, res: Path, reps: int) -> dict[int, list[float]]:
    walls: dict[int, list[float]] = {1: [], 2: []}
    for rep in range(reps):
        for jobs in (1, 2) if rep % 2 == 0 else (2, 1):
            walls[jobs].append(srfm("run", str(study), "--results", str(res), "--force", "--jobs", str(jobs)))
    return walls


def show(label: str, walls: dict[int, list[float]]) -> None:
    b1, b2 = min(walls[1]), min(walls[2])
    m1, m2 = statistics.median(walls[1]), statistics.median(walls[2])
    print(f"{label}: --jobs 1 best {b1:.1f} s median {m1:.1f} s; --jobs 2 best {b2:.1f} s median {m2:.1f} s; "
          f"speed-up {b1 / b2:.2f}x (best), {m1 / m2:.2f}x (median)", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--only", default="main,short,short600,mc,ceiling")
    ap.add_argument("--alone-at", type=float, help=argparse.SUPPRESS)  # (a process of the cores figure)
    args = ap.parse_args()
    if args.alone_at is not None:
        return _alone(args.alone_at)
    only = set(args.only.split(","))
    with tempfile.TemporaryDirectory() as tmp:
        res = Path(tmp) / "results"
        srfm("run", "studies/smoke.toml", "--results", str(res))  # compiled code in the cache
        if "main" in only:
            walls = compare(ROOT / "studies" / "uncertainty.toml", res, args.reps)
            show("main job (studies/uncertainty.toml, 42 runs)", walls)
            runs = pd.read_parquet(res / "uncertainty" / "runs.parquet")
            one = srfm("run", "studies/uncertainty.toml", "--results", str(res), "--force", "--jobs", "1")
            runs = pd.read_parquet(res / "uncertainty" / "runs.parquet")
            per_run = (one - runs.wall_s.sum()) / len(runs)
            print(f"  engine overhead with --jobs 1 (start-up included): {per_run * 1e3:.1f} ms per run, "
                  f"{100 * per_run / runs.wall_s.mean():.0f}% of a run's own {runs.wall_s.mean() * 1e3:.0f} ms; "
                  f"statuses {runs.status.value_counts().to_dict()}")
            nothing = srfm("run", "studies/uncertainty.toml", "--results", str(res))
            print(f"  start-up and index alone (every run stored): {nothing:.2f} s")
        for name, text, label in (("short", SHORT, "8 runs of 10 s, dt 1 ms"),
                                  ("short600", campaign_study("bench_short600", 600), "600 short runs of 2 s"),
                                  ("mc", MC, "Monte Carlo, 400 runs")):
            if name not in only:
                continue
            study = Path(tmp) / f"{name}.toml"
            study.write_text(text)
            walls = compare(study, res, args.reps)
            show(label, walls)
            runs = pd.read_parquet(res / f"bench_{name}" / "runs.parquet")
            switched = int(runs.method_switch_t.notna().sum()) if "method_switch_t" in runs else 0
            print(f"  statuses {runs.status.value_counts().to_dict()}; runs that switched to Radau: {switched}")
        if "ceiling" in only:
            _ceiling(args.reps)
            _cores(args.reps)
    _write_cost()


def _ceiling(reps: int) -> None:
    """The main job's simulate() calls on 1 and on 2 threads of this process, best and median."""
    from concurrent.futures import ThreadPoolExecutor

    from threadpoolctl import threadpool_limits

    from srfm_cli.simulate import simulate
    from srfm_cli.study import load_study

    configs = [r.config for r in load_study(ROOT / "studies" / "uncertainty.toml").runs]
    simulate(configs[0])  # the compiled code loaded
    walls: dict[int, list[float]] = {1: [], 2: []}
    with threadpool_limits(limits=1, user_api="blas"):
        for rep in range(reps):
            for jobs in (1, 2) if rep % 2 == 0 else (2, 1):
                t = time.perf_counter()
                with ThreadPoolExecutor(max_workers=jobs) as pool:
                    list(pool.map(simulate, configs))
                walls[jobs].append(time.perf_counter() - t)
    show("ceiling: the main job's runs in one process, code loaded", walls)


def _cores(reps: int) -> None:
    """The main job's runs in one process alone, and in two processes at once (each computing all
    of them on one thread): what this machine's two cores give the runs themselves, with no GIL
    shared. A thread backend cannot beat it."""
    def launch(start: float) -> subprocess.Popen:
        return subprocess.Popen([sys.executable, __file__, "--alone-at", repr(start)], cwd=ROOT, text=True,
                                stdout=subprocess.PIPE)

    def pair() -> list[float]:
        start = time.time() + 8  # (the start waits for the imports)
        return [float(p.communicate()[0]) for p in [launch(start), launch(start)]]

    for rep in range(reps):  # (alone first, then the pair first: the machine drifts within minutes)
        if rep % 2 == 0:
            alone, both = float(launch(time.time() + 8).communicate()[0]), pair()
        else:
            both, alone = pair(), float(launch(time.time() + 8).communicate()[0])
        print(f"cores: the main job's runs in one process {alone:.2f} s alone, {both[0]:.2f} and {both[1]:.2f} s "
              f"in two processes at once: two cores give {2 * alone / max(both):.2f}x")


def _alone(start: float) -> None:
    """One process of :func:`_cores`: the main job's runs from ``start`` (time.time()) on; prints
    their wall time."""
    from threadpoolctl import threadpool_limits

    from srfm_cli.simulate import simulate
    from srfm_cli.study import load_study

    configs = [r.config for r in load_study(ROOT / "studies" / "uncertainty.toml").runs]
    with threadpool_limits(limits=1, user_api="blas"):
        simulate(configs[0])  # the compiled code loaded
        time.sleep(max(0.0, start - time.time()))
        t = time.perf_counter()
        for config in configs:
            simulate(config)
    print(time.perf_counter() - t)


def _write_cost() -> None:
    """Milliseconds to store one run of the paper scenario (its 2,001 samples) as a batch of its own
    (its two files: the time series and the summary row), best of 20. In a study a run shares its
    batch with up to 99 others: ``bench_store.py`` gives that cost."""
    from srfm_cli.controllers import make_controller
    from srfm_cli.simulate import RunConfig, simulate
    from srfm_cli.store import StudyStore

    r = simulate(RunConfig(controller=make_controller("nmpc_lqr")))
    with tempfile.TemporaryDirectory() as tmp:
        store = StudyStore(tmp)
        (store.folder / "timeseries").mkdir()
        (store.folder / "runs").mkdir()
        best = float("inf")
        for i in range(20):
            t = time.perf_counter()
            store.write_run(f"r{i}", {"run_id": f"r{i}"}, r.columns, r.block)
            best = min(best, time.perf_counter() - t)
    print(f"writing one run as a batch of its own ({len(r.timeseries)} samples, {r.timeseries.shape[1]} columns): "
          f"{best * 1e3:.1f} ms (best of 20)")


if __name__ == "__main__":
    main()
