"""Interleaved A/B timing of one run: a git revision against the working tree, in one process.

    python benchmarks/bench_ab.py REV [--reps 21] [--kinds none,nmpc_lqr,smc_lqr]
                                      [--old-params JSON] [--new-params JSON]
    python benchmarks/bench_ab.py --plugin FILE.py:CLASS --kinds nmpc_lqr [--reps 21]

The machines this project is measured on change speed for compiled code by 1.4-2x within
minutes, so timings from separate processes, even minutes apart, cannot resolve a change of
5-10%. This script imports both versions of the package side by side (REV's ``srfm_cli``
exported under another name; every import inside the package is relative), runs the 20 s
N = 2 paper scenario with each in alternation (ABAB..., then BABA..) and prints per controller
the best and median wall time of each and the median of the paired ratios new / old, the
figure that the drift cancels out of. It also prints whether both versions made the same
number of right-hand-side evaluations.

The controllers run with ``--old-params`` / ``--new-params`` (default ``{"lqr": false}`` for
both; ``none`` takes none): ``--new-params '{}'`` times the working tree's default composite
against the revision's controller without fast part. ``--fresh-design`` clears a version's
cache of fast-part designs before each of its runs (a study shares the design at the initial
pose between its runs but designs anew at every capture pose; repeated runs of one
configuration would otherwise find both cached).

With ``--plugin``, both sides are the working tree: the built-in kind (the one of ``--kinds``)
against the plug-in class with the same parameters (``benchmarks/plugins/nmpc_copy.py`` holds the
built-in NMPC law copied into a plug-in file), and the runs must agree to the last bit.

The exported copies and their compiled code are kept under ``~/.cache/srfm/ab`` (or
``$SRFM_NUMBA_CACHE/ab``), so only the first comparison against a revision compiles it (two to
four minutes per version).
"""

from __future__ import annotations

import argparse
import hashlib
import importlib
import json
import os
import shutil
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def _cache_root() -> Path:
    if "SRFM_NUMBA_CACHE" in os.environ:
        return Path(os.environ["SRFM_NUMBA_CACHE"]) / "ab"
    return Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "srfm" / "ab"


def _digest(folder: Path) -> str:
    h = hashlib.sha256()
    for path in sorted(folder.rglob("*.py")):
        h.update(str(path.relative_to(folder)).encode())
        h.update(path.read_bytes())
    return h.hexdigest()[:12]


def _install(src: Path, root: Path, name: str) -> None:
    """Copy the package folder ``src`` to root/name unless an identical copy is there (a copy's
    compiled code stays valid only while its files keep their paths and times)."""
    dest = root / name
    if dest.exists() and _digest(dest) == _digest(src):
        return
    shutil.rmtree(dest, ignore_errors=True)
    shutil.copytree(src, dest, ignore=shutil.ignore_patterns("__pycache__"))


