"""Compiled LQR design: the continuous algebraic Riccati equation, the PBH test, the
reference-shift design's Bryson weights, without the interpreter.

A study's runs design their fast part at the start pose and again at the capture pose, of a
robot that changes with every delta or plant draw: in Python (scipy's ``solve_continuous_are``
with numpy around it) a design cost 2.5-3 ms and held the GIL, so two threads could not run two
short runs at once. Here every step is compiled and releases the GIL.

The Riccati equation A^T P + P A - P B R^-1 B^T P + Q = 0 is solved by the stable invariant
subspace of the Hamiltonian, as scipy does, but not by scipy's algorithm (QZ of the extended
(2n + m) pencil with a structure-preserving balancing): the states are scaled by the inverse
square roots of Q's diagonal (Bryson's rule) and the inputs by R's Cholesky factor, the
Hamiltonian H = [[A, -B R^-1 B^T], [-Q, -A^T]] (2n x 2n) is balanced by a general diagonal
similarity (LAPACK dgebal) and brought to the real Schur form with its stable eigenvalues first
(dgees, dtrsen); with [U11; U21] the basis of the stable subspace, P = U21 U11^-1. A solution
is taken only if its scaled residual is below RESIDUAL_LIMIT and A - B K is stable; otherwise
(ill-conditioned problems far from the shipped tolerances) the caller falls back on scipy's
``solve_continuous_are`` (``composite._lqr``). Measured against scipy over the reference design
at the default tolerances, 12 poses and deltas (``benchmarks/bench_design.py``): gains within
1.7e-14 (relative), Riccati residuals at most 1.0e-14 of |Q| (scipy's 2.1e-14). Without the
balancing the residuals were 1e-11-1e-8: the base tolerance (1e-6 m) spreads B's rows over six
decades even after the scaling.

LAPACK is scipy's (``scipy.linalg.cython_lapack``, the library numba's own ``np.linalg`` calls),
declared to LLVM by name so that the compiled code is cached like the rest of the package. The
addresses are given at the first call of :func:`care`, :func:`pbh_lost` or :func:`design_gain`
(:func:`bind_lapack`): call the compiled functions (the underscored ones) only through these.
"""

from __future__ import annotations

import numpy as np
from numba import types

from ..model import kernel as k
from ..model.jit import njit
from ..model.split import design_model, rigid_pose

CARE_OK, CARE_NO_SCHUR, CARE_NOT_STABILISING, CARE_INACCURATE = 0, 1, 2, 3
RESIDUAL_LIMIT = 1e-10  # relative Riccati residual above which a solution is not taken

_ROUTINES = {"dgebal": 8, "dgees": 15, "dtrsen": 18, "dgeev": 14, "zgesvd": 15}  # name: number of arguments
_bound = False


def bind_lapack() -> None:
    """Give LLVM the addresses of the LAPACK routines (once per process, before the first call
    of a compiled function here: :func:`care`, :func:`pbh_lost` and :func:`design_gain` do it).
    Deferred to the first design, since it loads scipy's LAPACK, which a ``srfm run`` with every
    run stored never needs (:mod:`srfm_cli.lapack`: without the rest of scipy.linalg)."""
    global _bound
    if not _bound:
        import llvmlite.binding as llvm

        from .. import lapack

        for name in _ROUTINES:
            llvm.add_symbol(f"srfm_{name}", lapack.address(name))
        _bound = True


def _lapack(name: str):
    """The LAPACK routine ``name`` as an external function of pointers, by its symbol name."""
    return types.ExternalFunction(f"srfm_{name}", types.void(*([types.voidptr] * _ROUTINES[name])))


_dgebal, _dgees, _dtrsen, _dgeev, _zgesvd = (_lapack(name) for name in _ROUTINES)


@njit(cache=True, nogil=True)
def _char(c):
    return np.array([ord(c)], np.uint8)


@njit(cache=True, nogil=True)
def _int(v):
    return np.array([v], np.int32)


