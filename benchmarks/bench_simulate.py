"""Wall time of one closed-loop run of the paper scenario (20 s, impact at 5 s).

    python benchmarks/bench_simulate.py            # N = 1, 2, 3; non-stiff runs and one stiff run
    python benchmarks/bench_simulate.py --quick    # N = 2 only

Each figure is the best of three runs after a warm-up run (compiled code loaded). Prints wall
time per run, right-hand-side evaluations per run and simulated seconds per wall second, and
before and after them the time of one evaluation of the N = 2 dynamics in a compiled loop:
the shared machines this was measured on change speed by up to 2x within minutes, and that
figure tells the phase (a plain Python loop does not: it ran at full speed while the compiled
code ran at half). Last, the same free motion integrated by scipy's solve_ivp with one Python
call per evaluation, against srfm's compiled loop.
"""

from __future__ import annotations

import sys
import time

import numpy as np
from bench_dynamics import _loop_ws  # the compiled dynamics loop (benchmarks/ is on sys.path)

from srfm_cli.controllers import make_controller
from srfm_cli.model import kernel as k
from srfm_cli.model.robot import Model
from srfm_cli.params import RobotParams, ScenarioParams
from srfm_cli.simulate import RunConfig, simulate

CASES = [
    ("none", {}, "auto"),
    ("nmpc_lqr", {"lqr": False}, "auto"),
    ("smc_lqr", {"lqr": False}, "auto"),
    ("nmpc_lqr", {}, "auto"),
    ("smc_lqr", {}, "auto"),
    ("smc_lqr", {"slow_model": "rigid", "fast": "paper"}, "radau"),
    ("nmpc_lqr", {"slow_model": "rigid", "fast": "paper"}, "radau"),
]


def dynamics_us() -> float:
    """Microseconds per evaluation of H, c and q'' (N = 2) in a compiled loop, best of 3:
    the machine-speed reference."""
    p = Model(RobotParams(modes=2)).p
    rng = np.random.default_rng(0)
    q, qd = rng.uniform(-0.3, 0.3, 9), rng.uniform(-0.3, 0.3, 9)
    _loop_ws(p, q, qd, 10)
    best = np.inf
    for _ in range(3):
        t = time.perf_counter()
        _loop_ws(p, q, qd, 100_000)
        best = min(best, (time.perf_counter() - t) / 100_000 * 1e6)
    return best


def python_driven_baseline() -> tuple[float, float, int]:
    """The 20 s N = 2 free motion without impact, once with scipy's solve_ivp (DOP853, the same
    tolerances and records) calling the compiled dynamics from Python at every evaluation, once
    with srfm's compiled loop: (scipy wall [s], srfm wall [s], scipy evaluations). A lower
    bound on what a plain numpy right-hand side costs, measured in the same minutes."""
    from scipy.integrate import solve_ivp

    from srfm_cli.model.robot import initial_state
    from srfm_cli.params import ImpactParams

    robot = RobotParams(modes=2)
    sc = ScenarioParams()
    cfg = RunConfig(robot=robot, controller=make_controller("none"), scenario=sc, impact=ImpactParams(enabled=False))
    simulate(cfg)
    t = time.perf_counter()
    simulate(cfg)
    ours = time.perf_counter() - t
    p = Model(robot).p
    q0, qd0 = initial_state(robot, sc.start_task(), elbow=sc.elbow)
    n = q0.shape[0]
    tau = np.zeros(n)
    qdd = np.empty(n)

    def rhs(_t, y):
        k.accel(p, y[:n], y[n:], tau, qdd)
        return np.concatenate([y[n:], qdd])

    t = time.perf_counter()
    sol = solve_ivp(rhs, (0.0, sc.t_end), np.r_[q0, qd0], method="DOP853", rtol=sc.rtol, atol=sc.atol,
                    max_step=sc.dt, t_eval=np.arange(0.0, sc.t_end + 1e-9, sc.record_dt))
    return time.perf_counter() - t, ours, sol.nfev


def main() -> None:
    quick = "--quick" in sys.argv
    print(f"reference: N = 2 dynamics {dynamics_us():.2f} us per evaluation")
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
    print(f"reference: N = 2 dynamics {dynamics_us():.2f} us per evaluation")
    scipy_s, ours_s, nfev = python_driven_baseline()
    print(f"free motion, N = 2, 20 s: scipy solve_ivp driving the compiled dynamics from Python {scipy_s * 1e3:.0f} ms "
          f"({nfev} evaluations), srfm {ours_s * 1e3:.1f} ms: {scipy_s / ours_s:.0f}x")


if __name__ == "__main__":
    main()
