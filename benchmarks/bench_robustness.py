"""What the robustness tools cost: loading a study of plant draws, the report's sensitivity
indices, and a run with measurement noise against one without.

    python benchmarks/bench_robustness.py [--runs 100000] [--reps 3]

- load: `load_study` of a study of ``--runs`` runs (Latin-hypercube draws of two plant keys, two
  controllers), against the same number of runs as random draws of delta, best of ``--reps``;
- indices: the report's sensitivity table on stored synthetic runs (no simulation): a Saltelli
  design of 1,024 base samples of three keys (Ishigami's function, 5,120 runs) and 256
  Latin-hypercube draws of eleven keys for three controllers (a linear function, 768 runs);
- noise: one 20 s run of each default composite in the paper's scenario, without noise and with
  1e-4 on q (50 Hz), best of ``--reps`` in one process, with their step counts.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path
from types import SimpleNamespace

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from campaign import best  # noqa: E402

DRAWS = """
[study]
name = "{name}"
[scenario]
t_end = 2.0
[impact]
t = 1.0
[uncertainty]
{uncertainty}
[controllers.nmpc_lqr]
kind = "nmpc_lqr"
[controllers.smc_lqr]
kind = "smc_lqr"
"""
PLANT = """samples = {n}
sampling = "lhs"
seed = 1
[uncertainty.plant]
"robot.mb" = {{ dist = "uniform", low = 8.0, high = 12.0 }}
"impact.mass" = {{ dist = "uniform", low = 1.0, high = 5.0 }}"""
DELTA = "delta = {{ samples = {n}, low = -0.2, high = 0.2, seed = 1 }}"

ELEVEN = "\n".join(f'"robot.{k}" = {{ dist = "uniform", low = {0.8 * v}, high = {1.2 * v} }}' for k, v in (
    ("mb", 10.0), ("mL1", 2.0), ("mL2", 2.0), ("mH", 1.0), ("mE", 0.1), ("Ib", 10.0), ("IH", 1.0), ("IE", 0.1),
    ("EI1", 50.0), ("EI2", 50.0))) + '\n"impact.mass" = { dist = "uniform", low = 1.0, high = 5.0 }'


def load(tmp: Path, runs: int, reps: int) -> None:
    from srfm_cli.study import load_study

    for label, unc in (("plant draws", PLANT), ("delta draws", DELTA)):
        path = tmp / f"{label.split()[0]}.toml"
        path.write_text(DRAWS.format(name="load", uncertainty=unc.format(n=runs // 2)))
        t = best(lambda p=path: load_study(p), reps)
        print(f"load_study, {runs:,} runs of {label}: {t:.2f} s ({t / runs * 1e6:.0f} us a run)")


def stored(tmp: Path, name: str, text: str, metric) -> tuple:
    """A study's runs stored with ``metric(draws)`` as every output (no simulation), as the
    report loads them; (runs, settings)."""
    from srfm_cli.report.grouping import _load_runs, study_settings
    from srfm_cli.report.sensitivity import OUTPUTS
    from srfm_cli.runner import summary_row
    from srfm_cli.store import StudyStore
    from srfm_cli.study import load_study

    path = tmp / f"{name}.toml"
    path.write_text(text)
    study = load_study(path)
    store = StudyStore(tmp / "results" / name)
    with store.lock():
        store.prepare(study.text, study.resolved_bytes())
        with store.batches() as writer:
            for run in study.runs:
                x = np.array([[run.draws[k] for k in study.plan.keys]])
                value = float(metric(x)[0])
                result = SimpleNamespace(status="ok", reason="", stats={}, warning="", traceback="",
                                         metrics={c: value for c, _ in OUTPUTS})
                writer.add(run.run_id, summary_row(study.name, run, result))
        store.rebuild_index()
    runs, _, _ = _load_runs(store)
    return runs, study_settings(store)


def indices(tmp: Path, reps: int) -> None:
    from srfm_cli.report.sensitivity import sensitivity_table

    def ishigami(x):
        z = -np.pi + 2.0 * np.pi * (x - np.array([8.0, 40.0, 1.0])) / np.array([4.0, 20.0, 4.0])
        return np.sin(z[:, 0]) + 7.0 * np.sin(z[:, 1]) ** 2 + 0.1 * z[:, 2] ** 4 * np.sin(z[:, 0])

    sobol = ('[study]\nname = "sobol"\n[uncertainty]\nsamples = 1024\nsampling = "sobol"\nseed = 7\n'
             '[uncertainty.plant]\n"robot.mb" = { dist = "uniform", low = 8.0, high = 12.0 }\n'
             '"robot.EI1" = { dist = "uniform", low = 40.0, high = 60.0 }\n'
             '"impact.mass" = { dist = "uniform", low = 1.0, high = 5.0 }\n[controllers.pd]\nkind = "pd"\n')
    runs, settings = stored(tmp, "sobol", sobol, ishigami)
    t = best(lambda: sensitivity_table(runs, settings.sampling, base=settings.samples), reps)
    print(f"sensitivity, Sobol, {len(runs):,} runs of 3 keys, 8 outputs: {t:.2f} s")
    lhs = ('[study]\nname = "lhs"\n[uncertainty]\nsamples = 256\nsampling = "lhs"\nseed = 1\n[uncertainty.plant]\n'
           + ELEVEN + '\n[controllers.a]\nkind = "pd"\n[controllers.b]\nkind = "smc_lqr"\n[controllers.c]\n'
           'kind = "nmpc_lqr"\n')
    runs, settings = stored(tmp, "lhs", lhs, lambda x: x @ np.linspace(1.0, 2.0, x.shape[1]))
    t = best(lambda: sensitivity_table(runs, settings.sampling), reps)
    print(f"sensitivity, RBD-FAST and rank correlation, {len(runs):,} runs of 11 keys, 3 controllers, 8 outputs: "
          f"{t:.2f} s")


def noise(reps: int) -> None:
    from srfm_cli.controllers import make_controller
    from srfm_cli.params import ImpactParams, ScenarioParams
    from srfm_cli.simulate import RunConfig, simulate

    simulate(RunConfig())  # the compiled code loaded
    impact = ImpactParams(t=5.0, duration=0.3, mass=2.5)
    for kind in ("nmpc_lqr", "smc_lqr"):
        for nq in (0.0, 1e-4):
            config = RunConfig(controller=make_controller(kind), impact=impact,
                               scenario=ScenarioParams(noise_q=nq, noise_seed=1))
            t = best(lambda c=config: simulate(c), reps)
            r = simulate(config)
            print(f"{kind}, noise on q {nq:g}: {t * 1e3:.0f} ms, {r.stats['steps']} steps ({r.status})")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--runs", type=int, default=100_000)
    parser.add_argument("--reps", type=int, default=3)
    args = parser.parse_args()
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    with tempfile.TemporaryDirectory() as tmp:
        load(Path(tmp), args.runs, args.reps)
        indices(Path(tmp), args.reps)
    noise(args.reps)


if __name__ == "__main__":
    main()