@njit(cache=True, nogil=True)
def _balance(H):
    """(D^-1 H D, diag D): H balanced by a diagonal similarity (dgebal, scaling only)."""
    n = H.shape[0]
    a = H.T.copy()  # the C-order transpose is the Fortran-order matrix
    ilo, ihi, info = _int(0), _int(0), _int(0)
    d = np.empty(n)
    _dgebal(_char("S").ctypes, _int(n).ctypes, a.ctypes, _int(n).ctypes, ilo.ctypes, ihi.ctypes, d.ctypes, info.ctypes)
    return a.T.copy(), d


@njit(cache=True, nogil=True)
def _eigenvalues(M):
    """The eigenvalues of the real square M, complex (dgeev without eigenvectors; numba's
    ``np.linalg.eigvals`` of a real matrix refuses complex eigenvalues); NaN if LAPACK failed."""
    n = M.shape[0]
    a = M.T.copy()
    wr, wi = np.empty(n), np.empty(n)
    lwork = 4 * n
    work = np.empty(lwork)
    nn, one, info = _int(n), _int(1), _int(0)
    _dgeev(_char("N").ctypes, _char("N").ctypes, nn.ctypes, a.ctypes, nn.ctypes, wr.ctypes, wi.ctypes, work.ctypes,
           one.ctypes, work.ctypes, one.ctypes, work.ctypes, _int(lwork).ctypes, info.ctypes)
    out = np.empty(n, np.complex128)
    for i in range(n):
        out[i] = complex(wr[i], wi[i]) if info[0] == 0 else complex(np.nan, np.nan)
    return out


@njit(cache=True, nogil=True)
def _singular_values(M):
    """The singular values of the complex M, largest first (zgesvd without vectors; numba's
    ``np.linalg.svd`` always computes them); NaN if LAPACK failed."""
    rows, cols = M.shape
    a = M.T.copy()
    s = np.empty(min(rows, cols))
    lwork = 4 * (rows + cols)
    work = np.empty(lwork, np.complex128)
    rwork = np.empty(5 * min(rows, cols))
    one, info = _int(1), _int(0)
    _zgesvd(_char("N").ctypes, _char("N").ctypes, _int(rows).ctypes, _int(cols).ctypes, a.ctypes, _int(rows).ctypes,
            s.ctypes, work.ctypes, one.ctypes, work.ctypes, one.ctypes, work.ctypes, _int(lwork).ctypes, rwork.ctypes,
            info.ctypes)
    if info[0] != 0:
        s[:] = np.nan
    return s


@njit(cache=True, nogil=True)
def _stable_schur(H):
    """(info, U, m): the orthogonal U of the real Schur form H = U T U^T with the m eigenvalues
    of negative real part leading (dgees, then dtrsen); info != 0 if LAPACK failed."""
    n = H.shape[0]
    a = H.T.copy()
    vs = np.empty((n, n))
    wr, wi = np.empty(n), np.empty(n)
    lwork = 8 * n
    work = np.empty(lwork)
    bwork = np.zeros(n, np.int32)
    sdim, info, nn = _int(0), _int(0), _int(n)
    _dgees(_char("V").ctypes, _char("N").ctypes, bwork.ctypes, nn.ctypes, a.ctypes, nn.ctypes, sdim.ctypes, wr.ctypes,
           wi.ctypes, vs.ctypes, nn.ctypes, work.ctypes, _int(lwork).ctypes, bwork.ctypes, info.ctypes)
    if info[0] != 0:
        return info[0], vs.T.copy(), 0
    select = np.zeros(n, np.int32)
    for i in range(n):
        select[i] = 1 if wr[i] < 0.0 else 0
    m, s, sep, iwork = _int(0), np.zeros(1), np.zeros(1), _int(0)
    _dtrsen(_char("N").ctypes, _char("V").ctypes, select.ctypes, nn.ctypes, a.ctypes, nn.ctypes, vs.ctypes, nn.ctypes,
            wr.ctypes, wi.ctypes, m.ctypes, s.ctypes, sep.ctypes, work.ctypes, _int(lwork).ctypes, iwork.ctypes,
            _int(1).ctypes, info.ctypes)
    return info[0], vs.T.copy(), m[0]


