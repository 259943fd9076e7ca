"""Frozen, validated parameter objects: the robot (Table 1) and the impact (Section 6).

Every field is in SI units; angles are in radians unless the name says ``_deg``.
Validation happens once, in ``__post_init__``; an invalid value raises
:class:`~srfm_cli.errors.ParameterError` naming the field.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

from .errors import ParameterError

METHODS = ("auto", "dop853", "dopri5", "radau")
_MASS_FIELDS = ("mb", "mL1", "mL2", "mH", "mE")
_INERTIA_FIELDS = ("Ib", "IH", "IE")
_POSITIVE_FIELDS = (*_MASS_FIELDS, *_INERTIA_FIELDS, "Lb", "L1", "L2", "EI1", "EI2")
# The range in which the model's numbers mean something (SI units): a value outside it is
# refused at load rather than left to break the mass matrix or the designs mid-run. Table 1
# sits in the middle of every range (10 kg, 10 kg m^2, 2 m, 50 N m^2).
RANGES = {
    "mass": (1e-9, 1e9, "kg"),
    "inertia": (1e-12, 1e9, "kg m^2"),
    "length": (1e-3, 1e3, "m"),
    "stiffness": (1e-6, 1e9, "N m^2"),
}
_RANGE_OF = {**dict.fromkeys(_MASS_FIELDS, "mass"), **dict.fromkeys(_INERTIA_FIELDS, "inertia"),
             "Lb": "length", "L1": "length", "L2": "length", "EI1": "stiffness", "EI2": "stiffness"}
MAX_RECORDS = 1_000_000  # samples of one run's stored time series (t_end / record_dt + 1)
MAX_NOISE = 1e3  # the std of measurement noise (the default divergence bound: beyond, no run means anything)
MAX_SPEED = 1e3  # the captured object's speed [m/s] and angular rate [rad/s]


def in_range(name: str, value: float, what: str) -> float:
    """``value`` if it lies in the model's range for a quantity of kind ``what`` (see RANGES)."""
    lo, hi, unit = RANGES[what]
    if not lo <= value <= hi:
        raise ParameterError(f"{name}: expected {what} in [{lo:g}, {hi:g}] {unit} (the model's numerical range), "
                             f"got {value!r}")
    return value


def require(obj, names, ok, expected: str) -> None:
    """Raise ParameterError for the first field of ``obj`` in ``names`` whose value fails ``ok``."""
    for name in names:
        value = getattr(obj, name)
        if not ok(value):
            raise ParameterError(f"{name}: expected {expected}, got {value!r}")


def _finite(name: str, value: float) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ParameterError(f"{name}: expected a number, got {value!r}") from None
    if not math.isfinite(v):
        raise ParameterError(f"{name}: expected a finite number, got {value!r}")
    return v


