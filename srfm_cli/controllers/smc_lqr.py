"""SMC-LQR: sliding mode with boundary layer (eqs 88-92) on the slow subsystem + LQR."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import ParameterError
from ..params import require
from . import layout as L
from .base import register
from .composite import Composite

BOUNDS = {"relative": L.BOUND_RELATIVE, "printed": L.BOUND_PRINTED}


@register
@dataclass(frozen=True)
class SmcLqr(Composite):
    """lambda_ : float  sliding-surface slope Lambda_i [1/s] (Table 3: 1)
    boundary_layer : float  eps_i [m/s, rad/s] (0.24)
    alpha : float  alpha_i of the switching gain (0.001)
    pi_bar, q2, r2 : float  uncertainty bounds of eq 91 (0.3, 1.8, 1.8)
    tau_max : float  tau_Rmax of eq 91 [N, N m] (not in the paper: 10 N m or less diverges; 100)
    gain_bound : "relative" (default) or "printed": the form of eq 91's bounds f*, g*
        (:func:`srfm_cli.controllers.laws.smc_switching_gain`); "printed" multiplies absolute
        norms as the paper prints it, g* ~ 1500 at the Table 2 pose against ~44
    """

    kind = "smc_lqr"
    slow_law = L.SLOW_SMC

    lambda_: float = 1.0
    boundary_layer: float = 0.24
    alpha: float = 0.001
    pi_bar: float = 0.3
    q2: float = 1.8
    r2: float = 1.8
    tau_max: float = 100.0
    gain_bound: str = "relative"

    def _validate_slow(self) -> None:
        require(self, ("lambda_", "boundary_layer", "tau_max"), lambda v: v > 0, "a positive number")
        require(self, ("alpha", "pi_bar", "q2", "r2"), lambda v: v >= 0, "a non-negative number")
        if self.gain_bound not in BOUNDS:
            raise ParameterError(f"gain_bound: expected 'relative' or 'printed', got {self.gain_bound!r}")

    def _fill_slow(self, cp: np.ndarray) -> None:
        cp[L.CP_LAMBDA : L.CP_LAMBDA + 5] = self.lambda_
        cp[L.CP_EPSB : L.CP_EPSB + 5] = self.boundary_layer
        cp[L.CP_ALPHA : L.CP_ALPHA + 5] = self.alpha
        cp[L.CP_PI] = self.pi_bar
        cp[L.CP_Q2] = self.q2
        cp[L.CP_R2] = self.r2
        cp[L.CP_TAUMAX] = self.tau_max
        cp[L.CP_BOUND] = BOUNDS[self.gain_bound]
