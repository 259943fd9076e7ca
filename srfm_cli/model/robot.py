"""Python API of the robot model: packing parameters for the kernel, dynamics,
kinematics, energy and momentum (docs/model.md)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property, lru_cache

import numpy as np

from ..errors import KinematicsError, ParameterError
from ..params import RobotParams
from . import kernel as k
from .modes import beam_basis, beam_gram, cantilever_roots, modal_stiffness, mode_shapes

RIGID_NAMES = ("xb", "yb", "theta0", "theta1", "theta2")
TASK_NAMES = ("xb", "yb", "theta0", "xe", "ye")
INPUT_NAMES = ("Fx", "Fy", "tau_b", "tau_1", "tau_2")
SHIFT_NAMES = tuple(f"s_{name}" for name in TASK_NAMES)  # the reference shift s of the task state


def coordinate_names(modes: int) -> tuple[str, ...]:
    """Names of q: xb, yb, theta0, theta1, theta2, d1_1..d1_N, d2_1..d2_N."""
    flex = [f"d{i}_{j}" for i in (1, 2) for j in range(1, modes + 1)]
    return (*RIGID_NAMES, *flex)


def modal_damping(robot: RobotParams) -> np.ndarray:
    """Modal damping coefficients c_j = 2 zeta sqrt(K_jj m_j) [N s/m], m_j = rho L the
    modal mass of the clamped mode, i.e. zeta of each clamped-beam frequency (docs/model.md)."""
    return _damping(robot, *_stiffness(robot))


def _stiffness(robot: RobotParams) -> tuple[np.ndarray, np.ndarray]:
    return modal_stiffness(robot.EI1, robot.L1, robot.modes), modal_stiffness(robot.EI2, robot.L2, robot.modes)


def _damping(robot: RobotParams, k1: np.ndarray, k2: np.ndarray) -> np.ndarray:
    return np.concatenate([2.0 * robot.damping_ratio * np.sqrt(kj * m) for kj, m in ((k1, robot.mL1), (k2, robot.mL2))])


def pack(robot: RobotParams) -> np.ndarray:
    """Packed parameter vector of the compiled kernel (layout: :func:`kernel.offsets`).

    Cached per (frozen, hashable) robot: callers must copy before changing it."""
    return _pack(robot)


@lru_cache(maxsize=16)
def _unit_beam(L: float, N: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """What a beam's packing owes to its length alone: the Gram matrix of a beam of unit mass and
    its Cholesky factor (a beam of mass m has m M and sqrt(m) L: every delta and plant draw
    scales the masses, so every run packs its own robots), the basis and the modes' slopes at
    the tip."""
    M = beam_gram(L, 1.0, N)
    tip = beam_basis(np.array([L]), L, N)[:, 0]
    slope = mode_shapes(np.array([1.0]), N, derivative=1)[:, 0] / L
    for a in (M, tip, slope):
        a.setflags(write=False)
    C = np.linalg.cholesky(M)
    C.setflags(write=False)
    return M, C, tip, slope


@lru_cache(maxsize=128)
def _pack(robot: RobotParams) -> np.ndarray:
    N = robot.modes
    o = k.offsets(N)
    p = np.zeros(o[-1])
    p[k.P_N] = N
    p[k.P_MB], p[k.P_IB], p[k.P_LB], p[k.P_ALPHA] = robot.mb, robot.Ib, robot.Lb, robot.alpha
    p[k.P_L1], p[k.P_L2] = robot.L1, robot.L2
    p[k.P_MH], p[k.P_IH], p[k.P_ME], p[k.P_IE] = robot.mH, robot.IH, robot.mE, robot.IE
    for (go, co, mo, to, so), L, m in (
        (o[0:5], robot.L1, robot.mL1),
        (o[5:10], robot.L2, robot.mL2),
    ):
        nb = N + 2
        M, C, tip, slope = _unit_beam(L, N)
        p[go : go + nb * nb] = (m * M).ravel()
        p[co : co + nb * nb] = (math.sqrt(m) * C).ravel()
        p[mo : mo + nb] = m * M[0]  # rho int b_k dx = M_0k since b_0 = 1
        p[to : to + nb] = tip
        p[so : so + N] = slope
    k1, k2 = _stiffness(robot)
    p[o[10] : o[10] + N], p[o[10] + N : o[10] + 2 * N] = k1, k2
    p[o[11] : o[11] + 2 * N] = _damping(robot, k1, k2)
    return p


@dataclass(frozen=True)
class Model:
    """The dynamics of one robot (pre-impact, post-impact or perturbed), backed by the kernel."""

    robot: RobotParams

    @cached_property
    def p(self) -> np.ndarray:
        return pack(self.robot)

    @property
    def n(self) -> int:
        return self.robot.dof

    @property
    def modes(self) -> int:
        return self.robot.modes

    @property
    def stiffness(self) -> np.ndarray:
        """The diagonal of K_FF [N/m]: a view of the packed vector (do not change it)."""
        o = k.offsets(self.modes)[10]
        return self.p[o : o + 2 * self.modes]

    @property
    def K_FF(self) -> np.ndarray:
        """Modal stiffness matrix [N/m] (diagonal, eq 17)."""
        return np.diag(self.stiffness)

    @property
    def D_FF(self) -> np.ndarray:
        """Modal damping matrix [N s/m] (diagonal; zero unless ``damping_ratio`` > 0)."""
        o = k.offsets(self.modes)
        return np.diag(self.p[o[11] : o[11] + 2 * self.modes])

    @cached_property
    def eps(self) -> float:
        """Singular-perturbation parameter eps = 1 / sqrt(min K_FF) (Section 4)."""
        return 1.0 / np.sqrt(np.min(self.stiffness))

    def _check(self, q, qd=None):
        q = np.ascontiguousarray(q, dtype=float)
        if q.shape != (self.n,):
            raise ParameterError(f"q: expected {self.n} coordinates, got shape {q.shape}")
        if qd is None:
            return q
        qd = np.ascontiguousarray(qd, dtype=float)
        if qd.shape != (self.n,):
            raise ParameterError(f"q_dot: expected {self.n} rates, got shape {qd.shape}")
        return q, qd

    def mass_matrix(self, q) -> np.ndarray:
        """H(q) [n x n]."""
        q = self._check(q)
        H = np.empty((self.n, self.n))
        k.mass_bias(self.p, q, np.zeros(self.n), H, np.empty(self.n))
        return H

    def mass_bias(self, q, qd) -> tuple[np.ndarray, np.ndarray]:
        """(H(q), c(q, q')): eq 19 reads H q'' + c + K q = tau."""
        q, qd = self._check(q, qd)
        H = np.empty((self.n, self.n))
        c = np.empty(self.n)
        k.mass_bias(self.p, q, qd, H, c)
        return H, c

    def elastic_forces(self, q, qd) -> np.ndarray:
        """K q + D q' [n]."""
        q, qd = self._check(q, qd)
        out = np.empty(self.n)
        k.elastic_forces(self.p, q, qd, out)
        return out

    def accel(self, q, qd, tau5) -> np.ndarray:
        """q'' for the five inputs tau5 = [Fx, Fy, tau_b, tau_1, tau_2]."""
        q, qd = self._check(q, qd)
        tau = np.zeros(self.n)
        tau[:5] = tau5
        out = np.empty(self.n)
        if not k.accel(self.p, q, qd, tau, out):
            raise KinematicsError("mass matrix is not positive definite")
        return out

    def task_state(self, q) -> np.ndarray:
        """p_s = [xb, yb, theta0, xe, ye] with the actual (deflected) end-effector."""
        q = self._check(q)
        J = np.empty((5, self.n))
        kap = np.empty(5)
        xe, ye = k.task_jacobian(self.p, q, np.zeros(self.n), J, kap)
        return np.array([q[0], q[1], q[2], xe, ye])

    def task_jacobian(self, q, qd=None) -> tuple[np.ndarray, np.ndarray]:
        """(J = dp_s/dq [5 x n], (dJ/dt) q' [5]); J_R = J[:, :5], J_F = J[:, 5:]."""
        q = self._check(q)
        qd = np.zeros(self.n) if qd is None else self._check(q, qd)[1]
        J = np.empty((5, self.n))
        kap = np.empty(5)
        k.task_jacobian(self.p, q, qd, J, kap)
        return J, kap

    def payload_jacobian(self, q) -> np.ndarray:
        """J_E [3 x n]: [end-effector velocity; payload angular rate] = J_E q'."""
        q = self._check(q)
        out = np.empty((3, self.n))
        k.payload_jacobian(self.p, q, out)
        return out

    def tip_deflections(self, q) -> tuple[float, float]:
        """u1(L1), u2(L2) [m]."""
        q = self._check(q)
        N = self.modes
        tip = mode_shapes(np.array([1.0]), N)[:, 0]
        return float(tip @ q[5 : 5 + N]), float(tip @ q[5 + N :])

    def energy(self, q, qd) -> tuple[float, float]:
        """(kinetic, potential) energy [J]."""
        q, qd = self._check(q, qd)
        T, V, *_ = k.energy_momentum(self.p, q, qd)
        return T, V

    def momentum(self, q, qd) -> np.ndarray:
        """[Px, Py, Lz]: linear momentum [kg m/s] and angular momentum about the origin [kg m^2/s]."""
        q, qd = self._check(q, qd)
        _, _, px, py, lz = k.energy_momentum(self.p, q, qd)
        return np.array([px, py, lz])

    def body_points(self, q, samples: int = 21) -> dict[str, np.ndarray]:
        """Inertial positions for drawing: base centre, joint o2, link 1, hub, link 2, end-effector."""
        q = self._check(q)
        nb = self.modes + 2
        R1 = np.empty((nb, 2))
        R2 = np.empty((nb, 2))
        k.body_coefficients(self.p, q, R1, R2)
        r = self.robot
        b1 = beam_basis(np.linspace(0.0, r.L1, samples), r.L1, self.modes)
        b2 = beam_basis(np.linspace(0.0, r.L2, samples), r.L2, self.modes)
        link1 = b1.T @ R1
        link2 = b2.T @ R2
        return {
            "base": q[:2].copy(),
            "joint": R1[0].copy(),
            "link1": link1,
            "hub": link1[-1].copy(),
            "link2": link2,
            "end_effector": link2[-1].copy(),
        }


def inverse_kinematics(robot: RobotParams, task, elbow: str = "up") -> np.ndarray:
    """Rigid joint coordinates q_R from a task state [xb, yb, theta0, xe, ye] with q_F = 0.

    ``elbow``: "up" gives theta2 < 0 (elbow counter-clockwise of the line o2 -> end-effector),
    "down" gives theta2 > 0 (docs/model.md). Raises KinematicsError when the point is out of reach.
    """
    if elbow not in ("up", "down"):
        raise ParameterError(f"elbow: expected 'up' or 'down', got {elbow!r}")
    xb, yb, th0, xe, ye = (float(v) for v in task)
    phi0 = th0 + robot.alpha
    ox = xb + robot.Lb * np.cos(phi0)
    oy = yb + robot.Lb * np.sin(phi0)
    dx, dy = xe - ox, ye - oy
    r2 = dx * dx + dy * dy
    L1, L2 = robot.L1, robot.L2
    c2 = (r2 - L1 * L1 - L2 * L2) / (2.0 * L1 * L2)
    if not -1.0 <= c2 <= 1.0:
        reach = f"[{abs(L1 - L2):.4g}, {L1 + L2:.4g}] m"
        raise KinematicsError(
            f"end-effector ({xe:.4g}, {ye:.4g}) m is {np.sqrt(r2):.4g} m from joint o2, out of reach {reach}"
        )
    s2 = np.sqrt(max(0.0, 1.0 - c2 * c2))
    th2 = -np.arctan2(s2, c2) if elbow == "up" else np.arctan2(s2, c2)
    th1 = np.arctan2(dy, dx) - np.arctan2(L2 * np.sin(th2), L1 + L2 * np.cos(th2)) - phi0
    th1 = (th1 + np.pi) % (2.0 * np.pi) - np.pi
    return np.array([xb, yb, th0, th1, th2])


def initial_state(robot: RobotParams, task, task_rate=None, elbow: str = "up") -> tuple[np.ndarray, np.ndarray]:
    """(q, q') from a task state and rate with q_F = 0, q_F' = 0 (Table 2)."""
    model = Model(robot)
    q = np.zeros(robot.dof)
    q[:5] = inverse_kinematics(robot, task, elbow)
    qd = np.zeros(robot.dof)
    if task_rate is not None:
        J, _ = model.task_jacobian(q)
        qd[:5] = np.linalg.solve(J[:, :5], np.asarray(task_rate, dtype=float))
    return q, qd


__all__ = [
    "Model",
    "coordinate_names",
    "inverse_kinematics",
    "initial_state",
    "pack",
    "cantilever_roots",
]
