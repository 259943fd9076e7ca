"""Report benchmark: `srfm report` on a 400-run and a 2,000-run Monte Carlo study.

    python benchmarks/bench_report.py [--sizes 400,2000] [--reps 2]

The 400-run study: 100 seeded deltas x impact mass 1.0 / 2.5, NMPC and SMC without the fast
part, 20 s runs. The 2,000-run study: 500 seeded deltas, the same otherwise, 8 s runs. Each
store is built once (`srfm run`, not timed here), then `srfm report` runs ``--reps`` times from
the shell on every core; printed: wall time (best and median) and the peak resident memory of
the largest process (the report itself or one of its figure workers).
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

STUDY = """
[study]
name = "bench{n}"
[scenario]
t_end = {t_end}
[uncertainty]
delta = {{ samples = {draws}, low = -0.2, high = 0.2, seed = 1 }}
[controllers.nmpc]
kind = "nmpc_lqr"
lqr = false
[controllers.smc]
kind = "smc_lqr"
lqr = false
[sweep]
"impact.mass" = [1.0, 2.5]
"""


def report_once(folder: Path) -> tuple[float, float]:
    """(wall s, peak RSS MB of the largest process) of one `srfm report` in a fresh process."""
    code = ("import resource, subprocess, sys, time; t = time.perf_counter(); "
            f"subprocess.run([sys.executable, '-m', 'srfm_cli', 'report', {str(folder)!r}, '-q'], check=True); "
            "w = time.perf_counter() - t; "
            "print(w, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024)")
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True).stdout
    last = out.strip().splitlines()[-1].split()  # srfm report prints its own line first
    return float(last[0]), float(last[1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="400,2000")
    ap.add_argument("--reps", type=int, default=2)
    args = ap.parse_args()
    sizes = [int(s) for s in args.sizes.split(",")]
    with tempfile.TemporaryDirectory() as tmp:
        res = Path(tmp) / "results"
        best = {}
        for n in sizes:
            draws, t_end = (n // 4, 20.0 if n <= 400 else 8.0)
            study = Path(tmp) / f"bench{n}.toml"
            study.write_text(STUDY.format(n=n, t_end=t_end, draws=draws))
            t = time.perf_counter()
            subprocess.run([sys.executable, "-m", "srfm_cli", "run", str(study), "--results", str(res), "-q"],
                           check=True, stdout=subprocess.DEVNULL)
            print(f"{n} runs ({t_end:g} s each): store built in {time.perf_counter() - t:.0f} s", flush=True)
            walls, rss = [], []
            for _ in range(args.reps):
                w, m = report_once(res / f"bench{n}")
                walls.append(w)
                rss.append(m)
            best[n] = min(walls)
            print(f"srfm report, {n} runs: best {min(walls):.1f} s, median {statistics.median(walls):.1f} s wall; "
                  f"peak RSS {max(rss):.0f} MB", flush=True)
        if len(best) > 1:
            a, b = sizes[0], sizes[-1]
            print(f"{b} runs / {a} runs: {best[b] / best[a]:.2f}x the time for {b / a:.0f}x the runs")


if __name__ == "__main__":
    main()
