"""Computed-torque PD on the slow task state: a baseline, and the smallest complete law (the
template of docs/adding-a-controller.md)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..params import require
from .api import law
from .base import register
from .composite import Composite


@law
def computed_torque_pd(t, q, qd, z, M, Minv, Cp, a, J, Mr, Cpr, ar, e, ed, pdd, prm, tau, dz, work):
    """tau = M (p_d'' - Kd e' - Kp e) + C p_s'; prm = [Kp (5), Kd (5)]."""
    for i in range(5):
        s = 0.0
        for j in range(5):
            s += M[i, j] * (pdd[j] - prm[5 + j] * ed[j] - prm[j] * e[j])
        tau[i] = s + Cp[i]
    return True


@register
@dataclass(frozen=True)
class ComputedTorquePd(Composite):
    """kp : float  proportional gain [1/s^2]; kd : float  derivative gain [1/s]."""

    kind = "pd"
    law = computed_torque_pd

    kp: float = 100.0
    kd: float = 20.0
    lqr: bool = False

    def validate(self) -> None:
        require(self, ("kp", "kd"), lambda v: v >= 0, "a non-negative gain")

    def law_parameters(self, design) -> np.ndarray:
        return np.r_[np.full(5, self.kp), np.full(5, self.kd)]
