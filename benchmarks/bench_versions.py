"""Whole studies under two versions of srfm, interleaved: fresh `srfm run --force` processes.

    python benchmarks/bench_versions.py OLD_CHECKOUT [--reps 3] [--only main,short600,mc]

OLD_CHECKOUT is a checkout of the other version (e.g. ``git worktree add /tmp/old v0.3.0``); it
is put first on ``PYTHONPATH`` for its runs, so both versions use this environment's packages
(and each its own compiled cache, keyed on its sources: compile both first). Each study runs
with ``--jobs 1`` and ``--jobs 2`` under both versions, in alternating order, ``--reps`` times;
best and median wall times are printed per version and jobs, with the ratios.

- main: studies/uncertainty.toml (42 runs of 20 s);
- short600: 600 seeded draws of delta of a 2 s run with the capture at 0.5 s, recorded every
  50 ms, both composites (the campaign's short runs);
- mc: benchmarks/bench_study.py's 400-run Monte Carlo study.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_study import MC  # noqa: E402
from campaign import campaign_study  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]

def run(code: Path | None, study: Path, res: Path, jobs: int) -> float:
    """Wall time of one `srfm run` of ``study`` under the checkout ``code`` (None: this one)."""
    env = dict(os.environ)
    if code is not None:
        env["PYTHONPATH"] = f"{code}{os.pathsep}{env.get('PYTHONPATH', '')}"
    t = time.perf_counter()
    # run from the version's own folder: ``python -m`` puts the working directory ahead of
    # PYTHONPATH, so from this checkout every "old" run was this version (before 0.6.0)
    subprocess.run([sys.executable, "-m", "srfm_cli", "run", str(study), "--results", str(res), "--force",
                    "--jobs", str(jobs), "-q"], check=True, cwd=code or ROOT, env=env, stdout=subprocess.DEVNULL)
    return time.perf_counter() - t


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("old", type=Path)
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--only", default="main,short600,mc")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        studies = {"main": ROOT / "studies" / "uncertainty.toml", "short600": tmp / "short600.toml",
                   "mc": tmp / "mc.toml"}
        studies["short600"].write_text(campaign_study("short600", 600))
        studies["mc"].write_text(MC)
        versions = {"old": args.old.resolve(), "new": None}
        for v, code in versions.items():  # what each side runs, checked the way it runs
            env = dict(os.environ, PYTHONPATH=f"{code}{os.pathsep}{os.environ.get('PYTHONPATH', '')}") if code \
                else None
            where = subprocess.run([sys.executable, "-c", "import srfm_cli; print(srfm_cli.__version__, "
                                    "srfm_cli.__file__)"], cwd=code or ROOT, env=env, capture_output=True,
                                   text=True, check=True).stdout.strip()
            print(f"{v}: srfm {where}", flush=True)
        for name in args.only.split(","):
            walls = {(v, j): [] for v in versions for j in (1, 2)}
            order = [(v, j) for v in versions for j in (1, 2)]
            for rep in range(args.reps):
                for v, j in order if rep % 2 == 0 else order[::-1]:
                    walls[(v, j)].append(run(versions[v], studies[name], tmp / f"res-{v}", j))
            for j in (1, 2):
                o, n = walls[("old", j)], walls[("new", j)]
                print(f"{name} --jobs {j}: old best {min(o):.2f} s median {statistics.median(o):.2f} s; "
                      f"new best {min(n):.2f} s median {statistics.median(n):.2f} s; new/old {min(n) / min(o):.2f} "
                      f"(best)", flush=True)
            for v in versions:
                print(f"  {v}: --jobs 2 over --jobs 1 {min(walls[(v, 1)]) / min(walls[(v, 2)]):.2f}x (best)", flush=True)


if __name__ == "__main__":
    main()
