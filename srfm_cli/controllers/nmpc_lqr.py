"""NMPC-LQR: one-step-ahead NMPC (eqs 59-65, 77) on the slow subsystem + LQR on the fast one."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..params import require
from . import layout as L
from .base import register
from .composite import Composite


@register
@dataclass(frozen=True)
class NmpcLqr(Composite):
    """horizon : float  prediction horizon Ts [s] (Table 3: 0.01)
    qp : float  state weight, Qp = qp I (1e5)
    rp : float  input weight, Rp = rp I (1e-7)
    """

    kind = "nmpc_lqr"
    slow_law = L.SLOW_NMPC

    horizon: float = 0.01
    qp: float = 1.0e5
    rp: float = 1.0e-7

    def _validate_slow(self) -> None:
        require(self, ("horizon",), lambda v: v > 0, "a positive time [s]")
        require(self, ("qp",), lambda v: v > 0, "a positive weight")
        require(self, ("rp",), lambda v: v >= 0, "a non-negative weight")

    def _fill_slow(self, cp: np.ndarray) -> None:
        cp[L.CP_TS] = self.horizon
        cp[L.CP_QP : L.CP_QP + 5] = self.qp
        cp[L.CP_RP : L.CP_RP + 5] = self.rp
