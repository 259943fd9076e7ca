"""Plug-in controllers: a law in a file outside the package, named in a study as
``kind = "FILE.py:CLASS"`` (FILE relative to the study file).

Loading a plug-in runs its file, as an import does: a study that names one runs that file's code,
on every worker of a cluster too. Nothing else in a study (names, paths, values) is executed.
The file is loaded once per process under a stable module name derived from its absolute path
(numba's cache of its law needs one), and its class must be a dataclass subclass of
:class:`~srfm_cli.controllers.composite.Composite` (or :class:`~srfm_cli.controllers.base.Controller`)
with a ``law``. A controller of a plug-in travels to a worker process as (file, content digest,
class, parameters); the worker loads the file by path, and a file missing or changed there is an
error that names it.
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib.util
import re
import sys
import threading
from pathlib import Path

from ..errors import ParameterError
from .api import Law, LawError
from .base import REGISTRY, Controller, own_fields

_LOCK = threading.Lock()
_LOADED: dict[tuple[str, str], object] = {}  # (absolute path, sha256) -> module
_SPEC = re.compile(r"^(?P<file>.+\.py):(?P<cls>[A-Za-z_][A-Za-z_0-9]*)$")


@dataclasses.dataclass(frozen=True)
class PluginSource:
    """Where a plug-in's class comes from: its file (absolute) and the SHA-256 of its content."""

    path: str
    sha256: str


def is_plugin(kind: str) -> bool:
    """Whether ``kind`` names a plug-in (``FILE.py:CLASS``) rather than a built-in kind."""
    return isinstance(kind, str) and ":" in kind


def controller_class(kind: str, base: str | Path | None = None) -> type[Controller]:
    """The controller class of a built-in ``kind`` or of a plug-in ``"FILE.py:CLASS"`` (FILE
    relative to ``base``, the current folder if None). ParameterError names what is wrong."""
    if not is_plugin(kind):
        if kind not in REGISTRY:
            raise ParameterError(f"kind: expected one of {sorted(REGISTRY)} or a plug-in \"FILE.py:CLASS\", "
                                 f"got {kind!r}")
        return REGISTRY[kind]
    m = _SPEC.match(kind)
    if not m:
        raise ParameterError(f"kind: expected a plug-in as \"FILE.py:CLASS\" (a Python file and a class name), "
                             f"got {kind!r}")
    path = (Path(base) if base is not None else Path.cwd()) / m["file"]
    return load_class(path.resolve(), m["cls"], label=kind)