@njit(cache=True, nogil=True)
def _care(A, B, Q, R):
    """(status, P, K, zeta) of the continuous LQR: P solves A^T P + P A - P B R^-1 B^T P + Q = 0
    and K = R^-1 B^T P, by the ordered Schur form of the scaled, balanced Hamiltonian (see the
    module); zeta is the closed loop's least damping ratio, min -Re(lambda) / |lambda| over the
    eigenvalues of A - B K.

    status : CARE_OK; CARE_NO_SCHUR (LAPACK failed, or the Hamiltonian has not n stable
        eigenvalues: an undamped mode that the input cannot move); CARE_NOT_STABILISING (A - B K
        is not stable beyond round-off: an uncontrollable mode on the imaginary axis stays at
        Re ~ 1e-15 |lambda|, so the test is Re < -1e-9 max(1, |lambda|)); CARE_INACCURATE (the
        scaled residual ||A~^T P~ + P~ A~ - P~ G~ P~ + Q~|| exceeds RESIDUAL_LIMIT times the sum
        of its terms' norms: an ill-conditioned stable subspace).

    Raises numpy's LinAlgError if R is not positive definite or the stable subspace's U11 is
    singular (as numba's np.linalg does)."""
    n, m = B.shape
    sc = np.ones(n)  # x = diag(sc) x~
    for i in range(n):
        if Q[i, i] > 0.0:
            sc[i] = 1.0 / np.sqrt(Q[i, i])
    Li = np.linalg.inv(np.linalg.cholesky(R))  # R = L L^T, u = L^-T u~
    As = A * sc.reshape(1, n) / sc.reshape(n, 1)
    Bs = (B / sc.reshape(n, 1)) @ Li.T
    Qs = Q * sc.reshape(1, n) * sc.reshape(n, 1)
    G = Bs @ Bs.T
    H = np.empty((2 * n, 2 * n))
    H[:n, :n] = As
    H[:n, n:] = -G
    H[n:, :n] = -Qs
    H[n:, n:] = -As.T
    Hb, d = _balance(H)
    P = np.zeros((n, n))
    K = np.zeros((m, n))
    info, U, stable = _stable_schur(Hb)
    if info != 0 or stable != n:
        return CARE_NO_SCHUR, P, K, np.nan
    U11 = U[:n, :n] * d[:n].reshape(n, 1)  # the stable subspace of H itself
    U21 = U[n:, :n] * d[n:].reshape(n, 1)
    Ps = np.linalg.solve(U11.T, U21.T).T
    Ps = 0.5 * (Ps + Ps.T)
    K[:, :] = (Li.T @ (Bs.T @ Ps)) / sc.reshape(1, n)
    P[:, :] = Ps / np.outer(sc, sc)  # (symmetric to the bit)
    if not np.all(np.isfinite(K)):
        return CARE_NOT_STABILISING, P, K, np.nan
    AP = As.T @ Ps
    PGP = Ps @ G @ Ps
    size = 2.0 * np.linalg.norm(AP) + np.linalg.norm(PGP) + np.linalg.norm(Qs)
    if not np.linalg.norm(AP + AP.T - PGP + Qs) <= RESIDUAL_LIMIT * size:
        return CARE_INACCURATE, P, K, np.nan
    closed = _eigenvalues(A - B @ K)
    if not np.max(closed.real) < -1e-9 * max(1.0, np.max(np.abs(closed))):
        return CARE_NOT_STABILISING, P, K, np.nan
    return CARE_OK, P, K, np.min(-closed.real / np.abs(closed))