def _export(rev: str, root: Path) -> str:
    """REV's srfm_cli under root as srfm_ab_<commit>; returns the module name."""
    commit = subprocess.run(["git", "rev-parse", "--short=10", rev], cwd=ROOT, check=True,
                            capture_output=True, text=True).stdout.strip()
    name = f"srfm_ab_{commit}"
    with tempfile.TemporaryDirectory() as tmp:
        archive = Path(tmp) / "src.tar"
        subprocess.run(["git", "archive", "-o", str(archive), commit, "srfm_cli"], cwd=ROOT, check=True)
        with tarfile.open(archive) as tar:
            if hasattr(tarfile, "data_filter"):  # Python >= 3.11.4
                tar.extractall(tmp, filter="data")
            else:
                tar.extractall(tmp)  # noqa: S202 - our own git archive
        _install(Path(tmp) / "srfm_cli", root, name)
    return name


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("rev", nargs="?", help="the git revision to compare the working tree with (e.g. HEAD~1)")
    ap.add_argument("--plugin", help="time this plug-in (FILE.py:CLASS) against the built-in kind instead")
    ap.add_argument("--reps", type=int, default=21, help="timed runs per version and controller")
    ap.add_argument("--kinds", default="none,nmpc_lqr,smc_lqr", help="controllers, comma-separated")
    ap.add_argument("--old-params", default='{"lqr": false}', help="controller parameters of REV's runs (JSON)")
    ap.add_argument("--new-params", default='{"lqr": false}', help="controller parameters of the working tree's runs")
    ap.add_argument("--fresh-design", action="store_true", help="design the fast part anew in every run")
    args = ap.parse_args()
    params_of = {"old": json.loads(args.old_params), "new": json.loads(args.new_params)}
    if args.plugin:
        return plugin_ab(args, params_of["new"])
    if not args.rev:
        ap.error("give a revision (or --plugin)")
    root = _cache_root()
    root.mkdir(parents=True, exist_ok=True)
    old = _export(args.rev, root)
    new = "srfm_ab_worktree"
    _install(ROOT / "srfm_cli", root, new)
    sys.path.insert(0, str(root))
    versions = {}
    clear_design = {}
    for name in (old, new):
        # compiled code per version and content, as the package keys its own cache: numba checks
        # only a function's own file, and a cached function may hold inlined code of another
        os.environ["NUMBA_CACHE_DIR"] = str(root / "numba" / f"{name}-{_digest(root / name)}")
        t = time.perf_counter()
        mods = [importlib.import_module(f"{name}.{m}") for m in ("controllers", "params", "simulate")]
        versions[name] = mods
        design = getattr(importlib.import_module(f"{name}.controllers.composite"), "_reference_design", None)
        clear_design[name] = design.cache_clear if (design is not None and args.fresh_design) else (lambda: None)
        print(f"{name}: imported in {time.perf_counter() - t:.1f} s", flush=True)
    print(f"{'controller':<10} {'old best':>9} {'old med':>8} {'new best':>9} {'new med':>8} "
          f"{'new/old (median of pairs)':>26}  evaluations")
    for kind in args.kinds.split(","):
        cfgs, evals, times = {}, {}, {}
        for name, (ctrl, params, sim) in versions.items():
            own = params_of["old" if name == old else "new"]
            c = ctrl.make_controller(kind) if kind == "none" else ctrl.make_controller(kind, **own)
            cfgs[name] = sim.RunConfig(robot=params.RobotParams(modes=2), controller=c, scenario=params.ScenarioParams())
            t = time.perf_counter()
            r = sim.simulate(cfgs[name])  # warm-up: loads (or compiles) the code
            print(f"  {name} {kind}: warm-up {time.perf_counter() - t:.1f} s", flush=True)
            evals[name] = r.stats["rhs_evaluations"]
            times[name] = []
        for rep in range(args.reps):
            for name in (old, new) if rep % 2 == 0 else (new, old):
                sim = versions[name][2]
                clear_design[name]()
                t = time.perf_counter()
                sim.simulate(cfgs[name])
                times[name].append(time.perf_counter() - t)
        a, b = np.array(times[old]) * 1e3, np.array(times[new]) * 1e3
        same = "same" if evals[old] == evals[new] else f"{evals[old]} -> {evals[new]}"
        print(f"{kind:<10} {a.min():>9.1f} {np.median(a):>8.1f} {b.min():>9.1f} {np.median(b):>8.1f} "
              f"{np.median(b / a):>26.3f}  {same}", flush=True)


def plugin_ab(args, params: dict) -> None:
    """The built-in kind against the plug-in ``args.plugin``, interleaved, in the working tree."""
    sys.path.insert(0, str(ROOT))
    from srfm_cli.controllers import make_controller
    from srfm_cli.controllers.plugins import controller_class
    from srfm_cli.params import RobotParams, ScenarioParams
    from srfm_cli.simulate import RunConfig, simulate

    kind = args.kinds.split(",")[0]
    cls = controller_class(args.plugin)
    cfgs = {"built-in": RunConfig(robot=RobotParams(modes=2), controller=make_controller(kind, **params),
                                  scenario=ScenarioParams()),
            "plug-in": RunConfig(robot=RobotParams(modes=2), controller=cls(**params), scenario=ScenarioParams())}
    blocks, times = {}, {name: [] for name in cfgs}
    for name, cfg in cfgs.items():
        t = time.perf_counter()
        blocks[name] = simulate(cfg).block  # warm-up: loads (or compiles) the code
        print(f"  {name} {kind}: warm-up {time.perf_counter() - t:.1f} s", flush=True)
    for rep in range(args.reps):
        for name in ("built-in", "plug-in") if rep % 2 == 0 else ("plug-in", "built-in"):
            t = time.perf_counter()
            simulate(cfgs[name])
            times[name].append(time.perf_counter() - t)
    a, b = np.array(times["built-in"]) * 1e3, np.array(times["plug-in"]) * 1e3
    same = "bit-identical" if np.array_equal(blocks["built-in"], blocks["plug-in"], equal_nan=True) else "DIFFERENT"
    print(f"{'controller':<10} {'built-in best':>13} {'med':>8} {'plug-in best':>13} {'med':>8} "
          f"{'plug-in/built-in (median of pairs)':>35}  runs")
    print(f"{kind:<10} {a.min():>13.1f} {np.median(a):>8.1f} {b.min():>13.1f} {np.median(b):>8.1f} "
          f"{np.median(b / a):>35.3f}  {same}", flush=True)


if __name__ == "__main__":
    main()
