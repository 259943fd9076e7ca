"""What NMPC-LQR and SMC-LQR share: the slow-model choice and the fast LQR part."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import ParameterError
from ..model.split import fast_subsystem
from ..params import require
from . import layout as L
from .base import Controller, Design

SLOW_MODELS = {"rigid": L.MODEL_RIGID, "coupled": L.MODEL_COUPLED}


def lqr_weights(nf: int, q_deflection: float, q_rate: float, r_base: float, r_joint: float):
    """Q = blkdiag(q_deflection I_nf, q_rate I_nf), R = diag(r_base I_3, r_joint I_2)
    (Table 3: Q = 100 blkdiag(100 I, I), R = 0.1 blkdiag(I_3, 10 I_2))."""
    Q = np.diag(np.r_[np.full(nf, q_deflection), np.full(nf, q_rate)])
    R = np.diag(np.r_[np.full(3, r_base), np.full(2, r_joint)])
    return Q, R


def lqr_gain(design: Design, Q: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(K, P) of eqs 94-96 on the fast subsystem (A_FS, B_FS) at the design state, python-control."""
    import control  # imported here: it costs ~0.9 s per process (and worker) start

    A, B = fast_subsystem(design.model, design.q)
    K, P, _ = control.lqr(A, B, Q, R)
    return np.asarray(K), np.asarray(P)


@dataclass(frozen=True)
class Composite(Controller):
    """A slow law on the rigid subsystem plus LQR on the fast one (DESIGN 5).

    slow_model : "coupled" (default: the full model at the current deflection) or
        "rigid" (eq 50 as written)
    lqr : bool  Fast LQR part on or off
    lqr_q_deflection, lqr_q_rate : float  LQR state weights on fs1 and fs2 (Table 3: 1e4, 100)
    lqr_r_base, lqr_r_joint : float  LQR input weights on [Fx, Fy, tau_b] and [tau_1, tau_2] (0.1, 1.0)
    lqr_update : float  Period [s] at which the LQR gain is recomputed at the current
        configuration along the motion; 0 (default): only at the start and when control
        resumes after the blackout (DESIGN 5). Zero-order-hold samples restart at each update.
    """

    slow_model: str = "coupled"
    lqr: bool = True
    lqr_q_deflection: float = 1.0e4
    lqr_q_rate: float = 100.0
    lqr_r_base: float = 0.1
    lqr_r_joint: float = 1.0
    lqr_update: float = 0.0

    def _validate(self) -> None:
        if self.slow_model not in SLOW_MODELS:
            raise ParameterError(f"slow_model: expected 'coupled' or 'rigid', got {self.slow_model!r}")
        if not isinstance(self.lqr, bool):
            raise ParameterError(f"lqr: expected true or false, got {self.lqr!r}")
        require(self, ("lqr_q_deflection", "lqr_q_rate", "lqr_r_base", "lqr_r_joint"), lambda v: v > 0,
                "a positive weight")
        require(self, ("lqr_update",), lambda v: v >= 0, "a non-negative period [s]")
        self._validate_slow()

    def _validate_slow(self) -> None:
        """Subclasses check the slow law's parameters here."""

    @property
    def lqr_enabled(self) -> bool:
        return self.lqr

    def _fill(self, cp: np.ndarray, design: Design) -> None:
        cp[L.CP_MODEL] = SLOW_MODELS[self.slow_model]
        cp[L.CP_LQR] = 1.0 if self.lqr else 0.0
        if self.lqr:
            nf = 2 * design.model.modes
            Q, R = lqr_weights(nf, self.lqr_q_deflection, self.lqr_q_rate, self.lqr_r_base, self.lqr_r_joint)
            K, _ = lqr_gain(design, Q, R)
            cp[L.CP_KGAIN : L.CP_KGAIN + K.size] = K.ravel()
        self._fill_slow(cp)

    def _fill_slow(self, cp: np.ndarray) -> None:
        """Subclasses write the slow law's parameters here."""
