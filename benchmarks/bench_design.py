"""The cost of a run outside its integration, and of the fast part's design in it.

    python benchmarks/bench_design.py [--runs 400] [--reps 300] [--only design,per-run]

- design: the reference-shift design at the campaign's capture poses (a fresh robot and pose per
  run, so never cached): the whole compiled design (`riccati.design_gain`) and scipy's
  `solve_continuous_are` on the same matrices (what versions before 0.6.0 called, with numpy's
  PBH test besides), with the largest relative gain difference and the Riccati residuals;
- per run: the campaign's short runs (2 s, capture at 0.5 s, both composites; seeded deltas) in
  this process on one thread, as `srfm run` computes and stores them, after 20 runs that load the
  compiled code: the wall time per run, the part in the integrator's compiled segments (explicit
  and Radau), and the rest: the run's set-up, design, capture, audit, metrics and summary row (and
  every Python step between), and the store's part (the run's share of a batch: its row group,
  its summary row in the batch's table, the files).

One BLAS thread throughout, as under `srfm run`.
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

sys.path.insert(0, str(Path(__file__).resolve().parent))
from campaign import best, campaign_study  # noqa: E402


def design(reps: int) -> None:
    from scipy.linalg import solve_continuous_are

    from srfm_cli.controllers import make_controller, riccati
    from srfm_cli.controllers.composite import _unit_energy
    from srfm_cli.model.robot import Model
    from srfm_cli.params import RobotParams

    c = make_controller("nmpc_lqr")
    tol = (c.ref_base, math.radians(c.ref_attitude_deg), c.ref_end_effector, c.ref_accel)
    worst_dk, worst_res, worst_scipy = 0.0, 0.0, 0.0
    times_c, times_s = [], []
    for delta in (-0.2, 0.0, 0.2):
        model = Model(RobotParams().scaled(delta))
        for pose in ((0.6, 1.2), (0.3, 2.0), (1.0, 0.5), (-0.5, 1.5)):
            q = np.zeros(model.n)
            q[3:5] = pose
            energy = _unit_energy(model, c.ref_deflection)

            def compiled(q=q, model=model, energy=energy):
                return riccati.design_gain(model.p, q, energy, *tol, True)

            status, K, A, B, Q, R, _ = compiled()
            P0 = solve_continuous_are(A, B, Q, R)
            K0 = np.linalg.solve(R, B.T @ P0)
            _, P, _, _ = riccati.care(A, B, Q, R)
            res = [np.linalg.norm(A.T @ X + X @ A - X @ B @ np.linalg.solve(R, B.T @ X) + Q) / np.linalg.norm(Q)
                   for X in (P, P0)]
            worst_dk = max(worst_dk, float(np.max(np.abs(K - K0)) / np.max(np.abs(K0))))
            worst_res, worst_scipy = max(worst_res, res[0]), max(worst_scipy, res[1])
            solve = lambda A=A, B=B, Q=Q, R=R: solve_continuous_are(A, B, Q, R)  # noqa: E731
            solve()
            times_c.append(best(compiled, reps))
            times_s.append(best(solve, reps))
    print(f"design of 18 states at 12 poses and deltas: compiled (model, weights, gain, checks) "
          f"{min(times_c) * 1e3:.2f}-{max(times_c) * 1e3:.2f} ms; scipy's solve_continuous_are alone "
          f"{min(times_s) * 1e3:.2f}-{max(times_s) * 1e3:.2f} ms (best of {reps} each)")
    print(f"  gains: largest relative difference from scipy's {worst_dk:.1e}; Riccati residual / |Q|: compiled "
          f"{worst_res:.1e}, scipy {worst_scipy:.1e} (largest)")


def per_run(runs: int) -> None:
    import srfm_cli.integrator as ig
    import srfm_cli.simulate as sim
    from srfm_cli.runner import _compute
    from srfm_cli.store import StudyStore
    from srfm_cli.study import load_study

    inside = [0.0]

    def timed(segment):
        def run(*args):
            t = time.perf_counter()
            out = segment(*args)
            inside[0] += time.perf_counter() - t
            return out
        return run

    segments = (ig.rk_segment, sim.radau_segment)  # (the explicit one through ig, Radau imported by name)
    ig.rk_segment, sim.radau_segment = (timed(s) for s in segments)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "campaign.toml"
        path.write_text(campaign_study("campaign", runs + 20))
        study = load_study(path)
        store = StudyStore(Path(tmp) / "results" / study.name)
        store.prepare(study.text, study.resolved_bytes())
        try:
            with store.batches() as writer:
                for run in study.runs[:20]:
                    _compute(study.name, run)
                inside[0] = computing = 0.0
                t = time.perf_counter()
                for run in study.runs[20:]:
                    c = time.perf_counter()
                    run_id, _, row, columns, block = _compute(study.name, run)  # simulate() and the summary row
                    computing += time.perf_counter() - c
                    writer.add(run_id, row, columns, block)  # its share of a batch (written every 100 runs)
            wall = time.perf_counter() - t  # (the last batch written)
        finally:
            ig.rk_segment, sim.radau_segment = segments
    n = len(study.runs) - 20
    print(f"per run, {n} short runs on one thread: {wall / n * 1e3:.1f} ms, of which the integration "
          f"{inside[0] / n * 1e3:.2f} ms and outside it {(wall - inside[0]) / n * 1e3:.2f} ms: the run's set-up, "
          f"design, audit, metrics and summary row {(computing - inside[0]) / n * 1e3:.2f} ms, the store's part "
          f"{(wall - computing) / n * 1e3:.2f} ms")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=400)
    ap.add_argument("--reps", type=int, default=300)
    ap.add_argument("--only", default="design,per-run", help="what to time: design, per-run or both")
    args = ap.parse_args()
    from srfm_cli import lapack

    lapack.load()  # scipy's OpenBLAS too, before the limit, as `srfm run` does (else every design sets it)
    with threadpool_limits(limits=1, user_api="blas"):
        if "design" in args.only.split(","):
            design(args.reps)
        if "per-run" in args.only.split(","):
            per_run(args.runs)


if __name__ == "__main__":
    main()
