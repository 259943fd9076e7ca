"""Engine benchmarks: whole studies from the shell, start-up included.

    python benchmarks/bench_study.py

1. `srfm run studies/uncertainty.toml` (2 controllers x 21 deltas, 20 s runs) on every core.
2. A 400-run study (2 controllers x 200 deltas, 4 s runs) with --jobs 1 and --jobs 2: speed-up.
3. The engine's overhead per run: wall time of the --jobs 1 study minus the runs' own
   simulate() time, per run, relative to a run's mean time.
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pandas as pd

ROOT = Path(__file__).resolve().parents[1]

STUDY_400 = """
[study]
name = "bench400"
[scenario]
t_end = 4.0
move = [0.0, 4.0]
[impact]
t = 2.0
[uncertainty]
delta = { start = -0.2, stop = 0.2, num = 200 }
[controllers.nmpc]
kind = "nmpc_lqr"
lqr = false
[controllers.smc]
kind = "smc_lqr"
lqr = false
"""


def srfm(*args: str) -> float:
    t = time.perf_counter()
    subprocess.run([sys.executable, "-m", "srfm_cli", *args, "-q"], check=True, cwd=ROOT)
    return time.perf_counter() - t


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        res = Path(tmp) / "results"
        srfm("run", "studies/smoke.toml", "--results", str(res))  # warm the compiled-code cache
        wall = srfm("run", "studies/uncertainty.toml", "--results", str(res), "--force")
        runs = pd.read_parquet(res / "uncertainty" / "runs.parquet")
        print(f"uncertainty.toml: {len(runs)} runs, {wall:.1f} s wall on every core from the shell "
              f"(runs' own time {runs.wall_s.sum():.1f} s, mean {runs.wall_s.mean() * 1e3:.0f} ms)")

        study = Path(tmp) / "bench400.toml"
        study.write_text(STUDY_400)
        walls = {}
        for jobs in (1, 2):
            walls[jobs] = srfm("run", str(study), "--results", str(res), "--force", "--jobs", str(jobs))
            if jobs == 1:  # the runs' own time, measured without a second worker beside them
                runs = pd.read_parquet(res / "bench400" / "runs.parquet")
                own = runs.wall_s.sum()
        print(f"400-run study: --jobs 1 {walls[1]:.1f} s, --jobs 2 {walls[2]:.1f} s, "
              f"speed-up {walls[1] / walls[2]:.2f}x")
        per_run = (walls[1] - own) / len(runs)
        print(f"engine overhead with --jobs 1 (start-up included): {per_run * 1e3:.1f} ms per run = "
              f"{100 * per_run / runs.wall_s.mean():.1f}% of a run's {runs.wall_s.mean() * 1e3:.0f} ms")


if __name__ == "__main__":
    main()
