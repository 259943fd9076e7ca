"""What the benchmarks share: the campaign's short-run study (seeded draws of delta of a 2 s run
with the capture at 0.5 s, recorded every 50 ms (41 samples), both default composites) and the
best-of-N timer."""

import math
import time

CAMPAIGN = """
[study]
name = "{name}"
[scenario]
t_end = 2.0
record_dt = 0.05
[impact]
t = 0.5
[uncertainty]
delta = {{ samples = {samples}, low = -0.2, high = 0.2, seed = 1 }}
[controllers.nmpc_lqr]
kind = "nmpc_lqr"
[controllers.smc_lqr]
kind = "smc_lqr"
"""


def campaign_study(name: str, runs: int) -> str:
    """The study file of ``runs`` runs (two controllers, ``runs // 2`` draws)."""
    return CAMPAIGN.format(name=name, samples=runs // 2)


def best(f, reps: int) -> float:
    """The best wall time [s] of ``reps`` calls of ``f``."""
    out = math.inf
    for _ in range(reps):
        t = time.perf_counter()
        f()
        out = min(out, time.perf_counter() - t)
    return out
