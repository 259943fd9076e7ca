"""Wall time of one closed-loop run of the paper scenario (20 s, impact at 5 s).

    python benchmarks/bench_simulate.py            # N = 1, 2, 3; non-stiff runs and one stiff run
    python benchmarks/bench_simulate.py --quick    # N = 2 only

Each figure is the best of three runs after a warm-up run (compiled code loaded). Prints wall
time per run, right-hand-side evaluations per run and simulated seconds per wall second, and
before and after them the time of a plain Python loop of 10^7 additions: the shared machines
this was measured on change speed by up to 2x within minutes, and that loop tells the phase.
"""

from __future__ import annotations

import sys
import time

from srfm_cli.controllers import make_controller
from srfm_cli.params import RobotParams, ScenarioParams
from srfm_cli.simulate import RunConfig, simulate

CASES = [
    ("none", {}, "dop853"),
    ("nmpc_lqr", {"lqr": False}, "dop853"),
    ("smc_lqr", {"lqr": False}, "dop853"),
    ("smc_lqr", {"slow_model": "rigid"}, "radau"),
    ("nmpc_lqr", {"slow_model": "rigid"}, "radau"),
]


def python_loop_seconds() -> float:
    """Wall time of a pure-Python loop of 10^7 additions (machine-speed reference)."""
    t = time.perf_counter()
    s = 0
    for i in range(10**7):
        s += i
    return time.perf_counter() - t


def main() -> None:
    quick = "--quick" in sys.argv
    print(f"reference: Python loop of 10^7 additions {python_loop_seconds():.2f} s")
    modes = (2,) if quick else (1, 2, 3)
    print(f"{'N':>2} {'controller':<34} {'method':<7} {'status':<8} {'wall [ms]':>10} {'rhs evals':>10} {'sim s / wall s':>15}")
    for N in modes:
        for kind, params, method in CASES:
            if method == "radau" and N != 2:
                continue
            cfg = RunConfig(
                robot=RobotParams(modes=N),
                controller=make_controller(kind, **params),
                scenario=ScenarioParams(method=method),
            )
            simulate(cfg)  # warm-up: loads compiled code
            best = None
            reps = 1 if method == "radau" else 3
            for _ in range(reps):
                t = time.perf_counter()
                r = simulate(cfg)
                wall = time.perf_counter() - t
                best = wall if best is None else min(best, wall)
            label = kind + ("" if not params else " " + ",".join(f"{k}={v}" for k, v in params.items()))
            print(f"{N:>2} {label:<34} {method:<7} {r.status:<8} {best * 1e3:>10.1f} "
                  f"{r.stats['rhs_evaluations']:>10d} {r.stats['t_reached'] / best:>15.1f}")
    print(f"reference: Python loop of 10^7 additions {python_loop_seconds():.2f} s")


if __name__ == "__main__":
    main()
