"""The singular-perturbation split of Section 4: slow task-space model, W blocks,
quasi-steady deflection and the fast subsystem (A_FS, B_FS) of eq 58; and the design model of
the reference-shift fast part (the beams driven by the slow task acceleration)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import KinematicsError
from . import kernel as k
from . import taskspace as ts
from .jit import njit
from .robot import Model


@dataclass(frozen=True)
class SlowModel:
    """M p_s'' + C p_s' = tau_R (eq 50) at one state, with p_s the slow task state."""

    M: np.ndarray
    Minv: np.ndarray
    Cp: np.ndarray
    ps: np.ndarray
    ps_dot: np.ndarray


def slow_model(model: Model, q, qd, kind: str = "rigid") -> SlowModel:
    """The slow model: ``"rigid"`` (eq 50 as written) or ``"coupled"`` (full model at q_F)."""
    q, qd = model._check(q, qd)
    fn = {"rigid": ts.rigid_slow_model, "coupled": ts.coupled_slow_model}[kind]
    ok, M, Minv, Cp, ps, psd = fn(model.p, q, qd)
    if not ok:
        raise KinematicsError("slow model is singular (straight arm or non-positive inertia)")
    return SlowModel(M, Minv, Cp, ps, psd)


def rigid_configuration(q) -> np.ndarray:
    q = np.array(q, dtype=float)
    q[5:] = 0.0
    return q


def w_blocks(model: Model, q) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(W_RR, W_RF, W_FR, W_FF) of W = H^-1 at q_F = 0 (eq 41)."""
    H = model.mass_matrix(rigid_configuration(q))
    W = np.linalg.inv(H)
    return W[:5, :5], W[:5, 5:], W[5:, :5], W[5:, 5:]


def quasi_steady_deflection(model: Model, q, qd, tau_R) -> np.ndarray:
    """q_F_bar (eq 49) for the slow input tau_R."""
    q, qd = model._check(q, qd)
    return ts.quasi_steady_deflection(model.p, q, qd, np.asarray(tau_R, dtype=float))


def fast_subsystem(model: Model, q) -> tuple[np.ndarray, np.ndarray]:
    """(A_FS, B_FS) of eq 58 in the fast time t_f = t / eps, at q_F = 0:
    A_FS = [[0, I], [-W_FF K~_FF, 0]], B_FS = [[0], [W_FR]], K~_FF = eps^2 K_FF."""
    _, _, WFR, WFF = w_blocks(model, q)
    nf = WFF.shape[0]
    Kt = model.eps**2 * model.K_FF
    A = np.zeros((2 * nf, 2 * nf))
    A[:nf, nf:] = np.eye(nf)
    A[nf:, :nf] = -WFF @ Kt
    B = np.zeros((2 * nf, 5))
    B[nf:, :] = WFR
    return A, B


def reference_design_model(model: Model, q) -> tuple[np.ndarray, np.ndarray]:
    """(A, B) of the beams driven by a prescribed slow task motion, linearised at rest at the
    pose ``q`` (q_F = 0): the flexible rows of H q'' + c + K q + D q' = tau (tau_F = 0) with
    q_R'' = J_R^-1 (p_s'' - J_R' q_R') give

        q_F'' = -H_FF^-1 (K q_F + D q_F' + H_FR J_R^-1 (p_s'' - J_R' q_R'))

    (the velocity terms c_F and J_R' q_R' vanish at rest). With the slow servo tracking
    p_ref = p_d + s, p_s'' = p_d'' + v: state x = [q_F, q_F', s, s'] (2 nf + 10), input v = s'' (5),

        A = [[0, I, 0, 0], [-H_FF^-1 K, -H_FF^-1 D, 0, 0], [0, 0, 0, I], [0, 0, 0, 0]],
        B = [0; -H_FF^-1 H_FR J_R^-1; 0; I]

    (the known p_d'' enters like v and is left to the servo). H at the locked joints of
    ``model`` (robot, or robot plus object after the capture), J_R the slow task Jacobian.
    Compiled (:func:`design_model`): a study designs at every run's capture pose."""
    try:
        return design_model(model.p, model._check(q))
    except np.linalg.LinAlgError:
        raise KinematicsError("reference design model: singular J_R (straight arm) or H_FF") from None


@njit(cache=True, nogil=True)
def rigid_pose(p, q):
    """(H, J) at the locked joints of q (q_F = 0): the mass matrix and the task Jacobian."""
    n = q.size
    qr = q.copy()
    qr[5:] = 0.0
    zero = np.zeros(n)
    H = np.empty((n, n))
    k.mass_bias(p, qr, zero, H, np.empty(n))
    J = np.empty((5, n))
    k.task_jacobian(p, qr, zero, J, np.empty(5))
    return H, J


@njit(cache=True, nogil=True)
def design_model(p, q):
    """(A, B) of :func:`reference_design_model` from the packed robot ``p``; raises numpy's
    LinAlgError if J_R or H_FF is singular."""
    nf = q.size - 5
    H, J = rigid_pose(p, q)
    o = k.offsets(nf // 2)
    rhs = np.zeros((nf, 2 * nf + 5))
    for i in range(nf):
        rhs[i, i] = p[o[10] + i]  # K_FF (diagonal)
        rhs[i, nf + i] = p[o[11] + i]  # D_FF (diagonal)
    rhs[:, 2 * nf :] = H[5:, :5].copy() @ np.linalg.inv(J[:, :5].copy())
    drive = -np.linalg.solve(H[5:, 5:].copy(), rhs)
    A = np.zeros((2 * nf + 10, 2 * nf + 10))
    B = np.zeros((2 * nf + 10, 5))
    for i in range(nf):
        A[i, nf + i] = 1.0
    A[nf : 2 * nf, : 2 * nf] = drive[:, : 2 * nf]
    for i in range(5):
        A[2 * nf + i, 2 * nf + 5 + i] = 1.0
        B[2 * nf + 5 + i, i] = 1.0
    B[nf : 2 * nf] = drive[:, 2 * nf :]
    return A, B
