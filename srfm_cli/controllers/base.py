"""The controller interface and registry.

A controller is a frozen dataclass of its parameters (Table 3 defaults) and, as class
attributes, its compiled slow law (:mod:`srfm_cli.controllers.api`), the number of the law's own
states and what the law reads of the framework. Its one job: given the nominal model it
controls, the state at which to design its fast part and the desired trajectory, pack itself for
the compiled loop (:meth:`Controller.pack`). The compiled framework
(:mod:`srfm_cli.controllers.laws`) then maps (t, q, q') to the five inputs, calling the law.
:meth:`Controller.input` evaluates the same from Python.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from ..errors import ParameterError
from ..model.robot import Model
from . import layout as L
from .api import Law, LawHandle, no_law
from .laws import LAW_FAILED, LAW_SINGULAR, control_law

REGISTRY: dict[str, type[Controller]] = {}


def register(cls):
    """Class decorator: make a controller available by its ``kind``."""
    REGISTRY[cls.kind] = cls
    return cls


@dataclass(frozen=True)
class Design:
    """What a controller is designed for: the nominal model, the design state, the trajectory."""

    model: Model
    q: np.ndarray
    trajectory: np.ndarray


@dataclass(frozen=True)
class Controller:
    """Base of every controller (a framework class: its subclasses' new fields are a law's
    parameters). ``control_period`` [s]: 0 evaluates the law at every
    integration stage (continuous); > 0 holds it (zero-order hold). ``saturation`` [N, N m]:
    optional actuator limits, one per input or one for all (None: unlimited, as in the paper)."""

    kind: ClassVar[str] = "base"
    #: the slow law (a function of :data:`~srfm_cli.controllers.api.LAW_SIGNATURE`; None: no law)
    law: ClassVar[Law | None] = None
    #: the number of the law's own states (integrated with the plant, zero at the start)
    law_states: ClassVar[int] = 0
    #: their names, for the stored time series (``z_<name>``; default ``z_0``, ``z_1``, ...)
    state_names: ClassVar[tuple[str, ...]] = ()
    #: whether the law reads M^-1 / the rigid nominal model (computed for it only then)
    inverse_model: ClassVar[bool] = False
    rigid_model: ClassVar[bool] = False

    _framework: ClassVar[bool] = True

    control_period: float = 0.0
    saturation: tuple[float, ...] | float | None = None

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, list):
                object.__setattr__(self, f.name, tuple(v))
        check_fields(self)
        if not (math.isfinite(self.control_period) and (self.control_period == 0.0 or self.control_period >= 1e-6)):
            raise ParameterError(f"control_period: expected 0 (continuous) or a hold period of at least 1e-6 s, "
                                 f"got {self.control_period!r}")
        try:
            self._validate()
        except ParameterError:
            raise
        except Exception as exc:  # a plug-in's own check, in plain Python
            if not isinstance(exc, ValueError | TypeError) and "_plugin" not in type(self).__dict__:
                raise  # (srfm's own checks raise ParameterError: anything else is a defect)
            detail = str(exc) if isinstance(exc, ValueError | TypeError) else f"validate raised {type(exc).__name__}: {exc}"
            raise ParameterError(detail) from None

    def _validate(self) -> None:
        """Subclasses check their own parameters here."""

    @property
    def lqr_enabled(self) -> bool:
        """Whether the controller has a fast part (whose gain is designed per segment)."""
        return False

    @property
    def shift_states(self) -> int:
        """Number of the fast part's controller states (ten for the reference shift), before the law's."""
        return 0

    @property
    def state_size(self) -> int:
        """Number of the controller's own states, integrated with the plant (0: a static law):
        the fast part's, then the law's."""
        return self.shift_states + self.law_states

    @property
    def active(self) -> bool:
        """Whether the controller computes an input at all (a law or a fast part)."""
        return self.law is not None or self.lqr_enabled

    def state_columns(self) -> list[str]:
        """The stored columns of the law's own states: ``z_<name>`` (``z_0``, ``z_1``, ... unnamed)."""
        names = tuple(self.state_names) or tuple(str(i) for i in range(self.law_states))
        return [f"z_{name}" for name in names]

    def compiled_law(self) -> LawHandle:
        """The law as the compiled loop receives it (compiled, or loaded from the cache, on first use)."""
        return (type(self).law or no_law).handle()

    def law_parameters(self, design: Design) -> np.ndarray:
        """The law's packed parameters ``prm``: by default the fields this class adds to its base
        (:func:`own_fields`), in their order, numbers and booleans as one entry, lists as theirs."""
        out = []
        for f in own_fields(type(self)):
            v = getattr(self, f.name)
            out.extend(float(x) for x in v) if isinstance(v, tuple) else out.append(float(v))
        return np.asarray(out, dtype=float)

    def _fill(self, cp: np.ndarray, design: Design, notes: list[str]) -> None:
        """Subclasses write the framework's settings into ``cp`` (and what their design found into ``notes``)."""

    def pack(self, design: Design, notes: list[str] | None = None) -> np.ndarray:
        """The packed parameter vector of the compiled loop for ``design``; what the design of a
        fast part found worth telling (an uncontrollable mode) is appended to ``notes``."""
        nf = 2 * design.model.modes
        try:
            prm = np.asarray(self.law_parameters(design), dtype=float).ravel()
        except Exception as exc:  # a plug-in's packing, in plain Python
            if not isinstance(exc, ValueError | TypeError) and "_plugin" not in type(self).__dict__:
                raise
            raise ParameterError(f"{self.kind}: law_parameters raised {type(exc).__name__}: {exc}") from None
        cp = np.zeros(L.size(nf, prm.size))
        cp[L.CP_LAW] = 1.0 if type(self).law is not None else 0.0
        cp[L.CP_INVERSE] = 1.0 if self.inverse_model else 0.0
        cp[L.CP_RIGID] = 1.0 if self.rigid_model else 0.0
        cp[L.CP_NZL] = self.law_states
        cp[L.CP_NPRM] = prm.size
        cp[L.CP_PRM : L.CP_PRM + prm.size] = prm
        cp[L.CP_NF] = nf
        cp[L.CP_EPS] = design.model.eps
        cp[L.CP_TRAJ : L.CP_TRAJ + 12] = design.trajectory
        cp[L.CP_SAT : L.CP_SAT + 5] = _limits(self.saturation)
        try:
            self._fill(cp, design, notes if notes is not None else [])
        except (np.linalg.LinAlgError, OverflowError, ZeroDivisionError, FloatingPointError) as exc:
            # a design from parameters at the edge of floating point: the run fails with the reason
            raise ParameterError(f"{self.kind}: the controller's design failed numerically "
                                 f"({type(exc).__name__}: {exc})") from None
        if np.any(np.isnan(cp)):  # (inf is "no limit" in the saturation slots)
            raise ParameterError(f"{self.kind}: the controller's design gave undefined (NaN) parameters")
        return cp

    def input(self, design: Design, t: float, q, qd, z=None) -> np.ndarray:
        """The five inputs [Fx, Fy, tau_b, tau_1, tau_2] at (t, q, q') [N, N m], with the
        controller's states ``z`` (zeros if not given; see :attr:`state_size`)."""
        u = np.zeros(5)
        cp = self.pack(design)
        q, qd = design.model._check(q, qd)
        z = np.zeros(self.state_size) if z is None else np.asarray(z, dtype=float)
        if z.shape != (self.state_size,):
            raise ParameterError(f"z: expected {self.state_size} controller states, got shape {z.shape}")
        status = control_law(cp, self.compiled_law(), design.model.p, float(t), q, qd, z, u)
        if status == LAW_SINGULAR:
            raise ParameterError("control law is singular at this state")
        if status == LAW_FAILED:
            raise ParameterError("the control law failed at this state (it returned False, or a non-finite input)")
        return u

    def __reduce_ex__(self, protocol):
        plugin = type(self).__dict__.get("_plugin")
        if plugin is None:
            return object.__reduce_ex__(self, protocol)
        # a plug-in's class lives in a module loaded from its file: a worker loads the file by path
        from .plugins import rebuild

        return rebuild, (plugin, type(self).__name__, {f.name: getattr(self, f.name) for f in dataclasses.fields(self)})

    def params(self) -> dict:
        """The controller's parameters as plain values (for the stored configuration)."""
        return {"kind": self.kind, **dataclasses.asdict(self)}


