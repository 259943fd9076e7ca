"""Microseconds per evaluation of H, c and the Cholesky solve for q'' (the hot path).

    python benchmarks/bench_dynamics.py

Prints, for N = 1, 2, 3 modes per link: the time per accel() call inside a compiled
loop (what the integrator pays) and per call from Python (what the Python API pays).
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


def main() -> None:
    t0 = time.perf_counter()
    print(f"{'N':>2} {'compiled loop [us]':>19} {'from Python [us]':>17}")
    for modes in (1, 2, 3):
        model = Model(RobotParams(modes=modes))
        rng = np.random.default_rng(0)
        n = model.n
        q = rng.uniform(-0.3, 0.3, n)
        qd = rng.uniform(-0.3, 0.3, n)
        _loop(model.p, q, qd, 10)
        reps = 200_000
        best = np.inf
        for _ in range(3):
            t = time.perf_counter()
            _loop(model.p, q, qd, reps)
            best = min(best, (time.perf_counter() - t) / reps * 1e6)
        tau = np.zeros(n)
        out = np.empty(n)
        reps_py = 50_000
        t = time.perf_counter()
        for _ in range(reps_py):
            k.accel(model.p, q, qd, tau, out)
        py = (time.perf_counter() - t) / reps_py * 1e6
        print(f"{modes:>2} {best:>19.2f} {py:>17.2f}")
    print(f"(total wall time incl. loading compiled code: {time.perf_counter() - t0:.1f} s)")


if __name__ == "__main__":
    main()
