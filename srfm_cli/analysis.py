"""Linearised closed-loop eigenvalues of a run's controller, before and after the capture.

The closed loop is linearised at rest at a design pose with its reference held there (an
equilibrium): before the capture at the initial pose (robot alone), after it at the desired
pose at the impact instant (robot plus object, the controller designed there, as when
control resumes after the blackout). The Jacobian is the central-difference one of the
compiled right-hand side that the simulation integrates (plant, law and the controller's
own states), so what it shows is what a run does near that pose.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import integrator as ig
from .controllers import Design
from .model.impact import post_impact_robot
from .model.robot import Model, coordinate_names, inverse_kinematics
from .simulate import SHIFT_NAMES, RunConfig
from .trajectory import evaluate, pack_quintic


@dataclass(frozen=True)
class Mode:
    """One eigenvalue (of a complex pair, the one with positive imaginary part)."""

    eigenvalue: complex
    dominant: str  # the coordinate (or controller state) with the largest share of the mode
    flexible: bool  # the beams' modal amplitudes hold most of the mode

    @property
    def frequency(self) -> float:
        """Undamped natural frequency |lambda| [rad/s]."""
        return abs(self.eigenvalue)

    @property
    def damping_ratio(self) -> float:
        """-Re(lambda) / |lambda| (negative: growing)."""
        return -self.eigenvalue.real / abs(self.eigenvalue) if self.eigenvalue != 0 else 0.0


@dataclass(frozen=True)
class PoleSet:
    point: str  # "before capture" | "after capture"
    eigenvalues: np.ndarray
    modes: tuple[Mode, ...]  # every complex pair once and every real eigenvalue
    notes: tuple[str, ...]
    tolerance: float  # |Re| below this is within the finite-difference Jacobian's error [1/s]
    locked: np.ndarray  # the beams' locked-joint frequencies at the pose [rad/s]
    smc_gain: float | None = None  # SMC: the switching gain k at rest at the pose (f* = 0: g* + alpha)
    smc_condition: float | None = None  # SMC: cond(M_O) of the rigid nominal task-space inertia there

    @property
    def max_real(self) -> float:
        return float(np.max(self.eigenvalues.real))

    @property
    def verdict(self) -> str:
        """"stable", "unstable" or "marginal" (largest real part within the Jacobian's error:
        undamped modes, e.g. beams left as zero dynamics by a servo without fast part)."""
        if self.max_real < -self.tolerance:
            return "stable"
        return "unstable" if self.max_real > self.tolerance else "marginal"

    def flexible_pairs(self) -> list[Mode]:
        return [m for m in self.modes if m.flexible and m.eigenvalue.imag > 0]


def _modes(eig: np.ndarray, vec: np.ndarray, n: int, nz: int, names: list[str], fmax: float) -> tuple[Mode, ...]:
    """Label each eigenvalue by its eigenvector's position part: modal amplitudes as tip
    deflections (x 2, the cantilever tip value), angles as arcs of 1 m, the shift as itself. A
    mode is flexible when the modal amplitudes hold most of it and its frequency is below
    ``fmax`` (1.5 times the highest locked-joint beam frequency: above it are the servo's own
    error dynamics, which move the beams too)."""
    scale = np.ones(n + nz)
    scale[5:n] = 2.0
    out = []
    for lam, v in zip(eig, vec.T, strict=True):
        if lam.imag < 0:
            continue
        pos = np.abs(np.r_[v[:n], v[2 * n : 2 * n + nz][:5]]) * scale[: n + min(nz, 5)]
        share = pos**2 / max(np.sum(pos**2), 1e-300)
        flexible = bool(np.sum(share[5:n]) > 0.5 and abs(lam) < fmax)
        out.append(Mode(complex(lam), names[int(np.argmax(share))], flexible))
    return tuple(sorted(out, key=lambda m: (m.frequency, m.eigenvalue.imag)))


def closed_loop_poles(config: RunConfig) -> list[PoleSet]:
    """Eigenvalues of the closed loop of ``config`` linearised at rest before and after the capture."""
    sc, imp, ctrl = config.scenario, config.impact, config.controller
    robot = config.robot
    traj = pack_quintic(sc.start_task(), sc.goal_task(), *sc.move)
    points = [("before capture", 0.0, robot, robot.scaled(config.delta), None)]
    if imp.enabled and imp.t < sc.t_end:
        points.append(("after capture", imp.t, post_impact_robot(robot, imp),
                       post_impact_robot(robot.scaled(config.delta), imp), imp))
    n = robot.dof
    nz = ctrl.state_size
    names = [*coordinate_names(robot.modes), *SHIFT_NAMES[: min(nz, 5)]]
    out = []
    for label, t, nominal_robot, plant_robot, _ in points:
        task = evaluate(traj, [t])[0][0]
        q = np.zeros(n)
        q[:5] = inverse_kinematics(robot, task, elbow=sc.elbow)
        held = pack_quintic(task, task, 0.0, 0.0)  # the reference held at the pose
        nominal, plant = Model(nominal_robot), Model(plant_robot)
        notes: list[str] = []
        cp = ctrl.pack(Design(nominal, q.copy(), held), notes)
        y = np.r_[q, np.zeros(n + nz + ig.NAUX)]
        active = ctrl.slow_law != 0 or ctrl.lqr_enabled
        J = ig.rhs_jacobian(t, y, plant.p, cp, nominal.p, active, False, np.zeros(5), True)
        m = 2 * n + nz
        eig, vec = np.linalg.eig(J[:m, :m])
        H = nominal.mass_matrix(q)
        locked = np.sort(np.sqrt(np.linalg.eigvals(np.linalg.solve(H[5:, 5:], nominal.K_FF)).real))
        tolerance = 1e-8 * np.linalg.norm(J[:m, :m], 2) + 1e-6
        gain = cond = None
        if ctrl.kind == "smc_lqr":
            gain, cond = _smc_gain_at_rest(nominal, q, cp)
        out.append(PoleSet(label, eig, _modes(eig, vec, n, nz, names, 1.5 * locked[-1]), tuple(notes), tolerance,
                           locked, gain, cond))
    return out


def _smc_gain_at_rest(model: Model, q: np.ndarray, cp: np.ndarray) -> tuple[float, float]:
    """The SMC's switching gain k_1 (= g* + alpha at rest) and cond(M_O) of the rigid nominal
    task-space inertia at the pose, from the compiled gain law."""
    from .controllers.laws import smc_switching_gain
    from .model.split import slow_model

    s = slow_model(model, q, np.zeros(model.n), "rigid")
    k = np.empty(5)
    smc_switching_gain(cp, s.M, s.Minv @ s.Cp, s.Cp, k, np.empty((5, 5)), np.empty((5, 5)), np.empty(5), np.empty(5))
    return float(k[0]), float(np.linalg.cond(s.M, 2))
