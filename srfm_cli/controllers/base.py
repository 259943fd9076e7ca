"""The controller interface and registry.

A controller is a frozen dataclass of its parameters (Table 3 defaults) with one job:
given the nominal model it controls, the state at which to design its fast part and the
desired trajectory, pack itself for the compiled loop (:meth:`Controller.pack`). The
compiled law (:mod:`srfm_cli.controllers.laws`) then maps (t, q, q') to the five inputs.
:meth:`Controller.input` evaluates that same law from Python.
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
from .laws import control_law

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
    """Base of every controller. ``control_period`` [s]: 0 evaluates the law at every
    integration stage (continuous); > 0 holds it (zero-order hold). ``saturation`` [N, N m]:
    optional actuator limits, one per input or one for all (None: unlimited, as in the paper)."""

    kind: ClassVar[str] = "base"
    slow_law: ClassVar[int] = L.SLOW_NONE

    control_period: float = 0.0
    saturation: tuple[float, ...] | float | None = None

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, list):
                object.__setattr__(self, f.name, tuple(v))
        if not (math.isfinite(self.control_period) and (self.control_period == 0.0 or self.control_period >= 1e-6)):
            raise ParameterError(f"control_period: expected 0 (continuous) or a hold period of at least 1e-6 s, "
                                 f"got {self.control_period!r}")
        self._validate()

    def _validate(self) -> None:
        """Subclasses check their own parameters here."""

    @property
    def lqr_enabled(self) -> bool:
        """Whether the controller has a fast part (whose gain is designed per segment)."""
        return False

    @property
    def state_size(self) -> int:
        """Number of the controller's own states, integrated with the plant (0: a static law)."""
        return 0

    def _fill(self, cp: np.ndarray, design: Design, notes: list[str]) -> None:
        """Subclasses write their parameters into ``cp`` (and what their design found into ``notes``)."""

    def pack(self, design: Design, notes: list[str] | None = None) -> np.ndarray:
        """The packed parameter vector of the compiled law for ``design``; what the design of a
        fast part found worth telling (an uncontrollable mode) is appended to ``notes``."""
        nf = 2 * design.model.modes
        cp = np.zeros(L.size(nf))
        cp[L.CP_SLOW] = self.slow_law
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
        if not control_law(cp, design.model.p, float(t), q, qd, z, u):
            raise ParameterError("control law is singular at this state")
        return u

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


def make_controller(kind: str, **params) -> Controller:
    """Build a registered controller; unknown kinds or parameters raise ParameterError."""
    from . import nmpc_lqr, none, pd, smc_lqr  # noqa: F401  (registration)

    if kind not in REGISTRY:
        raise ParameterError(f"kind: expected one of {sorted(REGISTRY)}, got {kind!r}")
    cls = REGISTRY[kind]
    names = {f.name for f in dataclasses.fields(cls)}
    for key in params:
        if key not in names:
            raise ParameterError(f"{key}: not a parameter of controller kind {kind!r} (expected one of {sorted(names)})")
    return cls(**params)
