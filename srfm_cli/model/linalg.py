"""Small dense linear algebra for the compiled hot path (n <= 11), no LAPACK call overhead."""

from __future__ import annotations

import numpy as np

from .jit import njit_noref


@njit_noref
def lu_factor(A, piv):
    """A = P L U in place by Gaussian elimination with partial pivoting (real or complex A;
    row swaps in ``piv``). Returns False if A is singular."""
    n = A.shape[0]
    for col in range(n):
        p = col
        big = abs(A[col, col])
        for r in range(col + 1, n):
            if abs(A[r, col]) > big:
                big = abs(A[r, col])
                p = r
        piv[col] = p
        if not big > 0.0:
            return False
        if p != col:
            for j in range(n):
                A[col, j], A[p, j] = A[p, j], A[col, j]
        inv = 1.0 / A[col, col]
        for r in range(col + 1, n):
            f = A[r, col] * inv
            A[r, col] = f
            if f != 0.0:
                for j in range(col + 1, n):
                    A[r, j] -= f * A[col, j]
    return True


@njit_noref
def lu_solve(A, piv, b):
    """Solve A x = b in place (b becomes x) with the factor of :func:`lu_factor`."""
    n = A.shape[0]
    for i in range(n):
        p = piv[i]
        if p != i:
            b[i], b[p] = b[p], b[i]
    for i in range(n):
        t = b[i]
        for k in range(i):
            t -= A[i, k] * b[k]
        b[i] = t
    for i in range(n - 1, -1, -1):
        t = b[i]
        for k in range(i + 1, n):
            t -= A[i, k] * b[k]
        b[i] = t / A[i, i]


@njit_noref
def cholesky_factor(A):
    """A = L L^T in place: L's strict lower triangle below the diagonal, the reciprocals 1 / L_ii
    on it (the solves multiply by them: at this size division latency, not arithmetic, is what
    costs), the strict upper triangle left as it was. Returns False when A is not positive definite."""
    n = A.shape[0]
    for j in range(n):
        s = A[j, j]
        for k in range(j):
            s -= A[j, k] * A[j, k]
        if not s > 0.0:
            return False
        r = 1.0 / np.sqrt(s)
        A[j, j] = r
        for i in range(j + 1, n):
            t = A[i, j]
            for k in range(j):
                t -= A[i, k] * A[j, k]
            A[i, j] = t * r
    return True


@njit_noref
def cholesky_solve_factored(L, B):
    """Solve L L^T X = B in place (B is 2-D, one column per right-hand side), L from
    :func:`cholesky_factor`."""
    cholesky_forward(L, B)
    n = L.shape[0]
    m = B.shape[1]
    for i in range(n - 1, -1, -1):
        r = L[i, i]
        for c in range(m):
            t = B[i, c]
            for k in range(i + 1, n):
                t -= L[k, i] * B[k, c]
            B[i, c] = t * r


@njit_noref
def cholesky_forward(L, B):
    """B <- L^-1 B in place (forward substitution; B is 2-D, one column per right-hand side),
    L from :func:`cholesky_factor`."""
    n = L.shape[0]
    m = B.shape[1]
    for i in range(n):
        r = L[i, i]
        for c in range(m):
            t = B[i, c]
            for k in range(i):
                t -= L[i, k] * B[k, c]
            B[i, c] = t * r


@njit_noref
def cholesky_solve_vector(L, b, x):
    """Solve L L^T x = b for one right-hand side (b and x 1-D; they may be the same array), L
    from :func:`cholesky_factor`."""
    n = L.shape[0]
    for i in range(n):
        t = b[i]
        for k in range(i):
            t -= L[i, k] * x[k]
        x[i] = t * L[i, i]
    for i in range(n - 1, -1, -1):
        t = x[i]
        for k in range(i + 1, n):
            t -= L[k, i] * x[k]
        x[i] = t * L[i, i]


@njit_noref
def cholesky_solve(A, b, x):
    """Solve A x = b for symmetric positive definite A (A is overwritten by its factor, see
    :func:`cholesky_factor`). Returns False when A is not positive definite."""
    if not cholesky_factor(A):
        return False
    cholesky_solve_vector(A, b, x)
    return True