@dataclass(frozen=True)
class RobotParams:
    """Planar space robot with a two-link flexible arm (paper Table 1 defaults).

    Parameters
    ----------
    mb : float  Base mass [kg]
    mL1, mL2 : float  Masses of links 1 and 2 [kg] (uniform beams, rho = m / L)
    mH : float  Hub mass at the tip of link 1 [kg]
    mE : float  Payload (end-effector) mass at the tip of link 2 [kg]
    Lb : float  Distance from the base centre of mass to joint o2 [m]
    L1, L2 : float  Link lengths [m]
    Ib, IH, IE : float  Rotary inertias of base, hub and payload [kg m^2]
    EI1, EI2 : float  Bending stiffness of links 1 and 2 [N m^2]
    modes : int  Assumed cantilever modes per link, 1..3
    alpha : float  Mount angle of joint o2 in the base frame [rad] (not in the paper)
    damping_ratio : float  Modal damping ratio of the beams [-] (the paper: 0)
    """

    mb: float = 10.0
    mL1: float = 2.0
    mL2: float = 2.0
    mH: float = 1.0
    mE: float = 0.1
    Lb: float = 0.5
    L1: float = 2.0
    L2: float = 2.0
    Ib: float = 10.0
    IH: float = 1.0
    IE: float = 0.1
    EI1: float = 50.0
    EI2: float = 50.0
    modes: int = 2
    alpha: float = 0.0
    damping_ratio: float = 0.0

    def __post_init__(self) -> None:
        for name in _POSITIVE_FIELDS:
            v = _finite(name, getattr(self, name))
            if v <= 0.0:
                raise ParameterError(f"{name}: expected a positive number, got {v!r}")
            object.__setattr__(self, name, in_range(name, v, _RANGE_OF[name]))
        if isinstance(self.modes, bool) or not isinstance(self.modes, int) or not 1 <= self.modes <= 3:
            raise ParameterError(f"modes: expected an integer 1, 2 or 3, got {self.modes!r}")
        object.__setattr__(self, "alpha", _finite("alpha", self.alpha))
        zeta = _finite("damping_ratio", self.damping_ratio)
        if not 0.0 <= zeta < 1.0:
            raise ParameterError(f"damping_ratio: expected a number in [0, 1), got {zeta!r}")
        object.__setattr__(self, "damping_ratio", zeta)

    @property
    def dof(self) -> int:
        """Number of generalized coordinates, 5 + 2N."""
        return 5 + 2 * self.modes

    def scaled(self, delta: float) -> RobotParams:
        """Masses and inertias times (1 + delta): the plant under uncertainty (docs/model.md)."""
        if not -1.0 < delta:
            raise ParameterError(f"delta: expected a number > -1, got {delta!r}")
        k = 1.0 + float(delta)
        return replace(self, **{n: getattr(self, n) * k for n in (*_MASS_FIELDS, *_INERTIA_FIELDS)})

    def with_payload(self, mass: float, inertia: float) -> RobotParams:
        """The robot after capturing an object of ``mass`` [kg] and ``inertia`` [kg m^2]."""
        return replace(self, mE=self.mE + mass, IE=self.IE + inertia)


@dataclass(frozen=True)
class ImpactParams:
    """The captured object and the impact event (docs/model.md).

    Parameters
    ----------
    enabled : bool  Whether the object is captured at all
    t : float  Impact instant [s]
    duration : float  Control blackout after the velocity jump [s]
    mass : float  Object mass mo [kg]
    inertia : float  Object rotary inertia Io about its centre [kg m^2]
    velocity : tuple  Object inertial velocity vo before capture [m/s]
    angular_velocity : float  Object angular rate wo before capture [rad/s]
    """

    enabled: bool = True
    t: float = 5.0
    duration: float = 0.3
    mass: float = 2.5
    inertia: float = 0.1
    velocity: tuple[float, float] = field(default=(-0.4, 0.4))
    angular_velocity: float = 0.2

    def __post_init__(self) -> None:
        object.__setattr__(self, "enabled", bool(self.enabled))
        for name in ("t", "duration", "mass", "inertia", "angular_velocity"):
            object.__setattr__(self, name, _finite(name, getattr(self, name)))
        if self.t < 0.0:
            raise ParameterError(f"t: expected a non-negative time [s], got {self.t!r}")
        if self.duration < 0.0:
            raise ParameterError(f"duration: expected a non-negative time [s], got {self.duration!r}")
        if self.mass <= 0.0:
            raise ParameterError(f"mass: expected a positive number [kg], got {self.mass!r}")
        if self.inertia < 0.0:
            raise ParameterError(f"inertia: expected a non-negative number [kg m^2], got {self.inertia!r}")
        for name, value, what in (("mass", self.mass, "mass"), ("inertia", self.inertia, "inertia")):
            if value > RANGES[what][1]:  # any small object is a valid one: it adds to the payload
                in_range(name, value, what)
        v = tuple(self.velocity)
        if len(v) != 2:
            raise ParameterError(f"velocity: expected two numbers [m/s], got {self.velocity!r}")
        object.__setattr__(self, "velocity", tuple(_finite("velocity", x) for x in v))
        for name, speed in (("velocity", math.hypot(*self.velocity)), ("angular_velocity", abs(self.angular_velocity))):
            if speed > MAX_SPEED:
                raise ParameterError(f"{name}: expected a speed of at most {MAX_SPEED:g} [m/s, rad/s], got {speed:g}")