def load_class(path: Path, name: str, label: str | None = None, sha256: str | None = None) -> type[Controller]:
    """The class ``name`` of the plug-in file ``path`` (loaded once per content); with ``sha256``,
    the file must still have that content."""
    label = label or f"{path}:{name}"
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise ParameterError(f"kind: plug-in file {path} not found") from None
    except OSError as exc:
        raise ParameterError(f"kind: plug-in file {path} cannot be read ({exc.strerror})") from None
    digest = hashlib.sha256(data).hexdigest()
    if sha256 is not None and digest != sha256:
        raise ParameterError(f"kind: plug-in file {path} changed since the run was configured "
                             f"(SHA-256 {digest[:12]}, expected {sha256[:12]})")
    module = _module(path, digest, data)
    cls = getattr(module, name, None)
    if cls is not None and getattr(cls, "__module__", None) != module.__name__:
        raise ParameterError(f"kind: {label}: {name} is not defined in {path.name} (it is imported there: name the "
                             "class where it is defined, or subclass it)")
    if cls is None:
        found = sorted(k for k, v in vars(module).items() if isinstance(v, type) and issubclass(v, Controller)
                       and v.__module__ == module.__name__)
        raise ParameterError(f"kind: {label}: no class {name!r} in {path.name}"
                             + (f" (its controller classes: {', '.join(found)})" if found else ""))
    # (a subclass of a dataclass is one by inheritance only: its own annotations are no fields)
    if not (isinstance(cls, type) and issubclass(cls, Controller) and "__dataclass_fields__" in cls.__dict__):
        raise ParameterError(f"kind: {label}: {name} is not a controller (expected a @dataclass(frozen=True) "
                             "subclass of srfm_cli.api.Composite)")
    law_ = cls.__dict__.get("law", getattr(cls, "law", None))
    if isinstance(law_, staticmethod):
        law_ = law_.__func__
    if law_ is None:
        raise ParameterError(f"kind: {label}: {name} has no law (set law = a function decorated with srfm_cli.api.law)")
    if not isinstance(law_, Law):
        try:
            law_ = Law(law_)
        except LawError as exc:
            raise ParameterError(f"kind: {label}: law: {exc}") from None
    reserved = {"law", "law_states", "state_names", "inverse_model", "rigid_model", "kind"}
    clash = sorted(reserved & {f.name for f in dataclasses.fields(cls)})
    if clash:
        raise ParameterError(f"kind: {label}: {', '.join(clash)}: a class attribute of the API, not a parameter "
                             "(write it without a type annotation)")
    own = {f.name for f in own_fields(cls)}
    packer = next(c for c in cls.__mro__ if "law_parameters" in c.__dict__)
    if packer is not cls and not packer.__dict__.get("_framework", False):
        inherited = {f.name for f in dataclasses.fields(packer)}
        if own - inherited:
            raise ParameterError(f"kind: {label}: {name} adds the parameters {', '.join(sorted(own - inherited))} but "
                                 f"inherits law_parameters from {packer.__name__}, which does not pack them: "
                                 "define law_parameters")
    cls.law = law_
    try:
        law_.dispatcher  # noqa: B018  (compile, or load from the cache, now: errors name the plug-in)
    except LawError as exc:
        raise ParameterError(f"kind: {label}: law: {exc}") from None
    n = cls.__dict__.get("law_states", getattr(cls, "law_states", 0))
    if not (isinstance(n, int) and not isinstance(n, bool) and 0 <= n <= 1000):
        raise ParameterError(f"kind: {label}: law_states: expected an integer in [0, 1000], got {n!r}")
    names = tuple(getattr(cls, "state_names", ()))
    if names and (len(names) != n or not all(isinstance(s, str) and re.fullmatch(r"[A-Za-z_0-9]+", s)
                                             for s in names)):
        raise ParameterError(f"kind: {label}: state_names: expected {n} names of letters, digits or '_', "
                             f"got {names!r}")
    cls._plugin = PluginSource(str(path), digest)
    cls.kind = f"{path.name}:{name}"
    return cls


def _module(path: Path, digest: str, data: bytes):
    """The module of the plug-in file ``path`` with content ``digest``, executed once per process.
    Its name is stable across processes (numba's cache of its law reloads by module name)."""
    key = (str(path), digest)
    with _LOCK:
        if key in _LOADED:
            return _LOADED[key]
        stem = re.sub(r"\W", "_", path.stem)
        name = f"srfm_plugin_{stem}_{hashlib.sha256(str(path).encode()).hexdigest()[:12]}"
        spec = importlib.util.spec_from_file_location(name, path)
        module = importlib.util.module_from_spec(spec)
        previous = sys.modules.get(name)
        sys.modules[name] = module
        bytecode = sys.dont_write_bytecode
        sys.dont_write_bytecode = True  # nothing written next to the user's file
        try:
            spec.loader.exec_module(module)
        except Exception as exc:
            if previous is not None:
                sys.modules[name] = previous
            else:
                sys.modules.pop(name, None)
            where = ""
            tb = exc.__traceback__
            while tb is not None:
                if tb.tb_frame.f_code.co_filename == str(path):
                    where = f" (line {tb.tb_lineno})"
                tb = tb.tb_next
            raise ParameterError(f"kind: plug-in file {path} failed to load{where}: {type(exc).__name__}: {exc}") from None
        finally:
            sys.dont_write_bytecode = bytecode
        _LOADED[key] = module
        return module


