"""Small dense linear algebra for the compiled hot path (n <= 11), no LAPACK call overhead."""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def lu_solve_inplace(A, B):
    """Solve A X = B by Gaussian elimination with partial pivoting; A and B are overwritten,
    X is returned in B (B is 2-D, one column per right-hand side). Returns False if singular."""
    n = A.shape[0]
    m = B.shape[1]
    for col in range(n):
        piv = col
        big = abs(A[col, col])
        for r in range(col + 1, n):
            if abs(A[r, col]) > big:
                big = abs(A[r, col])
                piv = r
        if not big > 1e-300:
            return False
        if piv != col:
            for j in range(n):
                A[col, j], A[piv, j] = A[piv, j], A[col, j]
            for j in range(m):
                B[col, j], B[piv, j] = B[piv, j], B[col, j]
        d = A[col, col]
        for r in range(col + 1, n):
            f = A[r, col] / d
            if f != 0.0:
                for j in range(col, n):
                    A[r, j] -= f * A[col, j]
                for j in range(m):
                    B[r, j] -= f * B[col, j]
    for col in range(n - 1, -1, -1):
        for j in range(m):
            t = B[col, j]
            for k in range(col + 1, n):
                t -= A[col, k] * B[k, j]
            B[col, j] = t / A[col, col]
    return True


@njit(cache=True)
def symmetric_eig_extremes(S):
    """(smallest, largest) eigenvalue of a small symmetric matrix by cyclic Jacobi rotations
    (converged to round-off; no LAPACK call in the hot path)."""
    n = S.shape[0]
    A = S.copy()
    for _sweep in range(50):
        off = 0.0
        diag = 0.0
        for i in range(n):
            diag += A[i, i] * A[i, i]
            for j in range(i + 1, n):
                off += A[i, j] * A[i, j]
        if off <= 1e-32 * diag:
            break
        for pi in range(n - 1):
            for qi in range(pi + 1, n):
                apq = A[pi, qi]
                if apq == 0.0:
                    continue
                theta = (A[qi, qi] - A[pi, pi]) / (2.0 * apq)
                t = (1.0 if theta >= 0 else -1.0) / (abs(theta) + np.sqrt(theta * theta + 1.0))
                c = 1.0 / np.sqrt(t * t + 1.0)
                s = t * c
                for r in range(n):
                    arp = A[r, pi]
                    arq = A[r, qi]
                    A[r, pi] = c * arp - s * arq
                    A[r, qi] = s * arp + c * arq
                for r in range(n):
                    apr = A[pi, r]
                    aqr = A[qi, r]
                    A[pi, r] = c * apr - s * aqr
                    A[qi, r] = s * apr + c * aqr
    lo = A[0, 0]
    hi = A[0, 0]
    for i in range(1, n):
        lo = min(lo, A[i, i])
        hi = max(hi, A[i, i])
    return lo, hi