@dataclass(frozen=True)
class ScenarioParams:
    """The run's scenario and integrator settings (Table 2, Section 6; docs/study-file.md).

    Parameters
    ----------
    t_end : float  Simulated time [s]
    dt : float  Largest integration step [s] (the adaptive method may take smaller ones)
    rtol, atol : float  Integrator tolerances on q and q'
    record_dt : float  Sample period of the stored time series [s]
    base : tuple  Initial base position [m]
    theta0_deg : float  Initial base attitude [deg]
    end_effector : tuple  Initial end-effector position [m]
    elbow : str  Inverse-kinematics branch, "up" (theta2 < 0) or "down"
    goal_end_effector : tuple  End of the quintic end-effector path [m]
    goal_base : tuple or None  End of the base path [m] (None: hold the initial position)
    goal_theta0_deg : float or None  End of the attitude path [deg] (None: hold)
    move : tuple  Start and end time of the quintic [s]
    method : str  "auto" (DOP853 until its stiffness detection fires, then Radau to the end of
        the integration segment), "dop853" (explicit 8th order, compiled), "dopri5" (explicit
        5th order) or "radau" (implicit, for stiff loops); an explicit method chosen as such
        stops a stiff run with status "stiff"
    max_steps : int  Step budget: the most step attempts (accepted and rejected) of one method
        over one integration segment (the segments: before the impact, the blackout, after it)
    divergence_bound : float  A run whose |q| or |q'| exceeds this is diverged
    tail : float  Length of the final window of the ``_tail_`` metrics [s]
    noise_q : float  Std (averaged over time) of the measurement noise on every coordinate of q
        the controllers see [m, rad] (0: none)
    noise_qd : float  Std of the noise on every rate q' the controllers see [m/s, rad/s]
    noise_bandwidth : float  The noise's band [Hz]: samples every 1 / (2 bandwidth), linearly
        interpolated
    noise_seed : int  Seed of the noise (the same seed: the same noise in every run)
    disturbance : tuple  Force and torque on the base [Fx, Fy, tau_b] [N, N, N m], unknown to
        the controllers (0: none)
    disturbance_window : tuple or None  [start, stop] of the disturbance [s] (None: the whole run)
    disturbance_frequency : float  0: a constant disturbance; > 0: times sin(2 pi f (t - start)) [Hz]
    """

    t_end: float = 20.0
    dt: float = 0.02
    rtol: float = 1e-6
    atol: float = 1e-8
    record_dt: float = 0.01
    base: tuple[float, float] = (0.2, -0.2)
    theta0_deg: float = 10.0
    end_effector: tuple[float, float] = (4.3941, 1.1914)
    elbow: str = "up"
    goal_end_effector: tuple[float, float] = (3.9, 1.9)
    goal_base: tuple[float, float] | None = None
    goal_theta0_deg: float | None = None
    move: tuple[float, float] = (0.0, 10.0)
    method: str = "auto"
    max_steps: int = 2_000_000
    divergence_bound: float = 1.0e3
    tail: float = 5.0
    noise_q: float = 0.0
    noise_qd: float = 0.0
    noise_bandwidth: float = 50.0
    noise_seed: int = 0
    disturbance: tuple[float, float, float] = (0.0, 0.0, 0.0)
    disturbance_window: tuple[float, float] | None = None
    disturbance_frequency: float = 0.0

    @property
    def noisy(self) -> bool:
        return self.noise_q > 0.0 or self.noise_qd > 0.0

    @property
    def disturbed(self) -> bool:
        return any(v != 0.0 for v in self.disturbance)

    def __post_init__(self) -> None:
        for name in ("noise_q", "noise_qd", "disturbance_frequency"):
            v = _finite(name, getattr(self, name))
            if v < 0.0:
                raise ParameterError(f"{name}: expected a number >= 0, got {v!r}")
            if name != "disturbance_frequency" and v > MAX_NOISE:
                raise ParameterError(f"{name}: expected a std of at most {MAX_NOISE:g} (m, rad; per s for rates), "
                                     f"got {v!r}")
            object.__setattr__(self, name, v)
        if isinstance(self.noise_seed, bool) or not isinstance(self.noise_seed, int) or self.noise_seed < 0:
            raise ParameterError(f"noise_seed: expected a non-negative integer, got {self.noise_seed!r}")
        v = tuple(self.disturbance)
        if len(v) != 3 or any(abs(_finite("disturbance", x)) > 1e6 for x in v):
            raise ParameterError(f"disturbance: expected three numbers [Fx, Fy, tau_b] of at most 1e6 [N, N m], "
                                 f"got {self.disturbance!r}")
        object.__setattr__(self, "disturbance", tuple(float(x) for x in v))
        if self.disturbance_window is not None:
            w = tuple(self.disturbance_window)
            if len(w) != 2 or not _finite("disturbance_window", w[0]) <= _finite("disturbance_window", w[1]):
                raise ParameterError(f"disturbance_window: expected [start, stop] with stop >= start [s], "
                                     f"got {self.disturbance_window!r}")
            object.__setattr__(self, "disturbance_window", tuple(float(x) for x in w))
        for name in ("t_end", "dt", "rtol", "atol", "record_dt", "divergence_bound", "tail", "noise_bandwidth"):
            v = _finite(name, getattr(self, name))
            if v <= 0.0:
                raise ParameterError(f"{name}: expected a positive number, got {v!r}")
            object.__setattr__(self, name, v)
        for name in ("base", "end_effector", "goal_end_effector", "move", "goal_base"):
            v = getattr(self, name)
            if v is None and name == "goal_base":
                continue
            v = tuple(v)
            if len(v) != 2:
                raise ParameterError(f"{name}: expected two numbers, got {getattr(self, name)!r}")
            object.__setattr__(self, name, tuple(_finite(name, x) for x in v))
        object.__setattr__(self, "theta0_deg", _finite("theta0_deg", self.theta0_deg))
        if self.goal_theta0_deg is not None:
            object.__setattr__(self, "goal_theta0_deg", _finite("goal_theta0_deg", self.goal_theta0_deg))
        if self.elbow not in ("up", "down"):
            raise ParameterError(f"elbow: expected 'up' or 'down', got {self.elbow!r}")
        if self.method not in METHODS:
            raise ParameterError(f"method: expected one of {', '.join(METHODS)}, got {self.method!r}")
        if self.move[1] < self.move[0]:
            raise ParameterError(f"move: expected [start, end] with end >= start [s], got {self.move!r}")
        if isinstance(self.max_steps, bool) or not isinstance(self.max_steps, int) or self.max_steps < 1:
            raise ParameterError(f"max_steps: expected a positive integer, got {self.max_steps!r}")
        if self.noisy and 2.0 * self.noise_bandwidth * self.t_end > MAX_RECORDS:
            raise ParameterError(f"noise_bandwidth: expected at most {MAX_RECORDS:,} noise samples (2 bandwidth "
                                 f"t_end), got {2.0 * self.noise_bandwidth * self.t_end:.3g}")
        records = self.t_end / self.record_dt + 1.0
        if records > MAX_RECORDS:
            raise ParameterError(f"record_dt: expected at most {MAX_RECORDS:,} records (t_end / record_dt + 1), got "
                                 f"{records:.3g} (t_end {self.t_end:g} s, record_dt {self.record_dt:g} s)")
        for name in ("base", "end_effector", "goal_end_effector", "goal_base"):
            v = getattr(self, name)
            if v is not None and max(abs(x) for x in v) > 1e6:
                raise ParameterError(f"{name}: expected positions within 1e6 m of the origin, got {v!r}")

    def start_task(self) -> tuple[float, ...]:
        """p_s at t = 0: [xb, yb, theta0, xe, ye] [m, m, rad, m, m]."""
        return (*self.base, math.radians(self.theta0_deg), *self.end_effector)

    def goal_task(self) -> tuple[float, ...]:
        base = self.goal_base if self.goal_base is not None else self.base
        th = self.goal_theta0_deg if self.goal_theta0_deg is not None else self.theta0_deg
        return (*base, math.radians(th), *self.goal_end_effector)