@njit(cache=True, nogil=True)
def _pbh_lost(A, B, Q, R, rel):
    """The beam eigenvalues (upper half plane) that the reference shift cannot move: the
    smallest singular value of [A - lambda I, B] below ``rel`` times the largest, on states and
    inputs scaled by their Bryson tolerances (see
    :func:`~srfm_cli.controllers.composite.uncontrollable_modes`)."""
    n = A.shape[0]
    nf = (n - 10) // 2
    scale = np.ones(n)
    for i in range(n):
        if Q[i, i] > 0.0:
            scale[i] = 1.0 / np.sqrt(Q[i, i])
    scale[2 * nf + 5 :] = scale[2 * nf : 2 * nf + 5]
    rs = np.empty(R.shape[0])
    for j in range(R.shape[0]):
        rs[j] = 1.0 / np.sqrt(R[j, j])
    As = A * scale.reshape(1, n) / scale.reshape(n, 1)
    Bs = B * rs.reshape(1, -1) / scale.reshape(n, 1)
    lams = _eigenvalues(As[: 2 * nf, : 2 * nf].copy())
    lost = np.zeros(lams.size, np.complex128)
    count = 0
    pencil = np.zeros((n, n + Bs.shape[1]), np.complex128)
    for lam in lams:
        if lam.imag < 0.0:
            continue
        for i in range(n):
            for j in range(n):
                pencil[i, j] = As[i, j]
            pencil[i, i] -= lam
            for j in range(Bs.shape[1]):
                pencil[i, n + j] = Bs[i, j]
        sv = _singular_values(pencil)
        if sv[-1] < rel * sv[0]:
            lost[count] = lam
            count += 1
    return lost[:count]


@njit(cache=True, nogil=True)
def reference_weights(p, q, energy, base, attitude, end_effector, accel, actual_tip):
    """Bryson's-rule (Q, R) of the reference-shift LQR (see
    :func:`srfm_cli.controllers.composite.reference_weights`); ``energy`` [J] is the strain
    energy that counts as one unit, ``actual_tip`` whether the end-effector tolerance weighs the
    actual tip."""
    n = q.size
    nf = n - 5
    N = nf // 2
    H, J = rigid_pose(p, q)
    o = k.offsets(N)
    size = 2 * nf + 10
    Q = np.zeros((size, size))
    for i in range(nf):
        Q[i, i] = p[o[10] + i] / (2.0 * energy)
    Q[nf : 2 * nf, nf : 2 * nf] = H[5:, 5:] / (2.0 * energy)
    tol = np.array([base, base, attitude, end_effector, end_effector])
    for i in range(5):
        Q[2 * nf + i, 2 * nf + i] = 1.0 / tol[i] ** 2
    if actual_tip:  # the end-effector rows weigh y = s_ee + J_eF q_F instead of s_ee
        C = np.zeros((2, size))
        C[:, :nf] = J[3:5, 5:]
        C[0, 2 * nf + 3] = 1.0
        C[1, 2 * nf + 4] = 1.0
        Q[2 * nf + 3, 2 * nf + 3] = 0.0
        Q[2 * nf + 4, 2 * nf + 4] = 0.0
        Q += C.T @ C / end_effector**2
    R = np.eye(5) / accel**2
    return Q, R


@njit(cache=True, nogil=True)
def _design_gain(p, q, energy, base, attitude, end_effector, accel, actual_tip):
    """(status, K, A, B, Q, R, zeta): the reference-shift LQR at the pose q in one call (one
    compiled library to load per process instead of three); see :func:`_care`."""
    A, B = design_model(p, q)
    Q, R = reference_weights(p, q, energy, base, attitude, end_effector, accel, actual_tip)
    status, _, K, zeta = _care(A, B, Q, R)
    return status, K, A, B, Q, R, zeta


def care(A, B, Q, R):
    """(status, P, K, zeta) of the continuous LQR (compiled; see :func:`_care`): C-ordered float arrays."""
    bind_lapack()
    return _care(A, B, Q, R)


def pbh_lost(A, B, Q, R, rel):
    """The beam eigenvalues the reference shift cannot move (compiled; see :func:`_pbh_lost`)."""
    bind_lapack()
    return _pbh_lost(A, B, Q, R, rel)


def design_gain(p, q, energy, base, attitude, end_effector, accel, actual_tip):
    """(status, K, A, B, Q, R, zeta) of the reference-shift design (compiled; see :func:`_design_gain`);
    raises numpy's LinAlgError where the design model is singular."""
    bind_lapack()
    return _design_gain(p, q, energy, base, attitude, end_effector, accel, actual_tip)
