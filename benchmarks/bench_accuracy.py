"""Integrator accuracy: every summary metric at the default tolerances against a tight reference.

    python benchmarks/bench_accuracy.py [--modes 1,2,3]

For each case (the paper scenario, 20 s, impact at 5 s) the run at the default settings
(method auto, rtol 1e-6, atol 1e-8, dt 0.02 s) is compared with a reference at rtol 1e-11,
atol 1e-13, dt 0.005 s (Radau cases: rtol 1e-10, atol 1e-12): the largest relative difference
over the ``_max`` metrics, over all other metrics (RMS, median, final, tail), the metric where
it occurs, the energy audit of the default run, and the evaluations of both.
"""

from __future__ import annotations

import argparse

from srfm_cli.controllers import make_controller
from srfm_cli.params import RobotParams, ScenarioParams
from srfm_cli.simulate import RunConfig, simulate

CASES = [
    ("none", {}, "auto", 0.0),
    ("nmpc_lqr", {"lqr": False}, "auto", 0.0),
    ("smc_lqr", {"lqr": False}, "auto", 0.0),
    ("nmpc_lqr", {}, "auto", 0.0),
    ("smc_lqr", {}, "auto", 0.0),
    ("nmpc_lqr", {}, "auto", 0.2),
    ("smc_lqr", {"slow_model": "rigid", "fast": "paper"}, "radau", 0.0),
    ("nmpc_lqr", {"slow_model": "rigid", "fast": "paper"}, "radau", 0.0),
]


def compare(a: dict, b: dict) -> tuple[float, str, float, str]:
    """(worst relative difference of the _max metrics, where; of the others, where); metrics
    below 1e-12 of their scale are compared absolutely."""
    worst = {"max": (0.0, ""), "other": (0.0, "")}
    for k, ref in b.items():
        if k.startswith(("audit_", "jump_")) or k not in a or not isinstance(ref, float):
            continue
        d = abs(a[k] - ref) / max(abs(ref), 1e-12)
        group = "max" if k.endswith("_max") and not k.endswith("_tail_max") else "other"
        if d > worst[group][0]:
            worst[group] = (d, k)
    return (*worst["max"], *worst["other"])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--modes", default="2")
    args = ap.parse_args()
    print(f"{'case':<44} {'N':>2} {'max metrics':>12} {'where':<16} {'others':>10} {'where':<18} "
          f"{'audit':>8} {'evaluations':>18}")
    for modes in (int(m) for m in args.modes.split(",")):
        for kind, params, method, delta in CASES:
            robot = RobotParams(modes=modes)
            ctrl = make_controller(kind, **params)
            default = simulate(RunConfig(robot=robot, controller=ctrl, delta=delta,
                                         scenario=ScenarioParams(method=method)))
            tight = (dict(rtol=1e-10, atol=1e-12) if method == "radau" else dict(rtol=1e-11, atol=1e-13))
            ref = simulate(RunConfig(robot=robot, controller=ctrl, delta=delta,
                                     scenario=ScenarioParams(method=method, dt=0.005, **tight)))
            label = f"{kind} {params or ''} {method} delta={delta:g}".replace("'", "")
            if default.status != "ok" or ref.status != "ok":
                print(f"{label:<44} {modes:>2} {default.status} / {ref.status}")
                continue
            dm, wm, do, wo = compare(default.metrics, ref.metrics)
            print(f"{label:<44} {modes:>2} {dm:>12.1e} {wm:<16} {do:>10.1e} {wo:<18} "
                  f"{default.metrics['audit_energy']:>8.0e} {default.stats['rhs_evaluations']:>8} / "
                  f"{ref.stats['rhs_evaluations']:<8}", flush=True)


if __name__ == "__main__":
    main()