def _limits(sat) -> np.ndarray:
    if sat is None:
        return np.full(5, np.inf)
    a = np.broadcast_to(np.asarray(sat, dtype=float), (5,)).copy() if np.ndim(sat) == 0 else np.asarray(sat, float)
    if a.shape != (5,) or not np.all(a > 0):
        raise ParameterError(f"saturation: expected one positive limit or five [N, N m], got {sat!r}")
    return a


def own_fields(cls) -> list[dataclasses.Field]:
    """The fields ``cls`` adds to the nearest base that is a framework class (:class:`Controller`
    or :class:`~srfm_cli.controllers.composite.Composite`): the law's parameters."""
    for base in cls.__mro__[1:]:
        if base.__dict__.get("_framework", False):
            inherited = {f.name for f in dataclasses.fields(base)}
            return [f for f in dataclasses.fields(cls) if f.name not in inherited]
    return []


def check_fields(obj) -> None:
    """Generic checks of a law's own parameters by the type of their defaults: a finite number, a
    boolean, a string, or a list of as many finite numbers as the default's (stored as a tuple)."""
    for f in own_fields(type(obj)):
        default, v = f.default, getattr(obj, f.name)
        if isinstance(default, bool):
            ok, what = isinstance(v, bool), "true or false"
        elif isinstance(default, int | float):
            ok = isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
            what = "a finite number"
        elif isinstance(default, str):
            ok, what = isinstance(v, str), "a string"
        elif isinstance(default, tuple):
            ok = (isinstance(v, tuple) and len(v) == len(default)
                  and all(isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x) for x in v))
            what = f"a list of {len(default)} finite numbers"
        else:
            continue
        if not ok:
            raise ParameterError(f"{f.name}: expected {what}, got {v!r}")


def make_controller(kind: str, base=None, **params) -> Controller:
    """Build a controller: a registered ``kind``, or a plug-in ``"FILE.py:CLASS"`` (FILE relative
    to ``base``, the study file's folder); unknown kinds or parameters raise ParameterError."""
    from . import nmpc_lqr, none, pd, smc_lqr  # noqa: F401  (registration)
    from .plugins import controller_class

    cls = controller_class(kind, base)
    names = {f.name for f in dataclasses.fields(cls)}
    for key in params:
        if key not in names:
            raise ParameterError(f"{key}: not a parameter of controller kind {kind!r} (expected one of {sorted(names)})")
    return cls(**params)
