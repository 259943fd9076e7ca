"""Whole studies under two versions of srfm, interleaved: fresh `srfm run --force` processes.

    python benchmarks/bench_versions.py OLD_CHECKOUT [--reps 3] [--only main,short600,mc,start]

OLD_CHECKOUT is a checkout of the other version (e.g. ``git worktree add /tmp/old v0.3.0``); it
is put first on ``PYTHONPATH`` for its runs, so both versions use this environment's packages
(and each its own compiled cache, keyed on its sources: compile both first). Each study runs
with ``--jobs 1`` and ``--jobs 2`` under both versions, in alternating order, ``--reps`` times;
best and median wall times are printed per version and jobs, with the ratios.

- main: studies/uncertainty.toml (42 runs of 20 s);
- short600: 600 seeded draws of delta of a 2 s run with the capture at 0.5 s, recorded every
  50 ms, both composites (the campaign's short runs);
- mc: benchmarks/bench_study.py's 400-run Monte Carlo study;
- start (not in the default): a process's serial start, ``--reps`` fresh processes a version
  alternated, after one untimed process each: the imports and the study's parse, then its first two runs (short600's), from
  which the compiled code's load is the first run's time minus the second's.
"""

from __future__ import annotations

import argparse
import json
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


START = """
import json, sys, time
t0 = time.perf_counter()
from pathlib import Path
from srfm_cli import runner
from srfm_cli.study import load_study
study = load_study(Path(sys.argv[1]))
t1 = time.perf_counter()
runner._compute(study.name, study.runs[0])
t2 = time.perf_counter()
runner._compute(study.name, study.runs[1])
t3 = time.perf_counter()
print(json.dumps({"imports and parse": t1 - t0, "load (first run - second)": (t2 - t1) - (t3 - t2)}))
"""


def start(code: Path | None, study: Path) -> dict[str, float]:
    """The serial start of one fresh process under the checkout ``code`` (see START)."""
    env = dict(os.environ)
    if code is not None:
        env["PYTHONPATH"] = f"{code}{os.pathsep}{env.get('PYTHONPATH', '')}"
    t = time.perf_counter()
    out = subprocess.run([sys.executable, "-c", START, str(study)], check=True, cwd=code or ROOT, env=env,
                         capture_output=True, text=True).stdout
    parts = json.loads(out.strip().splitlines()[-1])
    parts["process"] = time.perf_counter() - t
    return parts


def compare_start(versions: dict, study: Path, reps: int) -> None:
    for code in versions.values():
        # each version's bytecode written first, as `srfm run` writes it (where Python is told to
        # write none, a checkout never run through `srfm run` compiled its sources in every process)
        subprocess.run([sys.executable, "-m", "compileall", "-q", str((code or ROOT) / "srfm_cli")], check=True)
        start(code, study)  # (one untimed process each: a cold file cache, a runtime first kept)
    seen = {v: [] for v in versions}
    for rep in range(reps):
        for v in versions if rep % 2 == 0 else list(versions)[::-1]:
            seen[v].append(start(versions[v], study))
    for key in seen["old"][0]:
        o = sorted(s[key] for s in seen["old"])
        n = sorted(s[key] for s in seen["new"])
        print(f"start, {key}: old {o[0]:.3f}-{o[-1]:.3f} s (median {statistics.median(o):.3f}); "
              f"new {n[0]:.3f}-{n[-1]:.3f} s (median {statistics.median(n):.3f})", flush=True)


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
            if name == "start":
                compare_start(versions, studies["short600"], args.reps)
                continue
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
