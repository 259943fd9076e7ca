"""Dispersions of the plant: ``[uncertainty.plant]`` of a study file (docs/robustness.md).

Each key is a numeric robot or impact setting with a distribution; ``samples`` draws of all of
them together come from one seeded design on the unit hypercube (``random``, ``lhs``: a Latin
hypercube, or ``sobol``: a Saltelli design for Sobol indices), mapped through each
distribution's inverse CDF. The plant takes the drawn values; the controllers keep the study's
values, except for the keys listed in ``known`` (their draws go to both).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

SAMPLINGS = ("random", "lhs", "sobol")
DISTRIBUTIONS = {  # dist -> (required keys, optional keys)
    "uniform": (("low", "high"), ()),
    "normal": (("mean", "std"), ("low", "high")),
    "loguniform": (("low", "high"), ()),
}
# the impact settings a draw may take (the object's velocity per component)
IMPACT_KEYS = ("t", "mass", "inertia", "angular_velocity", "velocity[0]", "velocity[1]")
MAX_SAMPLES = 1_000_000
_EDGE = 1e-12  # unit samples are kept inside (EDGE, 1 - EDGE): an unbounded normal draws finite values


@dataclass(frozen=True)
class Dispersion:
    """One key's distribution."""

    key: str  # dotted: robot.X or impact.X
    dist: str
    a: float  # uniform, loguniform: low; normal: mean
    b: float  # uniform, loguniform: high; normal: std
    low: float = -math.inf  # a normal's truncation
    high: float = math.inf

    def ppf(self, u: np.ndarray) -> np.ndarray:
        """The values at the unit samples ``u`` (the inverse CDF; a value that overflows is inf,
        which the plant's check then refuses)."""
        with np.errstate(all="ignore"):
            return self._ppf(u)

    def _ppf(self, u: np.ndarray) -> np.ndarray:
        from scipy import stats

        if self.dist == "uniform":
            return self.a + (self.b - self.a) * u
        if self.dist == "loguniform":
            return np.exp(math.log(self.a) + (math.log(self.b) - math.log(self.a)) * u)
        if math.isinf(self.low) and math.isinf(self.high):
            return stats.norm.ppf(u, loc=self.a, scale=self.b)
        lo, hi = (self.low - self.a) / self.b, (self.high - self.a) / self.b
        return stats.truncnorm.ppf(u, lo, hi, loc=self.a, scale=self.b)

    def describe(self) -> str:
        if self.dist == "normal":
            cut = "" if math.isinf(self.low) and math.isinf(self.high) else f" in [{self.low:g}, {self.high:g}]"
            return f"normal(mean {self.a:g}, std {self.b:g}){cut}"
        return f"{self.dist}({self.a:g}, {self.b:g})"


@dataclass(frozen=True)
class Plan:
    """The draws of a study: ``values[i, j]`` is draw i of ``keys[j]``."""

    dispersions: tuple[Dispersion, ...]
    sampling: str
    samples: int  # as the study file gives it (for sobol: the base samples N)
    seed: int
    known: frozenset[str]
    values: np.ndarray

    @property
    def keys(self) -> tuple[str, ...]:
        return tuple(d.key for d in self.dispersions)

    @property
    def draws(self) -> int:
        return len(self.values)


def unit_design(sampling: str, samples: int, dims: int, seed: int) -> np.ndarray:
    """The design on the unit hypercube: (samples, dims) for random and lhs; for sobol the
    Saltelli design of SALib without second-order terms, (samples * (dims + 2), dims)."""
    if sampling == "random":
        u = np.random.default_rng(seed).random((samples, dims))
    elif sampling == "lhs":
        from scipy.stats import qmc

        u = qmc.LatinHypercube(d=dims, rng=np.random.default_rng(seed)).random(samples)
    elif sampling == "sobol":
        from SALib.sample import sobol

        problem = {"num_vars": dims, "names": [f"x{i}" for i in range(dims)], "bounds": [[0.0, 1.0]] * dims}
        u = sobol.sample(problem, samples, calc_second_order=False, scramble=True, seed=seed)
    else:  # pragma: no cover - the study file's sampling is checked first
        raise ValueError(sampling)
    return np.clip(u, _EDGE, 1.0 - _EDGE)


def draw(dispersions: tuple[Dispersion, ...], sampling: str, samples: int, seed: int) -> np.ndarray:
    """Every draw's values, (draws, keys)."""
    u = unit_design(sampling, samples, len(dispersions), seed)
    return np.column_stack([d.ppf(u[:, j]) for j, d in enumerate(dispersions)]) if dispersions else u


