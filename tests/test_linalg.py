"""The hot path's small dense linear algebra against LAPACK (numpy): the control laws' gains and
solves rest on these, so they must agree to round-off, and fail cleanly on bad input."""

import numpy as np
import pytest

from srfm_cli.model.linalg import (
    cholesky_factor,
    cholesky_solve,
    cholesky_solve_factored,
    spd_min_eigenvalue_ws,
)


@pytest.mark.parametrize("n", [1, 2, 5, 7])
def test_smallest_eigenvalue_of_spd_matches_lapack(n):
    # the SMC gain's ||M_O^-1||^2 = 1 / lambda_min(M^T M): Newton on the characteristic
    # polynomial, to round-off of the largest eigenvalue (what LAPACK itself guarantees)
    rng = np.random.default_rng(10 + n)
    for _ in range(200):
        X = rng.normal(size=(n, n)) * 10.0 ** rng.uniform(-2, 2, size=n)
        S = X.T @ X
        lam = spd_min_eigenvalue_ws(S, np.empty((n, n)), np.empty(n), np.empty(n))
        ev = np.linalg.eigvalsh(S)
        assert abs(lam - ev[0]) <= 1e-14 * ev[-1]
    # a double smallest eigenvalue (Newton converges linearly there, but converges)
    Q, _ = np.linalg.qr(rng.normal(size=(5, 5)))
    S = Q @ np.diag([1e-3, 1e-3, 2.0, 3.0, 4.0]) @ Q.T
    assert abs(spd_min_eigenvalue_ws(S, np.empty((5, 5)), np.empty(5), np.empty(5)) - 1e-3) < 1e-14 * 4.0


def test_smallest_eigenvalue_of_an_already_tridiagonal_matrix():
    # no reflection needed: diagonal (e = 0) and a 2 x 2 block
    w = np.empty((3, 3)), np.empty(3), np.empty(3)
    assert spd_min_eigenvalue_ws(np.diag([3.0, 1.0, 2.0]), *w) == pytest.approx(1.0, rel=1e-15)
    S = np.array([[2.0, 1.0, 0.0], [1.0, 2.0, 0.0], [0.0, 0.0, 5.0]])
    assert spd_min_eigenvalue_ws(S, *w) == pytest.approx(1.0, rel=1e-14)


def test_cholesky_solves_match_and_reject_indefinite():
    rng = np.random.default_rng(3)
    X = rng.normal(size=(9, 9))
    A = X @ X.T + 0.1 * np.eye(9)
    B = rng.normal(size=(9, 4))
    L = A.copy()
    assert cholesky_factor(L)
    Y = B.copy()
    cholesky_solve_factored(L, Y)
    np.testing.assert_allclose(A @ Y, B, atol=1e-10 * np.abs(B).max() * np.linalg.cond(A) ** 0.5)
    x = np.empty(9)
    assert cholesky_solve(A.copy(), B[:, 0].copy(), x)
    np.testing.assert_allclose(x, np.linalg.solve(A, B[:, 0]), rtol=1e-10)
    # an indefinite matrix and a non-finite one are refused, not factored into garbage
    assert not cholesky_factor(np.diag([1.0, -1.0, 2.0]))
    assert not cholesky_factor(np.array([[np.nan, 0.0], [0.0, 1.0]]))
