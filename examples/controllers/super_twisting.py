"""Super-twisting (second-order) sliding mode on the slow task state, with its integral states.

A plug-in controller of srfm (docs/adding-a-controller.md). With the sliding variable
sigma = e' + Lambda e and tau = M tau* + ... (the nominal slow model inverted as the built-in SMC
does), the closed loop is sigma' = -k1 phi(sigma) + w + d, w' = -k2 sgn(sigma): the
super-twisting algorithm, which brings sigma (and sigma') to zero in finite time against a
disturbance d of bounded rate |d'| <= L for large enough gains (a common choice: k2 = 1.1 L,
k1 = 1.5 sqrt(L)), without switching the input itself: the discontinuity is in w', so the input is
continuous.

phi(sigma) = |sigma|^(1/2) sgn(sigma); ``boundary`` > 0 replaces sgn(x) by x / (|x| + boundary)
(a continuous approximation that an adaptive-step integrator can follow; 0: the exact sign,
for a zero-order hold or a fixed-step test). The integral states w (5) start at zero and carry
over the capture.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from srfm_cli.api import Composite, law


@law
def super_twisting(t, q, qd, z, M, Minv, Cp, a, J, Mr, Cpr, ar, e, ed, pdd, prm, tau, dz, work):
    lam, eps = prm[0], prm[11]
    ts = work[0][0]
    for i in range(5):
        sigma = ed[i] + lam * e[i]
        mag = abs(sigma)
        if eps > 0.0:
            sg = sigma / (mag + eps)
        else:
            sg = 1.0 if sigma > 0.0 else (-1.0 if sigma < 0.0 else 0.0)
        phi = math.sqrt(mag) * sg
        ts[i] = pdd[i] - lam * ed[i] + a[i] - prm[1 + i] * phi + z[i]
        dz[i] = -prm[6 + i] * sg
    for i in range(5):
        acc = 0.0
        for j in range(5):
            acc += M[i, j] * ts[j]
        tau[i] = acc
    return True


@dataclass(frozen=True)
class SuperTwisting(Composite):
    """lambda_ : float  sliding-surface slope Lambda [1/s]
    k1 : [five floats]  gains of |sigma|^(1/2) sgn(sigma) [(m/s)^(1/2)/s, per axis xb, yb, theta0, xe, ye]
    k2 : [five floats]  gains of the integral w' = -k2 sgn(sigma) [m/s^3]
    boundary : float  width of the continuous sign [m/s, rad/s] (0: the exact sign)
    """

    lambda_: float = 1.0
    k1: tuple[float, ...] = (1.0, 1.0, 1.0, 1.0, 1.0)
    k2: tuple[float, ...] = (0.5, 0.5, 0.5, 0.5, 0.5)
    boundary: float = 1.0e-3

    law = super_twisting
    law_states = 5
    state_names = ("w_xb", "w_yb", "w_theta0", "w_xe", "w_ye")

    def validate(self) -> None:
        if not self.lambda_ > 0:
            raise ValueError(f"lambda_: expected a positive slope [1/s], got {self.lambda_!r}")
        if not all(k >= 0 for k in (*self.k1, *self.k2)):
            raise ValueError("k1, k2: expected non-negative gains")
        if not self.boundary >= 0:
            raise ValueError(f"boundary: expected a width >= 0, got {self.boundary!r}")
