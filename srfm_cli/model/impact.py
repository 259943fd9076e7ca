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
from .robot import Model


def post_impact_robot(robot: RobotParams, impact: ImpactParams) -> RobotParams:
    """The combined robot-plus-object system: payload mE + mo, IE + Io."""
    return robot.with_payload(impact.mass, impact.inertia)


def object_impulse(model: Model, q, impact: ImpactParams) -> np.ndarray:
    """J_E^T [mo vo; Io wo]: the object's momentum as a generalized impulse [n]."""
    JE = model.payload_jacobian(q)
    m = np.array([impact.mass * impact.velocity[0], impact.mass * impact.velocity[1],
                  impact.inertia * impact.angular_velocity])
    return JE.T @ m


def velocity_jump(robot: RobotParams, impact: ImpactParams, q, qd_minus) -> np.ndarray:
    """Generalized velocities just after capture, q'+ [n] (momentum conservation)."""
    return model_velocity_jump(Model(robot), Model(post_impact_robot(robot, impact)), impact, q, qd_minus)


def model_velocity_jump(pre: Model, post: Model, impact: ImpactParams, q, qd_minus) -> np.ndarray:
    """:func:`velocity_jump` between the models of the robot before and after the capture (a run
    has them already)."""
    H = pre.mass_matrix(q)
    Hs = post.mass_matrix(q)
    rhs = H @ np.asarray(qd_minus, dtype=float) + object_impulse(pre, q, impact)
    return np.linalg.solve(Hs, rhs)


def object_momentum(model: Model, q, impact: ImpactParams) -> np.ndarray:
    """[Px, Py, Lz] of the free object just before capture, its centre at the end-effector."""
    xe, ye = model.task_state(q)[3:]
    mo, (vx, vy) = impact.mass, impact.velocity
    return np.array([mo * vx, mo * vy, mo * (xe * vy - ye * vx) + impact.inertia * impact.angular_velocity])