def parse(table: dict, error, robot_keys: dict[str, str]) -> Plan | None:
    """``[uncertainty]``'s sampling keys and ``[uncertainty.plant]`` as a :class:`Plan` (None
    without a plant table). ``error(key, message)`` builds the study's error; ``robot_keys`` are
    the robot section's keys and their kinds."""
    plant = table.get("plant")
    extra = [k for k in ("samples", "sampling", "seed", "known") if k in table]
    if plant is None:
        if extra:
            raise error(f"uncertainty.{extra[0]}", "needs an [uncertainty.plant] table of dispersions to draw")
        return None
    if not isinstance(plant, dict) or not plant:
        raise error("uncertainty.plant", "expected a table of dotted keys, each { dist = ..., ... }")

    def integer(key, value, lo):
        if isinstance(value, bool) or not isinstance(value, int) or value < lo:
            raise error(key, f"expected an integer >= {lo}, got {value!r}")
        return value

    sampling = table.get("sampling", "lhs")
    if sampling not in SAMPLINGS:
        raise error("uncertainty.sampling", f"expected one of {', '.join(SAMPLINGS)}, got {sampling!r}")
    if "samples" not in table:
        raise error("uncertainty.samples", "missing (how many draws of [uncertainty.plant])")
    samples = integer("uncertainty.samples", table["samples"], 1)
    if samples > MAX_SAMPLES:
        raise error("uncertainty.samples", f"expected at most {MAX_SAMPLES:,}, got {samples:,}")
    if sampling == "sobol" and samples & (samples - 1):
        raise error("uncertainty.samples", f"expected a power of 2 for sampling = \"sobol\" (the Sobol sequence's "
                                           f"balance), got {samples}")
    seed = integer("uncertainty.seed", table.get("seed", 0), 0)
    dispersions = []
    for key, spec in plant.items():
        where = f'uncertainty.plant."{key}"'
        section, _, name = key.partition(".")
        if section == "robot" and robot_keys.get(name) == "number":
            pass
        elif section == "impact" and name in IMPACT_KEYS:
            pass
        else:
            raise error(where, "expected a numeric robot key robot.X (not modes) or one of impact."
                               + ", impact.".join(IMPACT_KEYS))
        dispersions.append(_dispersion(where, key, spec, error))
    if sampling == "sobol" and len(dispersions) < 2:
        raise error("uncertainty.sampling", "expected at least two [uncertainty.plant] keys for \"sobol\" (with one, "
                                            "S1 = ST = 1 and the Saltelli design repeats its runs): use \"lhs\"")
    known = table.get("known", [])
    if not isinstance(known, list) or not all(isinstance(k, str) for k in known):
        raise error("uncertainty.known", f"expected a list of [uncertainty.plant] keys, got {known!r}")
    for k in known:
        if k not in plant:
            raise error("uncertainty.known", f"{k!r} is not a key of [uncertainty.plant] ({', '.join(plant)})")
        if not (k.startswith("robot.") or k in ("impact.mass", "impact.inertia")):
            raise error("uncertainty.known", f"{k!r}: the controllers never model it (only robot keys, impact.mass "
                                             "and impact.inertia can be known)")
    dispersions = tuple(dispersions)
    values = draw(dispersions, sampling, samples, seed)
    return Plan(dispersions, sampling, samples, seed, frozenset(known), values)


def _dispersion(where: str, key: str, spec, error) -> Dispersion:
    if not isinstance(spec, dict) or "dist" not in spec:
        raise error(where, "expected a table { dist = \"uniform\" | \"normal\" | \"loguniform\", ... }")
    dist = spec["dist"]
    if dist not in DISTRIBUTIONS:
        raise error(f"{where}.dist", f"expected one of {', '.join(DISTRIBUTIONS)}, got {dist!r}")
    required, optional = DISTRIBUTIONS[dist]
    for k in spec:
        if k != "dist" and k not in required + optional:
            raise error(f"{where}.{k}", f"unknown key of a {dist} distribution (expected {', '.join(required + optional)})")
    vals = {}
    for k in required + optional:
        if k not in spec:
            if k in required:
                raise error(f"{where}.{k}", f"missing (a {dist} distribution needs {', '.join(required)})")
            continue
        v = spec[k]
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise error(f"{where}.{k}", f"expected a finite number, got {v!r}")
        vals[k] = float(v)
    if dist == "normal":
        if not vals["std"] > 0:
            raise error(f"{where}.std", f"expected a positive number, got {vals['std']:g}")
        low, high = vals.get("low", -math.inf), vals.get("high", math.inf)
        if not low < high:
            raise error(where, f"expected low < high, got low = {low:g}, high = {high:g}")
        if not (low - vals["mean"]) / vals["std"] < 8 or not (high - vals["mean"]) / vals["std"] > -8:
            raise error(where, "the truncation leaves no probability: [low, high] lies more than 8 std from the mean")
        return Dispersion(key, dist, vals["mean"], vals["std"], low, high)
    if not vals["low"] < vals["high"]:
        raise error(where, f"expected low < high, got low = {vals['low']:g}, high = {vals['high']:g}")
    if dist == "loguniform" and not vals["low"] > 0:
        raise error(f"{where}.low", f"expected a positive number (log-uniform), got {vals['low']:g}")
    return Dispersion(key, dist, vals["low"], vals["high"])
