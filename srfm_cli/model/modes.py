"""Clamped-free (cantilever) assumed modes of an Euler-Bernoulli beam, eqs 9-10.

psi_j(x) = cosh(b x/L) - cos(b x/L) - gamma_j (sinh(b x/L) - sin(b x/L)),
gamma_j = (cosh b + cos b) / (sinh b + sin b), 1 + cosh(b) cos(b) = 0.

With this normalisation int_0^L psi_j^2 dx = L, psi_j(L) = 2 (-1)^(j+1), and the
modes are orthogonal in both mass and stiffness, so the modal stiffness is
K_jj = EI (beta_j / L)^4 L.
"""

from __future__ import annotations

import math
from functools import cache, lru_cache

import numpy as np

#: Gauss-Legendre points used for the beam integrals; the integrands are smooth
#: (polynomial times hyperbolic/trigonometric of argument <= 7.9), and 64 points
#: reproduce them to round-off (checked in tests against 128 points).
QUADRATURE_POINTS = 64


@cache
def cantilever_roots(n: int) -> tuple[float, ...]:
    """The first ``n`` roots beta_j of 1 + cosh(beta) cos(beta) = 0 [-].

    Solved as cos(beta) + 1/cosh(beta) = 0 (the same roots, without cosh's growth) by
    bisection on [(2j - 1) pi/2 - 1, (2j - 1) pi/2 + 1], which holds exactly one root, down to
    adjacent doubles. Bisection rather than scipy.optimize.brentq: importing scipy.optimize
    costs ~0.6 s per process, more than a short study's runs take (tests compare with brentq)."""
    roots = []
    for j in range(1, n + 1):
        centre = (2 * j - 1) * math.pi / 2
        lo, hi = centre - 1.0, centre + 1.0
        f_lo = _frequency_equation(lo)
        while True:
            mid = 0.5 * (lo + hi)
            if mid in (lo, hi):
                break
            f_mid = _frequency_equation(mid)
            if f_mid == 0.0:
                lo = hi = mid
                break
            if (f_mid > 0.0) == (f_lo > 0.0):
                lo, f_lo = mid, f_mid
            else:
                hi = mid
        roots.append(lo if abs(_frequency_equation(lo)) <= abs(_frequency_equation(hi)) else hi)
    return tuple(roots)


def _frequency_equation(beta: float) -> float:
    return math.cos(beta) + 1.0 / math.cosh(beta)


def _gamma(beta: np.ndarray) -> np.ndarray:
    return (np.cosh(beta) + np.cos(beta)) / (np.sinh(beta) + np.sin(beta))


def mode_shapes(xi: np.ndarray, n: int, derivative: int = 0) -> np.ndarray:
    """Mode shapes psi_j or their derivatives d^k psi_j / d xi^k at xi = x / L.

    Returns an array of shape (n, len(xi)); derivatives are with respect to the
    dimensionless coordinate xi (divide by L^k for d/dx^k).
    """
    xi = np.atleast_1d(np.asarray(xi, dtype=float))
    beta = np.array(cantilever_roots(n))[:, None]
    g = _gamma(beta)
    z = beta * xi[None, :]
    k = derivative % 4
    ch, sh, c, s = np.cosh(z), np.sinh(z), np.cos(z), np.sin(z)
    # k-th derivative in z: hyperbolic pair alternates, -cos and sin cycle with period 4
    hyp_even, hyp_odd = (ch, sh) if k % 2 == 0 else (sh, ch)
    minus_cos = (-c, s, c, -s)[k]
    plus_sin = (s, c, -s, -c)[k]
    return beta**derivative * (hyp_even + minus_cos - g * (hyp_odd - plus_sin))


def beam_basis(x: np.ndarray, length: float, n: int) -> np.ndarray:
    """Basis b(x) = [1, x, psi_1(x), ..., psi_n(x)] of a beam's point positions, shape (n+2, len(x))."""
    x = np.atleast_1d(np.asarray(x, dtype=float))
    return np.vstack([np.ones_like(x), x, mode_shapes(x / length, n)])


def beam_gram(length: float, mass: float, n: int, points: int = QUADRATURE_POINTS) -> np.ndarray:
    """Mass-weighted Gram matrix M_kl = rho int_0^L b_k b_l dx of the beam basis [kg, kg m, kg m^2]."""
    return _beam_gram(float(length), float(mass), int(n), int(points)).copy()


@lru_cache(maxsize=256)
def _beam_gram(length: float, mass: float, n: int, points: int) -> np.ndarray:
    xg, wg = _gauss_legendre(points)
    x = 0.5 * length * (xg + 1.0)
    w = 0.5 * length * wg * (mass / length)
    b = beam_basis(x, length, n)
    return (b * w) @ b.T


@cache
def _gauss_legendre(points: int) -> tuple[np.ndarray, np.ndarray]:
    # the nodes come from an eigenvalue problem (~4 ms for 64 points): once per process, not
    # once per run (every delta scales the beam masses, so every run packs its own Gram matrix)
    xg, wg = np.polynomial.legendre.leggauss(points)
    xg.flags.writeable = wg.flags.writeable = False
    return xg, wg


def modal_stiffness(ei: float, length: float, n: int) -> np.ndarray:
    """Diagonal modal stiffness K_jj = EI (beta_j / L)^4 L [N/m] (eq 17 with orthogonal modes)."""
    return _modal_stiffness(float(ei), float(length), int(n)).copy()


@lru_cache(maxsize=256)
def _modal_stiffness(ei: float, length: float, n: int) -> np.ndarray:
    # (cached: a study's draws scale the masses, not EI, and every run packs four robots)
    beta = np.array(cantilever_roots(n))
    out = ei * (beta / length) ** 4 * length
    out.setflags(write=False)
    return out


def clamped_frequencies(ei: float, mass: float, length: float, n: int) -> np.ndarray:
    """Natural frequencies of a clamped-free beam without tip masses [rad/s]."""
    beta = np.array(cantilever_roots(n))
    rho = mass / length
    return (beta / length) ** 2 * np.sqrt(ei / rho)
