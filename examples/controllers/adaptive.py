"""Adaptive computed torque: the robot's inertia scale and the payload's mass as estimated states.

A plug-in controller of srfm (docs/adding-a-controller.md). The uncertain parameters are
theta = [d_sigma, d_m]: the task-space model the law inverts is

    M_hat = (1 + d_sigma) M + d_m J_e^T [0 I],     C_hat p' = (1 + d_sigma) C p'

with M, C p' the nominal slow model (robot and the captured object as the nominal model knows
them) and J_e = J[3:5] the end-effector rows of the task Jacobian: a point mass d_m at the
end-effector adds d_m J_e^T p_e'' to the five inputs and nothing to C p' in these coordinates.
All of the robot's masses and inertias scaled by 1 + delta (srfm's uncertainty) is d_sigma = delta
exactly for the rigid model, and an object of unknown mass is d_m.

With the sliding variable s = e' + Lambda e and v = p_ref'' - Lambda e' - K s, the input is
tau = M_hat v + C_hat p' = Y(v) [1 + d_sigma, d_m] with the regressor Y = [M v + C p', J_e^T v_e],
and with the true model M_true (p'' - v) = Y theta_tilde: s' = -K s + M_true^-1 Y theta_tilde.
M = H_eff J^-1 is not symmetric, but Lambda = J^-T H_eff J^-1 (the task-space inertia) is, and
Lambda M^-1 = J^-T: with V = s^T Lambda s / 2 + theta_tilde^T Gamma^-1 theta_tilde / 2 the
gradient law theta_hat' = -Gamma Y^T J^-1 s (the regressor against the joint-rate form of s)
gives V' = -s^T Lambda K s for a constant Lambda (the slowly varying Lambda of a moving arm
adds s^T Lambda' s / 2, which this law neglects). d_sigma is kept above -0.9 (projection). The
estimates start at zero (the nominal model) and carry over the capture.
"""

from __future__ import annotations

from dataclasses import dataclass

from srfm_cli.api import Composite, law


@law
def adaptive_computed_torque(t, q, qd, z, M, Minv, Cp, a, J, Mr, Cpr, ar, e, ed, pdd, prm, tau, dz, work):
    lam, k, g_sigma, g_mass = prm[0], prm[1], prm[2], prm[3]
    s = work[0][0]
    v = work[0][1]
    y0 = work[0][2]  # the regressor's columns: d tau / d d_sigma and d tau / d d_m
    y1 = work[0][3]
    r = work[0][4]
    for i in range(5):
        s[i] = ed[i] + lam * e[i]
        v[i] = pdd[i] - lam * ed[i] - k * s[i]
    for i in range(5):
        acc = Cp[i]
        for j in range(5):
            acc += M[i, j] * v[j]
        y0[i] = acc
        y1[i] = J[3, i] * v[3] + J[4, i] * v[4]
        tau[i] = (1.0 + z[0]) * acc + z[1] * y1[i]
    # r = J^-1 s, the joint-rate form of s (J = [[I, 0], [A, B]]: J^-1 = [[I, 0], [-B^-1 A, B^-1]])
    for i in range(3):
        r[i] = s[i]
    b3 = s[3] - (J[3, 0] * s[0] + J[3, 1] * s[1] + J[3, 2] * s[2])
    b4 = s[4] - (J[4, 0] * s[0] + J[4, 1] * s[1] + J[4, 2] * s[2])
    det = J[3, 3] * J[4, 4] - J[3, 4] * J[4, 3]
    r[3] = (J[4, 4] * b3 - J[3, 4] * b4) / det
    r[4] = (J[3, 3] * b4 - J[4, 3] * b3) / det
    d0 = 0.0
    d1 = 0.0
    for i in range(5):
        d0 += y0[i] * r[i]
        d1 += y1[i] * r[i]
    dz[0] = -g_sigma * d0
    dz[1] = -g_mass * d1
    if z[0] <= -0.9 and dz[0] < 0.0:  # projection: the model's scale stays positive
        dz[0] = 0.0
    return True


@dataclass(frozen=True)
class AdaptiveComputedTorque(Composite):
    """lambda_ : float  sliding-surface slope Lambda [1/s]
    k : float  feedback gain K on the sliding variable [1/s]
    gamma : [float, float]  adaptation gains Gamma of d_sigma [1/J] and of d_m [kg^2/J]
        ((1 + d_sigma) Y_0^T J^-1 s and d_m Y_1^T J^-1 s are powers [W])
    """

    lambda_: float = 1.0
    k: float = 5.0
    gamma: tuple[float, float] = (10.0, 100.0)

    law = adaptive_computed_torque
    law_states = 2
    state_names = ("d_sigma", "d_mass")

    def validate(self) -> None:
        if not self.lambda_ > 0:
            raise ValueError(f"lambda_: expected a positive slope [1/s], got {self.lambda_!r}")
        if not self.k > 0:
            raise ValueError(f"k: expected a positive gain [1/s], got {self.k!r}")
        if not all(g >= 0 for g in self.gamma):
            raise ValueError(f"gamma: expected non-negative adaptation gains, got {list(self.gamma)!r}")