def rebuild(source: PluginSource, name: str, values: dict) -> Controller:
    """A plug-in's controller in another process (the inverse of its pickling): load the class
    from its file, which must be there with the same content. If it cannot be, the controller
    that comes back fails its run with the reason (a worker never breaks on unpickling)."""
    try:
        cls = load_class(Path(source.path), name, sha256=source.sha256)
        return cls(**values)
    except ParameterError as exc:
        return UnavailablePlugin(reason=f"{str(exc).removeprefix('kind: ')} (on this worker)")


@dataclasses.dataclass(frozen=True)
class UnavailablePlugin(Controller):
    """Stands for a plug-in whose file a worker cannot load: the run fails with ``reason``."""

    kind = "unavailable plug-in"
    reason: str = ""

    def compiled_law(self):
        raise ParameterError(self.reason)

    def pack(self, design, notes=None):
        raise ParameterError(self.reason)


def smoke_check(config) -> str:
    """Why the plug-in law of ``config`` (a :class:`~srfm_cli.simulate.RunConfig`) cannot run, from
    one call of the law in Python at the initial state ("" if it ran): an exception it raises, a
    False it returns, non-finite inputs or state rates."""
    import numpy as np

    from ..model.robot import Model, initial_state
    from ..trajectory import pack_quintic
    from . import layout as L
    from .base import Design
    from .laws import LAW_SCRATCH, law_arguments

    ctrl, sc = config.controller, config.scenario
    model = Model(config.robot)
    q, qd = initial_state(config.robot, sc.start_task(), elbow=sc.elbow)
    traj = pack_quintic(sc.start_task(), sc.goal_task(), *sc.move)
    try:
        cp = ctrl.pack(Design(model, q.copy(), traj))
    except ParameterError as exc:
        return f"the design at the initial state failed: {str(exc).removeprefix(ctrl.kind + ': ')}"
    except Exception as exc:  # a plug-in's law_parameters, in plain Python
        return f"law_parameters raised {type(exc).__name__}: {exc}"
    z = np.zeros(ctrl.state_size)
    st, M, Minv, Cp, a, J, Mr, Cpr, ar, e, ed, pdd, zl = law_arguments(cp, model.p, 0.0, q, qd, z)
    if st != 0:
        return "the task-space model is singular at the initial state"
    # the law's arrays as views of longer buffers: a read past prm's end finds NaN (the input is
    # then not finite), a write past tau's or dz's end changes the guard (compiled code does not
    # check bounds)
    pad, guard = 64, 1.2345e300
    nprm = int(cp[L.CP_NPRM])
    prm_buf = np.full(nprm + pad, np.nan)
    prm_buf[:nprm] = cp[L.CP_PRM : L.CP_PRM + nprm]
    out = np.full(5 + ctrl.law_states + pad, guard)
    out[: 5 + ctrl.law_states] = 0.0
    tau, dz = out[:5], out[5 : 5 + ctrl.law_states]
    work = np.zeros((LAW_SCRATCH, 5, 5))
    try:
        ok = type(ctrl).law(0.0, q, qd, zl, M, Minv, Cp, a, J, Mr, Cpr, ar, e, ed, pdd, prm_buf[:nprm], tau, dz, work)
    except Exception as exc:  # the user's code: whatever it raises is its problem, told in one line
        first = next((line.strip() for line in str(exc).splitlines() if line.strip()), "")
        return f"the law raised {type(exc).__name__} at the initial state" + (f": {first}" if first else "")
    if not ok:
        return "the law returned False at the initial state"
    if np.any(out[5 + ctrl.law_states :] != guard):
        return (f"the law wrote past its outputs at the initial state (tau has 5 entries, dz {ctrl.law_states}: "
                "check law_states)")
    if not np.all(np.isfinite(tau)):
        return f"the law gave non-finite inputs at the initial state: tau = {tau.tolist()}"
    if not np.all(np.isfinite(dz)):
        return f"the law gave non-finite state rates at the initial state: dz = {dz.tolist()}"
    return ""
