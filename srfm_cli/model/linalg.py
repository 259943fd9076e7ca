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
def inverse(A):
    """A^-1 of a small square matrix (a copy); raises nothing, returns (ok, Ainv)."""
    n = A.shape[0]
    W = A.copy()
    X = np.eye(n)
    ok = lu_solve_inplace(W, X)
    return ok, X
