"""Computed-torque PD on the slow task state: a baseline, and the template for a new controller
(one module: a parameter dataclass, its compiled law in :mod:`laws`, an id in :mod:`layout`)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..params import require
from . import layout as L
from .base import register
from .composite import Composite


@register
@dataclass(frozen=True)
class ComputedTorquePd(Composite):
    """kp : float  proportional gain [1/s^2]; kd : float  derivative gain [1/s]."""

    kind = "pd"
    slow_law = L.SLOW_PD

    kp: float = 100.0
    kd: float = 20.0
    lqr: bool = False

    def _validate_slow(self) -> None:
        require(self, ("kp", "kd"), lambda v: v >= 0, "a non-negative gain")

    def _fill_slow(self, cp: np.ndarray) -> None:
        cp[L.CP_KP : L.CP_KP + 5] = self.kp
        cp[L.CP_KD : L.CP_KD + 5] = self.kd
