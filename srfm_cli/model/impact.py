"""Capture of an external object at the end-effector (eqs 30-38; docs/model.md).

The object (mass mo, inertia Io) is captured at t_impact and from then on moves
rigidly with the payload, its centre of mass at the end-effector point. In
generalized coordinates, with J_E mapping q' to [end-effector velocity; payload rate]:

    H*(q) = H(q) + J_E^T diag(mo, mo, Io) J_E                      (post-impact inertia)
    H*(q) q'+ = H(q) q'- + J_E^T [mo vo; Io wo]                    (velocity jump, q unchanged)

and the post-impact robot is the robot whose payload is mE + mo, IE + Io.
"""

from __future__ import annotations

import numpy as np

from ..params import ImpactParams, RobotParams
from . import kernel as k
from .jit import njit
from .robot import Model


def post_impact_robot(robot: RobotParams, impact: ImpactParams) -> RobotParams:
    """The combined robot-plus-object system: payload mE + mo, IE + Io."""
    return robot.with_payload(impact.mass, impact.inertia)


def velocity_jump(robot: RobotParams, impact: ImpactParams, q, qd_minus) -> np.ndarray:
    """Generalized velocities just after capture, q'+ [n] (momentum conservation)."""
    pre, post = Model(robot), Model(post_impact_robot(robot, impact))
    return capture(pre.p, post.p, pre._check(q), np.ascontiguousarray(qd_minus, dtype=float), object_state(impact))[0]


def object_state(impact: ImpactParams) -> np.ndarray:
    """[mo, vx, vy, Io, wo] of the object, as :func:`capture` takes it."""
    return np.array([impact.mass, impact.velocity[0], impact.velocity[1], impact.inertia, impact.angular_velocity])


@njit(cache=True, nogil=True)
def capture(p_pre, p_post, q, qd_minus, obj):
    """(q'+, momentum residual): the velocities just after the capture, H* q'+ = H q'- + J_E^T
    [mo vo; Io wo], and max |[Px, Py, Lz] after - (robot's + object's) before| [kg m/s, kg m^2/s]
    (``obj`` = [mo, vx, vy, Io, wo]; ``p_pre``, ``p_post`` the packed robot before and after)."""
    n = q.size
    H, Hs, c = np.empty((n, n)), np.empty((n, n)), np.empty(n)
    k.mass_bias(p_pre, q, qd_minus, H, c)
    k.mass_bias(p_post, q, qd_minus, Hs, c)
    JE = np.empty((3, n))
    k.payload_jacobian(p_pre, q, JE)
    mo, vx, vy, Io, wo = obj[0], obj[1], obj[2], obj[3], obj[4]
    m = np.array([mo * vx, mo * vy, Io * wo])
    qd_plus = np.linalg.solve(Hs, H @ qd_minus + JE.T @ m)
    _, _, px, py, lz = k.energy_momentum(p_pre, q, qd_minus)
    J, kap = np.empty((5, n)), np.empty(5)
    xe, ye = k.task_jacobian(p_pre, q, np.zeros(n), J, kap)
    _, _, px2, py2, lz2 = k.energy_momentum(p_post, q, qd_plus)
    residual = max(abs(px2 - (px + mo * vx)), abs(py2 - (py + mo * vy)),
                   abs(lz2 - (lz + mo * (xe * vy - ye * vx) + Io * wo)))
    return qd_plus, residual
