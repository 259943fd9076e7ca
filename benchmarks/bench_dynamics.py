"""Microseconds per evaluation of H, c and the Cholesky solve for q'' (the hot path).

    python benchmarks/bench_dynamics.py

Prints, for N = 1, 2, 3 modes per link: the time per evaluation inside a compiled loop with
the work arrays allocated once (what the integrator pays), with fresh arrays per call, and per
call from Python (what the Python API pays).
"""

from __future__ import annotations

import time

import numpy as np
from numba import njit

from srfm_cli.model import kernel as k
from srfm_cli.model.robot import Model
from srfm_cli.params import RobotParams


@njit(cache=True)
def _loop(p, q, qd, reps):
    n = q.shape[0]
    tau = np.zeros(n)
    out = np.empty(n)
    acc = 0.0
    for _ in range(reps):
        qd[0] += 1e-15
        k.accel(p, q, qd, tau, out)
        acc += out[0]
    return acc


@njit(cache=True)
def _loop_ws(p, q, qd, reps):
    n = q.shape[0]
    tau = np.zeros(n)
    out = np.empty(n)
    w = k.workspace((n - 5) // 2)
    acc = 0.0
    for _ in range(reps):
        qd[0] += 1e-15
        k.accel_ws(p, q, qd, tau, out, w)
        acc += out[0]
    return acc


def main() -> None:
    t0 = time.perf_counter()
    print(f"{'N':>2} {'integrator path [us]':>21} {'fresh arrays [us]':>18} {'from Python [us]':>17}")
    for modes in (1, 2, 3):
        model = Model(RobotParams(modes=modes))
        rng = np.random.default_rng(0)
        n = model.n
        q = rng.uniform(-0.3, 0.3, n)
        qd = rng.uniform(-0.3, 0.3, n)
        reps = 200_000
        bests = []
        for fn in (_loop_ws, _loop):
            fn(model.p, q, qd, 10)
            best = np.inf
            for _ in range(3):
                t = time.perf_counter()
                fn(model.p, q, qd, reps)
                best = min(best, (time.perf_counter() - t) / reps * 1e6)
            bests.append(best)
        tau = np.zeros(n)
        out = np.empty(n)
        reps_py = 50_000
        t = time.perf_counter()
        for _ in range(reps_py):
            k.accel(model.p, q, qd, tau, out)
        py = (time.perf_counter() - t) / reps_py * 1e6
        print(f"{modes:>2} {bests[0]:>21.2f} {bests[1]:>18.2f} {py:>17.2f}")
    print(f"(total wall time incl. loading compiled code: {time.perf_counter() - t0:.1f} s)")


if __name__ == "__main__":
    main()