@njit_noref
def _tridiagonalise(S, A, d, e):
    """Householder reduction of symmetric S to tridiagonal form: diagonal d, off-diagonal
    e[i] (coupling i and i + 1, e[n-1] = 0); A [n x n] scratch."""
    n = S.shape[0]
    for i in range(n):
        for j in range(n):
            A[i, j] = S[i, j]
    for kk in range(n - 2):
        # reflect the column below the diagonal onto its first entry
        sigma = 0.0
        for i in range(kk + 1, n):
            sigma += A[i, kk] * A[i, kk]
        d[kk] = A[kk, kk]
        if sigma == 0.0:
            e[kk] = 0.0
            continue
        x0 = A[kk + 1, kk]
        alpha = -np.sqrt(sigma) if x0 >= 0.0 else np.sqrt(sigma)
        e[kk] = alpha
        # v = x - alpha e1 (kept in column kk), P = I - beta v v^T
        A[kk + 1, kk] = x0 - alpha
        beta = 1.0 / (sigma - x0 * alpha)
        # p = beta A v, w = p - (beta/2)(v^T p) v, A <- A - v w^T - w v^T (trailing block)
        vp = 0.0
        for i in range(kk + 1, n):
            s = 0.0
            for j in range(kk + 1, n):
                s += A[i, j] * A[j, kk]
            d[i] = beta * s  # p, kept in d's tail until d[i] is set
            vp += A[i, kk] * d[i]
        half = 0.5 * beta * vp
        for i in range(kk + 1, n):
            d[i] -= half * A[i, kk]
        for i in range(kk + 1, n):
            for j in range(kk + 1, n):
                A[i, j] -= A[i, kk] * d[j] + d[i] * A[j, kk]
    if n >= 2:
        d[n - 2] = A[n - 2, n - 2]
        e[n - 2] = A[n - 1, n - 2]
    d[n - 1] = A[n - 1, n - 1]
    e[n - 1] = 0.0


@njit_noref
def _extreme_root(d, e, lam):
    """Newton's method on the characteristic polynomial of the symmetric tridiagonal (d, e)
    from ``lam``, left of every eigenvalue (it converges to the smallest) or right of every
    eigenvalue (the largest): from outside, the Newton iterates of a real-rooted polynomial move
    monotonically to its nearest root, so the iteration needs no safeguard; it stops when the
    step changes direction or falls below round-off."""
    n = d.shape[0]
    direction = 0.0
    for _iteration in range(200):
        p0, p1 = 1.0, d[0] - lam
        q0, q1 = 0.0, -1.0
        for i in range(1, n):
            e2 = e[i - 1] * e[i - 1]
            p2 = (d[i] - lam) * p1 - e2 * p0
            q2 = (d[i] - lam) * q1 - p1 - e2 * q0
            p0, p1 = p1, p2
            q0, q1 = q1, q2
        if q1 == 0.0:
            break
        step = -p1 / q1
        if direction == 0.0:
            direction = 1.0 if step > 0.0 else -1.0
        if not step * direction > 0.0:  # round-off has stopped it
            break
        lam += step
        if abs(step) <= 4e-16 * max(abs(lam), 1e-300):
            break
    return lam


@njit_noref
def spd_min_eigenvalue_ws(S, A, d, e):
    """Smallest eigenvalue of a small symmetric positive semi-definite matrix S: Householder
    reduction to tridiagonal form, then Newton's method on its characteristic polynomial
    (three-term recurrences for the value and the derivative) from 0, see :func:`_extreme_root`.
    A [n x n], d, e [n] scratch. 0.8 us for 5 x 5 (cyclic Jacobi: 3.1 us, tridiagonal QL: 1.2 us)."""
    _tridiagonalise(S, A, d, e)
    return _extreme_root(d, e, 0.0)  # 0 is left of every eigenvalue of a positive semi-definite S


@njit_noref
def sym_max_eigenvalue_ws(S, A, d, e):
    """Largest eigenvalue of a small symmetric matrix S, as :func:`spd_min_eigenvalue_ws` from a
    Gershgorin bound of the tridiagonal form (right of every eigenvalue)."""
    n = S.shape[0]
    _tridiagonalise(S, A, d, e)
    bound = 0.0
    for i in range(n):
        r = d[i] + abs(e[i]) + (abs(e[i - 1]) if i > 0 else 0.0)
        if i == 0 or r > bound:
            bound = r
    return _extreme_root(d, e, bound + 1e-12 * abs(bound) + 1e-300)
