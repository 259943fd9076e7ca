"""SMC-LQR: sliding mode with boundary layer (eqs 88-92) on the slow subsystem + LQR."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import ParameterError
from ..model.jit import njit_noref
from ..model.linalg import spd_min_eigenvalue_ws, sym_max_eigenvalue_ws
from ..params import require
from .api import law
from .base import register
from .composite import Composite

BOUND_RELATIVE = 0  # eq 91 bounds in relative (dimensionless) form
BOUND_PRINTED = 1  # eq 91 bounds as printed: products of absolute norms
BOUNDS = {"relative": BOUND_RELATIVE, "printed": BOUND_PRINTED}

# the packed parameters: Lambda (5), eps_b (5), alpha (5), then the scalars of eq 91
P_LAMBDA, P_EPSB, P_ALPHA, P_PI, P_Q2, P_R2, P_TAUMAX, P_BOUND = 0, 5, 10, 15, 16, 17, 18, 19


@njit_noref
def smc_switching_gain(prm, M, a, Cp, kgain, MtM, eA, ed, ee):
    """k_i = f* + g* + alpha_i into ``kgain`` from the uncertainty bounds of eq 91, in one of two
    forms (``prm[P_BOUND]``).

    With tau = M_O tau*, the acceleration is p'' = tau* + f + g, f = -M^-1 C p_s' - p_d'',
    g = (M^-1 M_O - I) tau*.

    * relative (the default): stating the uncertainty as ||M_O^-1 dM|| <= pi,
      ||M^-1 M_O|| <= r2 and ||C p_s'|| <= q2 ||C_O p_s'|| gives

          f* = (q2 r2 + 1) ||M_O^-1 C_O p_s'||      (bound on |f - f_hat|)
          g* = r2 pi ||M_O^-1|| tau_max             (||tau*|| <= ||M_O^-1|| tau_max)

    * printed: eq 91 multiplies absolute norms (||dM|| <= pi ||M_O||, ||M^-1|| <= r2 ||M_O^-1||,
      ||C|| <= q2 ||C_O||; the vector C_O p_s' stands for ||C_O|| ||p_s'||, and the printed g*'s
      q2 and triple M_O^-1 are read as the chain ||M^-1|| ||dM|| ||tau*||):

          f* = (q2 r2 + 1) ||M_O^-1|| ||C_O p_s'||
          g* = r2 pi ||M_O^-1|| ||M_O|| ||M_O^-1|| tau_max

      For this robot (cond(M_O) ~ 35 at the Table 2 pose) that raises g* 35-fold to ~1500 and
      puts the boundary-layer pole near -6e3 1/s; the relative form gives g* ~ 44 (pole -182).

    Spectral norms. ``a`` = M_O^-1 C_O p_s', ``Cp`` = C_O p_s'; ``MtM``, ``eA`` [5 x 5], ``ed``,
    ``ee`` [5] scratch.
    """
    for i in range(5):
        for j in range(i, 5):
            s = 0.0
            for kk in range(5):
                s += M[kk, i] * M[kk, j]
            MtM[i, j] = s
            MtM[j, i] = s
    lam_min = spd_min_eigenvalue_ws(MtM, eA, ed, ee)
    nMinv = 1.0 / np.sqrt(lam_min)
    gstar = prm[P_R2] * prm[P_PI] * nMinv * prm[P_TAUMAX]
    na = 0.0
    if int(prm[P_BOUND]) == BOUND_PRINTED:
        nM = np.sqrt(sym_max_eigenvalue_ws(MtM, eA, ed, ee))
        gstar *= nM * nMinv
        for i in range(5):
            na += Cp[i] * Cp[i]
        fstar = (prm[P_Q2] * prm[P_R2] + 1.0) * nMinv * np.sqrt(na)
    else:
        for i in range(5):
            na += a[i] * a[i]
        fstar = (prm[P_Q2] * prm[P_R2] + 1.0) * np.sqrt(na)
    for i in range(5):
        kgain[i] = fstar + gstar + prm[P_ALPHA + i]


@law
def smc(t, q, qd, z, M, Minv, Cp, a, J, Mr, Cpr, ar, e, ed, pdd, prm, tau, dz, work):
    """Sliding mode with boundary layer (eqs 88-92, derived as in docs/model.md):
    sigma = e' + Lambda e, tau* = p_d'' - Lambda e' + M^-1 C p_s' - k sat(sigma / eps_b),
    tau = M tau*, with the switching gains k of :func:`smc_switching_gain`.

    Eq 91 bounds the uncertainty of the rigid model M_ORR, C_ORR (eq 76): the gains come from the
    rigid nominal model (``rigid_model``) whatever model the law inverts (the coupled model's
    effective inertia has a near-null direction, sigma_min ~ 4e-3 at the Table 2 pose)."""
    kgain = work[2][0]
    ts = work[2][1]
    smc_switching_gain(prm, Mr, ar, Cpr, kgain, work[0], work[1], work[2][2], work[2][3])
    for i in range(5):
        lam = prm[P_LAMBDA + i]
        sigma = ed[i] + lam * e[i]
        x = sigma / prm[P_EPSB + i]
        sat = min(1.0, max(-1.0, x))
        ts[i] = pdd[i] - lam * ed[i] + a[i] - kgain[i] * sat
    for i in range(5):
        s = 0.0
        for j in range(5):
            s += M[i, j] * ts[j]
        tau[i] = s
    return True


@register
@dataclass(frozen=True)
class SmcLqr(Composite):
    """lambda_ : float  sliding-surface slope Lambda_i [1/s] (Table 3: 1)
    boundary_layer : float  eps_i [m/s, rad/s] (0.24)
    alpha : float  alpha_i of the switching gain (0.001)
    pi_bar, q2, r2 : float  uncertainty bounds of eq 91 (0.3, 1.8, 1.8)
    tau_max : float  tau_Rmax of eq 91 [N, N m] (not in the paper: 10 N m or less diverges; 100)
    gain_bound : "relative" (default) or "printed": the form of eq 91's bounds f*, g*
        (:func:`smc_switching_gain`); "printed" multiplies absolute norms as the paper prints
        it, g* ~ 1500 at the Table 2 pose against ~44
    """

    kind = "smc_lqr"
    law = smc
    rigid_model = True

    lambda_: float = 1.0
    boundary_layer: float = 0.24
    alpha: float = 0.001
    pi_bar: float = 0.3
    q2: float = 1.8
    r2: float = 1.8
    tau_max: float = 100.0
    gain_bound: str = "relative"

    def validate(self) -> None:
        require(self, ("lambda_", "boundary_layer", "tau_max"), lambda v: v > 0, "a positive number")
        require(self, ("alpha", "pi_bar", "q2", "r2"), lambda v: v >= 0, "a non-negative number")
        if self.gain_bound not in BOUNDS:
            raise ParameterError(f"gain_bound: expected 'relative' or 'printed', got {self.gain_bound!r}")

    def law_parameters(self, design) -> np.ndarray:
        return np.array([*(self.lambda_,) * 5, *(self.boundary_layer,) * 5, *(self.alpha,) * 5, self.pi_bar, self.q2,
                         self.r2, self.tau_max, BOUNDS[self.gain_bound]], dtype=float)
