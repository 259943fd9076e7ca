"""Study files: TOML schema, validation and expansion into resolved runs with stable ids (docs/study-file.md).

A study is validated completely before any run starts; every problem raises
:class:`~srfm_cli.errors.StudyError` with one line naming the file, the dotted key, what was
expected and what was found, e.g.
``studies/x.toml: impact.mass: expected a positive number [kg], got -2.5``.

Runs = for each controller table: delta values x the product of the ``[sweep]`` lists that
apply to it (every key outside ``controllers``, plus ``controllers.<its name>.<param>``).
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import itertools
import json
import math
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from . import __version__
from .controllers import REGISTRY, make_controller
from .controllers.plugins import controller_class, is_plugin, load_class, smoke_check
from .errors import ParameterError, StudyError
from .params import _INERTIA_FIELDS as INERTIA_FIELDS
from .params import _MASS_FIELDS as MASS_FIELDS
from .params import _RANGE_OF as RANGE_OF
from .params import RANGES, ImpactParams, RobotParams, ScenarioParams
from .simulate import RunConfig, impact_problems, static_problems
from .uncertainty import Plan
from .uncertainty import parse as parse_plan

NAME_RE = re.compile(r"^[A-Za-z0-9_-]+$")
MAX_VALUES = 1_000_000  # values of one delta grid or draw
MAX_RUNS = 10_000_000  # runs of one study
DRAW_PREFIX = "draw."  # the run index's column of a drawn value: draw.robot.mb
TOP_LEVEL = ("study", "robot", "scenario", "impact", "uncertainty", "controllers", "sweep", "report")

# how TOML values map onto each section's fields: "number", "int", "bool", "str", "pair"
# (two numbers), "pair|none", "number|none", "limits" (a number or five); None defaults too
_ROBOT_KEYS = {f.name: "number" for f in dataclasses.fields(RobotParams)} | {"modes": "int"}
_ROBOT_KEYS.pop("alpha")
_ROBOT_KEYS["alpha_deg"] = "number"
_SCENARIO_KEYS = {
    "t_end": "number", "dt": "number", "rtol": "number", "atol": "number", "record_dt": "number",
    "base": "pair", "theta0_deg": "number", "end_effector": "pair", "elbow": "str",
    "goal_end_effector": "pair", "goal_base": "pair", "goal_theta0_deg": "number", "move": "pair",
    "method": "str", "max_steps": "int", "divergence_bound": "number", "tail": "number",
    "noise_q": "number", "noise_qd": "number", "noise_bandwidth": "number", "noise_seed": "int",
    "disturbance": "list:3", "disturbance_window": "pair", "disturbance_frequency": "number",
}
# scenario settings added in 0.5, left out of a run's configuration at their defaults (so that a
# run of an earlier version keeps its id)
_LATER_SCENARIO = ("noise_q", "noise_qd", "noise_bandwidth", "noise_seed", "disturbance", "disturbance_window",
                   "disturbance_frequency")
_IMPACT_KEYS = {
    "enabled": "bool", "t": "number", "duration": "number", "mass": "number", "inertia": "number",
    "velocity": "pair", "angular_velocity": "number",
}
assert set(_SCENARIO_KEYS) == {f.name for f in dataclasses.fields(ScenarioParams)}
assert set(_IMPACT_KEYS) == {f.name for f in dataclasses.fields(ImpactParams)}

_EXPECTED = {
    "number": "a number", "int": "an integer", "bool": "true or false", "str": "a string",
    "pair": "a list of two numbers", "limits": "a positive number or a list of five",
}


def _controller_keys(cls) -> dict[str, str]:
    """The study-file keys of a controller class and how their values convert (by the type of
    each field's default; a tuple default of length N: ``"list:N"``, N numbers)."""
    out = {}
    for f in dataclasses.fields(cls):
        default = f.default
        if f.name == "saturation":
            out[f.name] = "limits"
        elif isinstance(default, bool):
            out[f.name] = "bool"
        elif isinstance(default, int | float):
            out[f.name] = "number"
        elif isinstance(default, str):
            out[f.name] = "str"
        elif isinstance(default, tuple):
            out[f.name] = f"list:{len(default)}"
        else:
            out[f.name] = "number"
    return out


@dataclass(frozen=True)
class ResolvedRun:
    """One run of a study: its stable id, labels and the fully resolved configuration."""

    run_id: str
    controller: str
    kind: str
    delta: float
    sweep: dict[str, Any]
    config: RunConfig
    resolved: dict  # plain JSON-able form of ``config``; run_id is its hash
    config_json: str = ""  # json.dumps(resolved, sort_keys=True), as the run index stores it
    draws: dict[str, float] = dataclasses.field(default_factory=dict)  # [uncertainty.plant] key -> drawn value
    sample: int = -1  # the draw's row in the study's design (-1: none, or a run of a search)
    search: str = ""  # the search that made the run (srfm worst), not of the study's grid

    @property
    def resolved_json(self) -> str:
        return self.config_json or json.dumps(self.resolved, sort_keys=True)

    def labels(self) -> dict[str, Any]:
        """What places the run in its study besides its controller and delta, as the run index
        stores it: each sweep value under its dotted key, and with [uncertainty.plant] the draw's
        row ``sample`` and each drawn value under ``draw.<key>`` (a search's run: ``search``, its
        name, and no sample)."""
        out = {key: (list(v) if isinstance(v, tuple) else v) for key, v in self.sweep.items()}
        if self.draws:
            out["sample"] = self.sample if self.sample >= 0 else None
            out.update({f"{DRAW_PREFIX}{k}": v for k, v in self.draws.items()})
        if self.search:
            out["search"] = self.search
        return out


@dataclass(frozen=True)
class Study:
    name: str
    description: str
    path: Path
    text: str
    runs: tuple[ResolvedRun, ...]
    sweep_keys: tuple[str, ...]
    plugins: tuple[str, ...] = ()  # the plug-in files the study loads and runs (absolute paths)
    plan: Plan | None = None  # the draws of [uncertainty.plant]

    def resolved_document(self) -> dict:
        """The study's run grid (its ``resolved.json``): every run's id, controller, delta and
        sweep values, in the study's order (a computed run's whole configuration is its
        ``config_json`` in the run index: at 100,000 runs the configurations would be 120 MB)."""
        return {
            "study": self.name,
            "description": self.description,
            "version": __version__,
            "sweep_keys": list(self.sweep_keys),
            "plant_keys": list(self.plan.keys) if self.plan else [],
            "runs": [{"run_id": r.run_id, "controller": r.controller, "delta": r.delta, **r.labels()} for r in self.runs],
        }

    def resolved_bytes(self) -> bytes:
        """:meth:`resolved_document` as JSON (a non-finite number as null)."""
        from .store import _json_bytes

        return _json_bytes(self.resolved_document())


class _Ctx:
    def __init__(self, path: Path):
        self.path = path

    def error(self, key: str, message: str) -> StudyError:
        return StudyError(f"{self.path}: {key}: {message}" if key else f"{self.path}: {message}")


def _describe(v: Any) -> str:
    if isinstance(v, dict):
        return "a table"
    if isinstance(v, list):
        return f"a list {v!r}" if len(repr(v)) < 60 else "a list"
    return repr(v)


def _value_text(v: Any) -> str:
    """A setting's value as the study file writes it."""
    if isinstance(v, tuple | list):
        return "[" + ", ".join(f"{x:g}" if isinstance(x, float) else str(x) for x in v) + "]"
    return f"{v:g}" if isinstance(v, float) else repr(v)


def _convert(ctx: _Ctx, key: str, value: Any, kind: str) -> Any:
    def is_num(x):
        return isinstance(x, int | float) and not isinstance(x, bool)

    ok = False
    if kind.startswith("list:"):
        size = int(kind[5:])
        ok = isinstance(value, list) and len(value) == size and all(is_num(x) for x in value)
        if ok and not all(math.isfinite(x) for x in value):
            raise ctx.error(key, f"expected a list of {size} finite numbers, got {_describe(value)}")
        if not ok:
            raise ctx.error(key, f"expected a list of {size} numbers, got {_describe(value)}")
        return tuple(float(x) for x in value)
    if kind == "number":
        ok = is_num(value)
        value = float(value) if ok else value
        if ok and not math.isfinite(value):
            raise ctx.error(key, f"expected a finite number, got {value!r}")
    elif kind == "int":
        ok = isinstance(value, int) and not isinstance(value, bool)
    elif kind == "bool":
        ok = isinstance(value, bool)
    elif kind == "str":
        ok = isinstance(value, str)
    elif kind == "pair":
        ok = isinstance(value, list) and len(value) == 2 and all(is_num(x) for x in value)
        value = tuple(float(x) for x in value) if ok else value
    elif kind == "limits":
        if is_num(value):
            ok, value = value > 0, float(value)
        elif isinstance(value, list):
            ok = len(value) == 5 and all(is_num(x) and x > 0 for x in value)
            value = tuple(float(x) for x in value) if ok else value
    if not ok:
        raise ctx.error(key, f"expected {_EXPECTED[kind]}, got {_describe(value)}")
    return value


def _section(ctx: _Ctx, doc: dict, name: str, keys: dict[str, str]) -> dict:
    table = doc.get(name, {})
    if not isinstance(table, dict):
        raise ctx.error(name, f"expected a table, got {_describe(table)}")
    out = {}
    for key, value in table.items():
        if key not in keys:
            raise ctx.error(f"{name}.{key}", f"unknown key (expected one of {', '.join(sorted(keys))})")
        out[key] = _convert(ctx, f"{name}.{key}", value, keys[key])
    return out


def _build(ctx: _Ctx, section: str, cls, values: dict):
    try:
        return cls(**values)
    except ParameterError as exc:
        raise ctx.error("", f"{section}.{exc}") from None


def _robot(ctx: _Ctx, values: dict) -> RobotParams:
    values = dict(values)
    if "alpha_deg" in values:
        values["alpha"] = math.radians(values.pop("alpha_deg"))
    return _build(ctx, "robot", RobotParams, values)


def _deltas(ctx: _Ctx, doc: dict) -> list[float]:
    table = doc.get("uncertainty", {})
    if not isinstance(table, dict):
        raise ctx.error("uncertainty", f"expected a table, got {_describe(table)}")
    for key in table:
        if key not in ("delta", "samples", "sampling", "seed", "known", "plant"):
            raise ctx.error(f"uncertainty.{key}", "unknown key (expected delta, samples, sampling, seed, known or "
                                                  "an [uncertainty.plant] table)")
    spec = table.get("delta", [0.0])
    key = "uncertainty.delta"
    if isinstance(spec, int | float) and not isinstance(spec, bool):
        values = [float(spec)]
    elif isinstance(spec, list):
        if not spec:
            raise ctx.error(key, "expected at least one value, got an empty list")
        values = [_convert(ctx, f"{key}[{i}]", v, "number") for i, v in enumerate(spec)]
    elif isinstance(spec, dict):
        grid, rand = {"start", "stop", "num"}, {"samples", "low", "high", "seed"}
        keys = set(spec)
        if keys == grid:
            start = _convert(ctx, f"{key}.start", spec["start"], "number")
            stop = _convert(ctx, f"{key}.stop", spec["stop"], "number")
            num = _convert(ctx, f"{key}.num", spec["num"], "int")
            if not 1 <= num <= MAX_VALUES:
                raise ctx.error(f"{key}.num", f"expected an integer in [1, {MAX_VALUES:,}], got {num}")
            values = [round(float(v), 12) for v in np.linspace(start, stop, num)]
        elif keys == rand:
            n = _convert(ctx, f"{key}.samples", spec["samples"], "int")
            lo = _convert(ctx, f"{key}.low", spec["low"], "number")
            hi = _convert(ctx, f"{key}.high", spec["high"], "number")
            seed = _convert(ctx, f"{key}.seed", spec["seed"], "int")
            if not 1 <= n <= MAX_VALUES:
                raise ctx.error(f"{key}.samples", f"expected an integer in [1, {MAX_VALUES:,}], got {n}")
            if seed < 0:
                raise ctx.error(f"{key}.seed", f"expected a non-negative integer, got {seed}")
            if not lo <= hi:
                raise ctx.error(key, f"expected low <= high, got low = {lo}, high = {hi}")
            values = [float(v) for v in np.random.default_rng(seed).uniform(lo, hi, n)]
        else:
            raise ctx.error(key, "expected a list, {start, stop, num} or {samples, low, high, seed}, "
                                 f"got a table with keys {sorted(keys)}")
    else:
        raise ctx.error(key, f"expected a number, a list or a table, got {_describe(spec)}")
    return values  # each value's plant is checked with the robot it scales (_plant_problem)


def _controllers(ctx: _Ctx, doc: dict) -> dict[str, dict]:
    """The controller tables: {name: {"kind": kind as written, "class": its class, params...}}."""
    table = doc.get("controllers")
    if not isinstance(table, dict) or not table:
        raise ctx.error("controllers", "expected at least one [controllers.NAME] table")
    out = {}
    for name, spec in table.items():
        key = f"controllers.{name}"
        if not NAME_RE.match(name):
            raise ctx.error(key, "expected a name of letters, digits, '_' or '-'")
        if not isinstance(spec, dict):
            raise ctx.error(key, f"expected a table, got {_describe(spec)}")
        kinds = f"one of {', '.join(sorted(REGISTRY))} or a plug-in \"FILE.py:CLASS\""
        kind = spec.get("kind")
        if kind is not None and not isinstance(kind, str):
            raise ctx.error(f"{key}.kind", f"expected a string, {kinds}; got {_describe(kind)}")
        if kind is None:
            raise ctx.error(f"{key}.kind", f"missing (expected {kinds})")
        if not is_plugin(kind) and kind not in REGISTRY:
            raise ctx.error(f"{key}.kind", f"expected {kinds}, got {kind!r}")
        try:
            cls = controller_class(kind, ctx.path.parent)
        except ParameterError as exc:
            raise ctx.error(f"{key}.kind", str(exc).removeprefix("kind: ")) from None
        keys = _controller_keys(cls)
        params = {}
        for k, v in spec.items():
            if k == "kind":
                continue
            if k not in keys:
                raise ctx.error(f"{key}.{k}", f"unknown parameter of kind {kind!r} "
                                              f"(expected one of {', '.join(sorted(keys))})")
            params[k] = _convert(ctx, f"{key}.{k}", v, keys[k])
        out[name] = {"kind": kind, "class": cls, **params}
    return out


def _sweep(ctx: _Ctx, doc: dict, controllers: dict[str, dict]) -> dict[str, list]:
    table = doc.get("sweep", {})
    if not isinstance(table, dict):
        raise ctx.error("sweep", f"expected a table, got {_describe(table)}")
    sections = {"robot": _ROBOT_KEYS, "scenario": _SCENARIO_KEYS, "impact": _IMPACT_KEYS}
    out = {}
    for dotted, values in table.items():
        key = f'sweep."{dotted}"'
        parts = dotted.split(".")
        if parts[0] in sections and len(parts) == 2:
            if parts[1] not in sections[parts[0]]:
                raise ctx.error(key, f"unknown setting {parts[1]!r} of [{parts[0]}]")
            kind = sections[parts[0]][parts[1]]
        elif parts[0] == "controllers" and len(parts) == 3:
            if parts[1] not in controllers:
                raise ctx.error(key, f"no controller table named {parts[1]!r}")
            keys = _controller_keys(controllers[parts[1]]["class"])
            if parts[2] not in keys or parts[2] == "kind":
                raise ctx.error(key, f"unknown parameter {parts[2]!r} of controller {parts[1]!r}")
            kind = keys[parts[2]]
        else:
            raise ctx.error(key, "expected a dotted key robot.X, scenario.X, impact.X or controllers.NAME.X")
        if not isinstance(values, list):
            raise ctx.error(key, f"expected a list of values, got {_describe(values)}")
        if not values:
            raise ctx.error(key, "expected a list of values, got an empty list")
        out[dotted] = [_convert(ctx, f"{key}[{i}]", v, kind) for i, v in enumerate(values)]
    return out


def _report_settings(ctx: _Ctx, doc: dict, controllers: dict[str, dict]) -> None:
    """``[report]``: ``baseline``, the controller every other one is compared with (default: every
    pair, or each against the first when there are more than six variants)."""
    table = doc.get("report", {})
    if not isinstance(table, dict):
        raise ctx.error("report", f"expected a table, got {_describe(table)}")
    for key, value in table.items():
        if key != "baseline":
            raise ctx.error(f"report.{key}", "unknown key (expected baseline)")
        if not isinstance(value, str) or value not in controllers:
            raise ctx.error("report.baseline", f"expected the name of a [controllers.NAME] table "
                                               f"({', '.join(controllers)}), got {_describe(value)}")


def _plain(obj) -> Any:
    if dataclasses.is_dataclass(obj):
        return {f.name: _plain(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, tuple | list):
        return [_plain(x) for x in obj]
    if isinstance(obj, float) and math.isinf(obj):
        return "inf"
    return obj


def _plain_scenario(sc: ScenarioParams) -> dict:
    """The scenario's resolved form: the settings of ``_LATER_SCENARIO`` only where they are set."""
    out = _plain(sc)
    for f in dataclasses.fields(ScenarioParams):
        if f.name in _LATER_SCENARIO and out[f.name] == _plain(f.default):
            del out[f.name]
    return out


def config_from_resolved(resolved: dict) -> RunConfig:
    """The RunConfig of a run's resolved configuration (``config_json`` of the store), so that a
    stored run can be run again exactly; inverse of the ``resolved`` form of :func:`load_study`."""

    def values(d: dict) -> dict:
        out = {}
        for k, v in d.items():
            if v == "inf":
                v = math.inf
            out[k] = tuple(float("inf") if x == "inf" else x for x in v) if isinstance(v, list) else v
        return out

    try:
        ctrl = dict(resolved["controller"])
        kind = ctrl.pop("kind")
        if "plugin" in resolved:  # the file the run was configured with, with the same content
            cls = load_class(Path(resolved["plugin"]["path"]), kind.rpartition(":")[2],
                             sha256=resolved["plugin"]["sha256"])
            controller = cls(**values(ctrl))
        else:
            controller = make_controller(kind, **values(ctrl))
        return RunConfig(robot=RobotParams(**values(resolved["robot"])), delta=float(resolved["delta"]),
                         impact=ImpactParams(**values(resolved["impact"])),
                         scenario=ScenarioParams(**values(resolved["scenario"])), controller=controller,
                         plant=tuple(sorted((k, float(v)) for k, v in resolved.get("plant", {}).items())))
    except (KeyError, TypeError, ParameterError) as exc:
        raise StudyError(f"the stored configuration cannot be rebuilt by this version of srfm ({exc})") from None


def _keys_of(sweep: dict[str, list], controller: str) -> list[str]:
    """The sweep keys that multiply ``controller``'s runs: every key outside ``controllers``, and
    its own ``controllers.<name>.<param>``."""
    return [k for k in sweep if not k.startswith("controllers.") or k.split(".")[1] == controller]


def run_problems(config: RunConfig) -> list[tuple[str, str]]:
    """What a run of ``config`` could only fail on, as (dotted key, message) pairs: the static
    problems of its set-up and a plant (the robot scaled by 1 + delta) outside the model's range.
    The one validation of a study's runs and of ``srfm simulate``."""
    out = static_problems(config.robot, config.scenario, config.impact)
    problem = _plant_problem(config.robot, config.delta)
    if problem:
        out.append(("uncertainty.delta", problem))
    elif config.plant:
        problem = _draw_problem(config)
        if problem:
            out.append(("uncertainty.plant", problem))
    return out


def _draw_problem(config: RunConfig) -> str:
    """Why the plant of ``config`` with its drawn values cannot be run ("" if it can)."""
    try:
        _, impact = config.plant_params()
    except ParameterError as exc:
        return f"the drawn plant leaves the model's range: {exc}"
    if impact.t != config.impact.t:  # (the rest of the impact does not enter the set-up's checks)
        for _, message in impact_problems(config.scenario, impact):
            return f"the drawn impact: {message}"
    return ""


def _plant_problem(robot: RobotParams, delta: float) -> str:
    """Why the plant ``robot.scaled(delta)`` cannot be built ("" if it can)."""
    if not math.isfinite(delta):
        return f"expected a finite number, got {delta!r}"
    if not delta > -1.0:
        return f"expected values > -1 (masses scale by 1 + delta), got {delta:g}"
    lo, hi = _safe_deltas(robot)
    if lo < delta < hi:  # well inside every mass's and inertia's range (a study of 100,000 deltas)
        return ""
    try:
        robot.scaled(delta)
    except ParameterError as exc:
        return f"delta = {delta:g} takes the plant out of the model's range: {exc}"
    return ""


@functools.lru_cache(maxsize=64)
def _safe_deltas(robot: RobotParams) -> tuple[float, float]:
    """An interval of deltas for which every scaled mass and inertia of ``robot`` lies inside
    its range with a margin (outside it, :func:`_plant_problem` builds the plant to tell)."""
    lo, hi = -1.0, math.inf
    for name in (*MASS_FIELDS, *INERTIA_FIELDS):
        v = getattr(robot, name)
        a, b, _ = RANGES[RANGE_OF[name]]
        lo, hi = max(lo, a / v - 1.0), min(hi, b / v - 1.0)
    margin = 1e-9 * (1.0 + abs(lo) + (abs(hi) if math.isfinite(hi) else 0.0))
    return lo + margin, hi - margin


def run_id_of(resolved: dict) -> str:
    """Stable id: the first 16 hex digits of the SHA-256 of the canonical JSON of the configuration
    (of a plug-in, the content of its file but not where it lies: a moved study keeps its ids)."""
    if "plugin" in resolved:
        resolved = {**resolved, "plugin": {k: v for k, v in resolved["plugin"].items() if k != "path"}}
    text = json.dumps(resolved, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


class _Canonical:
    """The run id and the stored JSON of ``{**common, "delta": delta}`` (and ``"plant": draws``
    with ``plant``) for many runs: the canonical texts of :func:`run_id_of` and of the index's
    ``config_json`` with the delta and the draws put in (equal to dumping each run's dict, ~30x
    faster: a study of 100,000 runs loads in seconds)."""

    MARK, PLANT = "\x00delta\x00", "\x00plant\x00"

    def __init__(self, common: dict, plant: bool = False):
        doc = {**common, "delta": self.MARK, **({"plant": self.PLANT} if plant else {})}
        ident = {**doc, "plugin": {k: v for k, v in doc["plugin"].items() if k != "path"}} if "plugin" in doc else doc
        marks = "|".join(re.escape(json.dumps(m)) for m in (self.MARK, self.PLANT))
        self.ident = re.split(marks, json.dumps(ident, sort_keys=True, separators=(",", ":")))
        self.stored = re.split(marks, json.dumps(doc, sort_keys=True))
        if len(self.ident) != 2 + plant or len(self.stored) != 2 + plant:  # pragma: no cover - in no value
            raise AssertionError("a mark appears in the configuration")

    @staticmethod
    def texts(plant: dict) -> tuple[str, str]:
        """A draw's plant values as the two canonical texts put in (once per draw)."""
        return json.dumps(plant, sort_keys=True, separators=(",", ":")), json.dumps(plant, sort_keys=True)

    def of(self, delta: float, plant: tuple[str, str] | None = None) -> tuple[str, str]:
        # (json writes a finite float as its repr; json.dumps of one number costs ~13 us; "delta"
        # sorts before "plant"; ``plant``: :meth:`texts`)
        d = float.__repr__(delta) if isinstance(delta, float) and math.isfinite(delta) else json.dumps(delta)
        if plant is None:
            return hashlib.sha256((self.ident[0] + d + self.ident[1]).encode()).hexdigest()[:16], \
                self.stored[0] + d + self.stored[1]
        ident = self.ident[0] + d + self.ident[1] + plant[0] + self.ident[2]
        return hashlib.sha256(ident.encode()).hexdigest()[:16], self.stored[0] + d + self.stored[1] + plant[1] + \
            self.stored[2]


def load_study(path: str | Path, before_plugins=None) -> Study:
    """Read, validate and expand a study file; raises StudyError on any problem. A plug-in's law
    is called once at the initial state (``before_plugins()`` first, if given)."""
    path = Path(path)
    ctx = _Ctx(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ctx.error("", "cannot read the study file: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ctx.error("", f"cannot read the study file: {exc}") from None
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ctx.error("", f"not a valid TOML file: {exc}") from None
    for key in doc:
        if key not in TOP_LEVEL:
            raise ctx.error(key, f"unknown table (expected {', '.join(TOP_LEVEL)})")
    study = doc.get("study")
    if not isinstance(study, dict) or "name" not in study:
        raise ctx.error("study.name", "missing (every study needs [study] name = \"...\")")
    for key in study:
        if key not in ("name", "description"):
            raise ctx.error(f"study.{key}", "unknown key (expected name, description)")
    name = _convert(ctx, "study.name", study["name"], "str")
    if not NAME_RE.match(name):
        raise ctx.error("study.name", f"expected letters, digits, '_' or '-' only, got {name!r}")
    description = _convert(ctx, "study.description", study.get("description", ""), "str")

    robot = _section(ctx, doc, "robot", _ROBOT_KEYS)
    scenario = _section(ctx, doc, "scenario", _SCENARIO_KEYS)
    impact = _section(ctx, doc, "impact", _IMPACT_KEYS)
    deltas = _deltas(ctx, doc)
    plan = parse_plan(doc.get("uncertainty", {}), ctx.error, _ROBOT_KEYS)
    controllers = _controllers(ctx, doc)
    sweep = _sweep(ctx, doc, controllers)
    _report_settings(ctx, doc, controllers)
    if plan is not None:
        for key in plan.keys:
            if key in sweep or (key.startswith("impact.velocity[") and "impact.velocity" in sweep):
                raise ctx.error(f'uncertainty.plant."{key}"', "is swept too: a key is either swept or drawn")
    draws = plan.draws if plan is not None else 1
    if plan is not None and impact.get("enabled", True) is False and "impact.enabled" not in sweep:
        for key in plan.keys:
            if key.startswith("impact."):
                raise ctx.error(f'uncertainty.plant."{key}"', "impact.enabled = false: no object is captured, so a "
                                                              "drawn impact setting has no effect")

    total = 0
    for cname in controllers:
        keys = _keys_of(sweep, cname)
        total += len(deltas) * draws * math.prod(len(sweep[k]) for k in keys)
    if total > MAX_RUNS:
        raise ctx.error("sweep", f"the study expands to {total:,} runs, more than {MAX_RUNS:,}: split it into studies")
    runs = []
    seen = {}
    checked: set = set()
    checked_deltas: dict = {}
    smoked: set = set()
    setups: dict = {}  # (robot, scenario, impact) -> its number
    drawn_plants: dict = {}  # (set-up, draw, delta) -> why the plant cannot be built ("": it can)
    # each draw: its values (the plant's, after delta's scaling; the run index's columns), those
    # the controllers know too, the plant's as RunConfig.plant, and its canonical texts
    if plan is None:
        draw_rows = [({}, {}, (), None)]
    else:
        draw_rows = []
        for row in plan.values.tolist():
            values = dict(zip(plan.keys, row, strict=True))
            draw_rows.append((values, {k: v for k, v in values.items() if k in plan.known},
                              tuple(sorted(values.items())), _Canonical.texts(values)))

    def configure(cname, cspec, values, known):
        """The run set-up of one sweep cell with the known draws put in: (config of delta 0,
        canonical texts)."""
        sec = {"robot": dict(robot), "scenario": dict(scenario), "impact": dict(impact)}
        params = {k: v for k, v in cspec.items() if k not in ("kind", "class")}
        for k, v in (*values.items(), *known.items()):
            parts = k.split(".")
            if parts[0] == "controllers":
                params[parts[2]] = v
            else:
                sec[parts[0]][parts[1]] = v
        rb = _robot(ctx, sec["robot"])
        sc = _build(ctx, "scenario", ScenarioParams, sec["scenario"])
        im = _build(ctx, "impact", ImpactParams, sec["impact"])
        try:
            ctrl = make_controller(cspec["kind"], ctx.path.parent, **params)
        except ParameterError as exc:
            raise ctx.error("", f"controllers.{cname}.{exc}") from None
        plugin = type(ctrl).__dict__.get("_plugin")
        if plugin is not None and cname not in smoked:  # the plug-in's law, called once from Python
            if not smoked and before_plugins is not None:
                before_plugins()
            problem = smoke_check(RunConfig(robot=rb, impact=im, scenario=sc, controller=ctrl))
            if problem:
                raise ctx.error(f"controllers.{cname}.kind", f"{cspec['kind']}: {problem}")
            smoked.add(cname)
        if (rb, sc, im) not in checked:  # what a run could only fail on, refused up front
            for key, message in static_problems(rb, sc, im):
                if key in values:
                    where = f'sweep."{key}" = {_value_text(values[key])}'
                else:
                    cell = ", ".join(f"{k} = {_value_text(v)}" for k, v in {**values, **known}.items())
                    where = f"{key} (sweep cell: {cell})" if cell else key
                raise ctx.error(where, message)
            checked.add((rb, sc, im))
        common = {  # (what every delta of this combination shares, built once)
            "controller_name": cname,
            "controller": {**ctrl.params(), "kind": cspec["kind"]},
            "robot": _plain(rb),
            "scenario": _plain_scenario(sc),
            "impact": _plain(im),
        }
        if plugin is not None:  # the file's content is part of the run; its path is not
            common["plugin"] = {"path": plugin.path, "sha256": plugin.sha256}
        setup = setups.setdefault((rb, sc, im), len(setups))  # (what a draw's plant check depends on, hashed once)
        return RunConfig(robot=rb, impact=im, scenario=sc, controller=ctrl), common, _Canonical(common, plan is not None), \
            setup

    for cname, cspec in controllers.items():
        keys = _keys_of(sweep, cname)
        for combo in itertools.product(*(sweep[k] for k in keys)):
            values = dict(zip(keys, combo, strict=True))
            configured = {}  # known draws -> the cell's set-up (one without known keys)
            for sample, (drawn, known, plant, plant_texts) in enumerate(draw_rows):
                tag = tuple(known.items())
                if tag not in configured:
                    try:
                        configured[tag] = configure(cname, cspec, values, known)
                    except StudyError as exc:  # a known draw the controllers' model cannot take
                        if not known:
                            raise
                        drawn_text = ", ".join(f"{k} = {v:.6g}" for k, v in drawn.items())
                        raise ctx.error("uncertainty.plant", f"draw {sample} ({drawn_text}), known to the controllers: "
                                                             + str(exc).removeprefix(f"{ctx.path}: ")) from None
                base, common, canon, setup = configured[tag]
                rb = base.robot
                plants = checked_deltas.setdefault(rb, set())  # (the robot hashed once, not once a delta)
                for delta in deltas:
                    config = RunConfig(robot=rb, delta=delta, impact=base.impact, scenario=base.scenario,
                                       controller=base.controller, plant=plant)
                    if delta not in plants:
                        problem = _plant_problem(rb, delta)
                        if problem:
                            raise ctx.error("uncertainty.delta", problem)
                        plants.add(delta)
                    if plant:
                        key = (setup, sample, delta)  # (the same for every controller)
                        problem = drawn_plants.get(key)
                        if problem is None:
                            problem = drawn_plants[key] = _draw_problem(config)
                        if problem:
                            drawn_text = ", ".join(f"{k} = {v:.6g}" for k, v in drawn.items())
                            raise ctx.error("uncertainty.plant", f"draw {sample} ({drawn_text}), delta = {delta:g}: "
                                                                 f"{problem}")
                    if plan is None:
                        resolved = {**common, "delta": delta}
                        rid, config_text = canon.of(delta)
                    else:
                        resolved = {**common, "delta": delta, "plant": drawn}  # (one dict per draw, shared)
                        rid, config_text = canon.of(delta, plant_texts)
                    if rid in seen:
                        continue  # the same run listed twice (e.g. a repeated delta) runs once
                    seen[rid] = True
                    runs.append(ResolvedRun(rid, cname, cspec["kind"], delta, dict(values), config, resolved,
                                            config_text, drawn, sample if plan is not None else -1))
    plugins = tuple(dict.fromkeys(c["class"]._plugin.path for c in controllers.values()
                                  if "_plugin" in c["class"].__dict__))
    return Study(name, description, path, text, tuple(runs), tuple(sweep), plugins, plan)
