"""``srfm worst``: the draw of the plant's uncertain parameters that maximises a metric, searched
by differential evolution over the box of ``[uncertainty.plant]`` (docs/robustness.md).

Each generation's population is one batch of runs for the study engine: the runs are stored in
the study's folder like any other (flagged ``in_study = false``, since they are not of the study
file's grid, and ``search`` naming the search), so that a search run again with the same seed
computes nothing, and the worst run can be re-run and drawn by ``srfm simulate --run``.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import StudyError
from .study import ResolvedRun, Study, config_from_resolved, run_id_of, run_problems

SIGMAS = 3.0  # an unbounded normal's side of the box: mean +- 3 std
BIG = 1e150  # +-inf values go to scipy as +-BIG: it takes an infinite energy for one not yet evaluated


def search_box(study: Study) -> list[tuple[float, float]]:
    """Each drawn key's interval: a uniform's or log-uniform's [low, high], a normal's truncation,
    an unbounded side at mean +- 3 std."""
    box = []
    for d in study.plan.dispersions:
        if d.dist == "normal":
            box.append((d.low if math.isfinite(d.low) else d.a - SIGMAS * d.b,
                        d.high if math.isfinite(d.high) else d.a + SIGMAS * d.b))
        else:
            box.append((d.a, d.b))
    return box


def maximise(evaluate: Callable[[np.ndarray], np.ndarray], box: list[tuple[float, float]], generations: int,
             popsize: int, seed: int, callback: Callable[[int, np.ndarray, float], None] | None = None):
    """Differential evolution (scipy, seeded, every generation evaluated at once: ``evaluate``
    takes (S, D) points and returns S values, inf for the worst there is, -inf for none) for
    the largest value over ``box``; returns
    (best point, its value, generations run). No polishing: a run's metric is not smooth enough for
    a gradient step, and every generation costs the same (no tolerance stop; it stops early only
    when every member has the same value, e.g. every one a failed run)."""
    from scipy.optimize import differential_evolution

    generation = [0]

    def objective(x: np.ndarray) -> np.ndarray:  # (D, S) -> (S,)
        return -np.clip(np.asarray(evaluate(x.T), dtype=float), -BIG, BIG)

    def value(energy: float) -> float:
        return -math.copysign(math.inf, energy) if abs(energy) >= BIG else -float(energy)

    def report(intermediate_result) -> None:
        generation[0] += 1
        if callback is not None:
            callback(generation[0], intermediate_result.x, value(intermediate_result.fun))

    result = differential_evolution(objective, box, maxiter=generations, popsize=popsize, rng=seed, vectorized=True,
                                    updating="deferred", polish=False, tol=0.0, atol=0.0, init="latinhypercube",
                                    callback=report)
    return result.x, value(result.fun), generation[0]


@dataclass
class Worst:
    controller: str
    metric: str
    value: float  # inf: the worst run did not finish ok
    run: ResolvedRun
    status: str
    evaluations: int
    refused: int  # candidates whose set-up cannot run (no run, never the worst)
    stored: int  # distinct runs (candidates repeat, e.g. on the box's edge)
    generations: int  # run (fewer than asked when every member came out the same)


class Search:
    """The candidates of one controller's search as runs of the study."""

    def __init__(self, study: Study, controller: str, metric: str, seed: int):
        templates = [r for r in study.runs if r.controller == controller and r.sample == 0]
        if not templates:
            raise StudyError(f"{study.path}: --controller: no controller {controller!r} in the study "
                             f"({', '.join(dict.fromkeys(r.controller for r in study.runs))})")
        if len(templates) > 1:
            raise StudyError(f"{study.path}: srfm worst searches one set-up, and controller {controller!r} has "
                             f"{len(templates)} (sweep cells x delta values): write the one to search as a study "
                             "of its own")
        self.template = templates[0]
        self.plan = study.plan
        self.tag = f"worst {metric} seed {seed}"
        self.refused = 0

    def run_of(self, x: np.ndarray) -> ResolvedRun | None:
        """The run of the candidate ``x`` (the drawn keys' values), or None if it cannot run."""
        t = self.template
        resolved = copy.deepcopy(t.resolved)
        draws = {k: float(v) for k, v in zip(self.plan.keys, x, strict=True)}
        plant = dict(draws)  # (every draw is the plant's; a known one the controllers' too)
        for key, value in draws.items():
            if key not in self.plan.known:
                continue
            section, _, name = key.partition(".")
            if name == "alpha_deg":
                resolved["robot"]["alpha"] = math.radians(value)
            else:
                resolved[section][name] = value
        resolved["plant"] = plant
        config = config_from_resolved(resolved)
        if run_problems(config):
            self.refused += 1
            return None
        return dataclasses.replace(t, run_id=run_id_of(resolved), config=config, resolved=resolved,
                                   config_json=json.dumps(resolved, sort_keys=True), draws=draws, sample=-1,
                                   search=self.tag)


def search_worst(study: Study, root: Path, metric: str, controller: str, generations: int, popsize: int, seed: int,
                 jobs: int | None = None, backend: str = "threads", scheduler: str | None = None,
                 progress: Callable[[str], None] | None = None) -> Worst:
    """Search ``controller``'s worst draw of ``metric``; every candidate is stored in the study."""
    from .runner import run_study
    from .store import StudyStore

    search = Search(study, controller, metric, seed)
    grid = study.resolved_bytes()
    store = StudyStore(root / study.name)
    runs_of: dict[str, ResolvedRun] = {}
    outcome: dict[str, tuple[str, float]] = {}

    evaluations = [0]

    def evaluate(points: np.ndarray) -> np.ndarray:
        evaluations[0] += len(points)
        candidates = [search.run_of(x) for x in points]
        batch = list({r.run_id: r for r in candidates if r is not None}.values())
        if batch:
            run_study(dataclasses.replace(study, runs=tuple(batch)), root, jobs=jobs, backend=backend,
                      scheduler=scheduler, progress=False, grid=grid)
            table = store.index_table(("run_id", "status", metric)).to_pydict()
            wanted = {r.run_id for r in batch}
            for rid, status, value in zip(table["run_id"], table["status"], table.get(metric, [None] * len(
                    table["run_id"])), strict=True):
                if rid in wanted:  # a run that did not finish ok is the worst there is
                    ok = status == "ok" and value is not None and math.isfinite(value)
                    outcome[rid] = (status, value if ok else math.inf if status != "ok" else -math.inf)
            runs_of.update({r.run_id: r for r in batch})
        # a candidate that cannot run is never the worst
        return np.array([-math.inf if r is None else outcome[r.run_id][1] for r in candidates])

    def show(generation, x, value):
        if progress is not None:
            progress(f"generation {generation}/{generations}: worst {metric} so far {value:.6g}")

    x, value, ran = maximise(evaluate, search_box(study), generations, popsize, seed, show)
    best = search.run_of(x)
    return Worst(controller, metric, value, best, outcome[best.run_id][0], evaluations[0], search.refused,
                 len(runs_of), ran)
