"""NMPC-LQR: one-step-ahead NMPC (eqs 59-65, 77) on the slow subsystem + LQR on the fast one."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..model.linalg import cholesky_factor, cholesky_solve_vector
from ..params import require
from .api import law
from .base import register
from .composite import Composite


@law
def nmpc(t, q, qd, z, M, Minv, Cp, a, J, Mr, Cpr, ar, e, ed, pdd, prm, tau, dz, work):
    """One-step-ahead NMPC, closed form of eqs 65/77 (docs/model.md):
    G = (Ts^2/2) M^-1, w = e + Ts e' - (Ts^2/2)(M^-1 C p_s' + p_d''),
    tau = -(G^T Qp G + Rp)^-1 G^T Qp w (a symmetric positive definite system, by Cholesky).
    prm = [Ts, Qp diagonal (5), Rp diagonal (5)]. False if the system is singular."""
    Ts = prm[0]
    h = 0.5 * Ts * Ts
    A = work[0]
    w = work[1][0]
    b = work[1][1]
    for i in range(5):
        w[i] = e[i] + Ts * ed[i] - h * (a[i] + pdd[i])
    for i in range(5):
        for j in range(i, 5):
            s = 0.0
            for kk in range(5):
                s += Minv[kk, i] * prm[1 + kk] * Minv[kk, j]
            A[i, j] = h * h * s
            A[j, i] = h * h * s
        A[i, i] += prm[6 + i]
        s = 0.0
        for kk in range(5):
            s += Minv[kk, i] * prm[1 + kk] * w[kk]
        b[i] = -h * s
    if not cholesky_factor(A):
        return False
    cholesky_solve_vector(A, b, tau)
    return True


@register
@dataclass(frozen=True)
class NmpcLqr(Composite):
    """horizon : float  prediction horizon Ts [s] (Table 3: 0.01)
    qp : float  state weight, Qp = qp I (1e5)
    rp : float  input weight, Rp = rp I (1e-7)
    """

    kind = "nmpc_lqr"
    law = nmpc
    inverse_model = True

    horizon: float = 0.01
    qp: float = 1.0e5
    rp: float = 1.0e-7

    def validate(self) -> None:
        require(self, ("horizon",), lambda v: v > 0, "a positive time [s]")
        require(self, ("qp",), lambda v: v > 0, "a positive weight")
        require(self, ("rp",), lambda v: v >= 0, "a non-negative weight")

    def law_parameters(self, design) -> np.ndarray:
        return np.array([self.horizon, *(self.qp,) * 5, *(self.rp,) * 5], dtype=float)
