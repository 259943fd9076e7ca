"""Compiled (numba) kernel of the flexible-arm space robot: kinematics, H, c, q''.

Everything here works on a packed parameter vector ``p`` (see :func:`pack`
in :mod:`srfm_cli.model.robot`) so that the integrator, the controllers and the
Python API call the same compiled code.

Method. Every point of a beam is r(x) = sum_k b_k(x) R_k(q) with the basis
b = [1, x, psi_1 .. psi_N] (eqs 4, 6), so its Jacobian is sum_k b_k(x) G_k(q),
G_k = dR_k/dq, and its velocity-product acceleration is sum_k b_k(x) h_k(q, q'),
h_k = (d/dt G_k) q'. The beam integrals of eqs 13 and 15 then reduce to the
constant mass-weighted Gram matrix M = rho int b b^T dx of the basis, computed
once; with its Cholesky factor M = L L^T each beam acts as nb "virtual points"
J~_m = sum_k L_km G_k, exactly (to round-off). The equations of motion follow
from d'Alembert's principle body by body:

    H = sum m J^T J + sum I g g^T,    c = sum m J^T (dJ/dt q')

(the rotation-rate Jacobians g of hub and payload are constant, eqs 14 and 16),
which is the Lagrangian form H q'' + c + K q = tau of eq 19.
"""

from __future__ import annotations

import numpy as np

from .jit import njit, njit_noref
from .linalg import cholesky_solve

HEADER = 16
# header slots
P_N, P_MB, P_IB, P_LB, P_ALPHA, P_L1, P_L2, P_MH, P_IH, P_ME, P_IE = range(11)
# the captured object's share of the payload (mE, IE above include it): set on post-impact
# models so that the robot part, which uncertainty scales, can be told from the object's
P_MO, P_IO = 11, 12


@njit_noref
def offsets(N):
    """Offsets into p: (gram1, chol1, mom1, tip1, slope1, gram2, chol2, mom2, tip2, slope2, K, D, end)."""
    nb = N + 2
    o = HEADER
    g1 = o
    c1 = g1 + nb * nb
    m1 = c1 + nb * nb
    t1 = m1 + nb
    s1 = t1 + nb
    g2 = s1 + N
    c2 = g2 + nb * nb
    m2 = c2 + nb * nb
    t2 = m2 + nb
    s2 = t2 + nb
    k = s2 + N
    d = k + 2 * N
    end = d + 2 * N
    return g1, c1, m1, t1, s1, g2, c2, m2, t2, s2, k, d, end


@njit_noref
def geometry(p, q, qd, w):
    """Fill, in the work arrays ``w`` of :func:`workspace`, the basis
    coefficients R_k, their Jacobians G_k and accelerations h_k of both beams, and the point
    Jacobians of hub (JH, hH, rH) and payload (JE, hE, rE), rotation Jacobians gH, gE. G1 and G2
    come zeroed from :func:`workspace`: only their structural non-zeros are written.
    """
    G1, h1, R1, G2, h2, R2 = w[0][0], w[1][0], w[1][1], w[0][1], w[1][2], w[1][3]
    JH, hH, rH, JE, hE, rE, gH, gE = w[2][0], w[3][0], w[3][1], w[2][1], w[3][2], w[3][3], w[4][0], w[4][1]
    N = int(p[P_N])
    nb = N + 2
    g1o, c1o, m1o, t1o, s1o, g2o, c2o, m2o, t2o, s2o, ko, do, end = offsets(N)
    Lb = p[P_LB]
    alpha = p[P_ALPHA]
    th0 = q[2]
    phi0 = th0 + alpha
    phi1 = phi0 + q[3]
    phi2 = phi1 + q[4]
    w0 = qd[2]
    w1 = w0 + qd[3]
    w2 = w1 + qd[4]
    c0, s0 = np.cos(phi0), np.sin(phi0)
    c1, sn1 = np.cos(phi1), np.sin(phi1)
    c2, sn2 = np.cos(phi2), np.sin(phi2)
    # unit vectors e_i along, n_i normal to each frame
    e1x, e1y, n1x, n1y = c1, sn1, -sn1, c1
    e2x, e2y, n2x, n2y = c2, sn2, -sn2, c2

    JH[:] = 0.0
    JE[:] = 0.0
    gH[:] = 0.0
    gE[:] = 0.0
    # ---- beam 1: R0 = o2, R1 = e1, R_{1+j} = d1_j n1 (eq 4)
    R1[0, 0] = q[0] + Lb * c0
    R1[0, 1] = q[1] + Lb * s0
    G1[0, 0, 0] = 1.0
    G1[0, 1, 1] = 1.0
    G1[0, 0, 2] = -Lb * s0
    G1[0, 1, 2] = Lb * c0
    h1[0, 0] = -Lb * w0 * w0 * c0
    h1[0, 1] = -Lb * w0 * w0 * s0
    R1[1, 0] = e1x
    R1[1, 1] = e1y
    for col in (2, 3):
        G1[1, 0, col] = n1x
        G1[1, 1, col] = n1y
    h1[1, 0] = -w1 * w1 * e1x
    h1[1, 1] = -w1 * w1 * e1y
    for j in range(N):
        k = 2 + j
        ic = 5 + j
        d = q[ic]
        dd = qd[ic]
        R1[k, 0] = d * n1x
        R1[k, 1] = d * n1y
        G1[k, 0, ic] = n1x
        G1[k, 1, ic] = n1y
        for col in (2, 3):
            G1[k, 0, col] = -d * e1x
            G1[k, 1, col] = -d * e1y
        h1[k, 0] = -d * w1 * w1 * n1x - 2.0 * dd * w1 * e1x
        h1[k, 1] = -d * w1 * w1 * n1y - 2.0 * dd * w1 * e1y
    # hub point: basis at x = L1 (eq 5)
    rH[:] = 0.0
    hH[:] = 0.0
    for k in range(nb):
        t = p[t1o + k]
        rH[0] += t * R1[k, 0]
        rH[1] += t * R1[k, 1]
        hH[0] += t * h1[k, 0]
        hH[1] += t * h1[k, 1]
        lo, hi, mc = _span(k, 3, 4, 5)
        for col in range(lo, hi):
            JH[0, col] += t * G1[k, 0, col]
            JH[1, col] += t * G1[k, 1, col]
        if mc >= 0:
            JH[0, mc] += t * G1[k, 0, mc]
            JH[1, mc] += t * G1[k, 1, mc]
    # tip slope of link 1, s = u1'(L1)
    s = 0.0
    sd = 0.0
    for j in range(N):
        s += p[s1o + j] * q[5 + j]
        sd += p[s1o + j] * qd[5 + j]
    # ---- beam 2: frame turned by [[1, -s], [s, 1]] (eq 6)
    R2[0, 0] = rH[0]
    R2[0, 1] = rH[1]
    h2[0, 0] = hH[0]
    h2[0, 1] = hH[1]
    for col in range(5 + N):  # JH is zero in the link-2 mode columns
        G2[0, 0, col] = JH[0, col]
        G2[0, 1, col] = JH[1, col]
    # R = e2 + s n2
    R2[1, 0] = e2x + s * n2x
    R2[1, 1] = e2y + s * n2y
    for col in (2, 3, 4):
        G2[1, 0, col] = n2x - s * e2x
        G2[1, 1, col] = n2y - s * e2y
    for j in range(N):
        G2[1, 0, 5 + j] = p[s1o + j] * n2x
        G2[1, 1, 5 + j] = p[s1o + j] * n2y
    h2[1, 0] = -w2 * w2 * e2x - 2.0 * sd * w2 * e2x - s * w2 * w2 * n2x
    h2[1, 1] = -w2 * w2 * e2y - 2.0 * sd * w2 * e2y - s * w2 * w2 * n2y
    # R = a n2 - a s e2, a = d2_j
    for j in range(N):
        k = 2 + j
        ic = 5 + N + j
        a = q[ic]
        ad = qd[ic]
        f = a * s
        fd = ad * s + a * sd
        R2[k, 0] = a * n2x - f * e2x
        R2[k, 1] = a * n2y - f * e2y
        G2[k, 0, ic] = n2x - s * e2x
        G2[k, 1, ic] = n2y - s * e2y
        for col in (2, 3, 4):
            G2[k, 0, col] = -a * e2x - f * n2x
            G2[k, 1, col] = -a * e2y - f * n2y
        for m in range(N):
            G2[k, 0, 5 + m] = -a * p[s1o + m] * e2x
            G2[k, 1, 5 + m] = -a * p[s1o + m] * e2y
        h2[k, 0] = -2.0 * ad * w2 * e2x - a * w2 * w2 * n2x - (2.0 * ad * sd * e2x + 2.0 * fd * w2 * n2x - f * w2 * w2 * e2x)
        h2[k, 1] = -2.0 * ad * w2 * e2y - a * w2 * w2 * n2y - (2.0 * ad * sd * e2y + 2.0 * fd * w2 * n2y - f * w2 * w2 * e2y)
    # payload point: basis at x = L2 (eq 7)
    rE[:] = 0.0
    hE[:] = 0.0
    for k in range(nb):
        t = p[t2o + k]
        rE[0] += t * R2[k, 0]
        rE[1] += t * R2[k, 1]
        hE[0] += t * h2[k, 0]
        hE[1] += t * h2[k, 1]
        lo, hi, mc = _span(k, 5 + N, 5 + N, 5 + N)
        for col in range(lo, hi):
            JE[0, col] += t * G2[k, 0, col]
            JE[1, col] += t * G2[k, 1, col]
        if mc >= 0:
            JE[0, mc] += t * G2[k, 0, mc]
            JE[1, mc] += t * G2[k, 1, mc]
    # rotation rates of hub (eq 14) and payload (eq 16)
    gH[2] = 1.0
    gH[3] = 1.0
    gE[2] = 1.0
    gE[3] = 1.0
    gE[4] = 1.0
    for j in range(N):
        gH[5 + j] = p[s1o + j]
        gE[5 + j] = p[s1o + j]
        gE[5 + N + j] = p[s2o + j]


@njit_noref
def _span(kk, c0, c1, mc):
    """Where the basis Jacobian G_kk of a beam can be non-zero (the entries :func:`geometry`
    writes): the columns [lo, hi) and one mode column (-1: none). The root G_0 spans [0, c0),
    the direction G_1 [2, c1) and the mode G_k (k >= 2) [2, c1) and column mc + k - 2; link 1:
    c0, c1, mc = 3, 4, 5; link 2: 5 + N, 5 + N, 5 + N (its root is the hub point)."""
    if kk == 0:
        return 0, c0, -1
    return 2, c1, (mc + kk - 2 if kk >= 2 else -1)


@njit_noref
def _beam_rows(At, b, r0, G, h, p, co, nb, c0, c1, mc):
    """The beam's nb virtual points as rows r0 .. r0 + 2 nb of A and b: J_m = sum_k L_km G_k,
    a_m = sum_k L_km h_k, over the columns where the G_k can be non-zero (:func:`_span` with
    c0, c1, mc; L is lower triangular, so row m sums k >= m); the rest of A^T stays as it
    is: zero. Skipping exact zeros leaves every sum unchanged to the bit."""
    for m in range(nb):
        r = r0 + 2 * m
        lo = 0 if m == 0 else 2
        hi = max(c0, c1) if m == 0 else c1
        for col in range(lo, hi):
            At[col, r] = 0.0
            At[col, r + 1] = 0.0
        for kk in range(max(m, 2), nb):
            At[mc + kk - 2, r] = 0.0
            At[mc + kk - 2, r + 1] = 0.0
        a0 = 0.0
        a1 = 0.0
        for kk in range(m, nb):
            lkm = p[co + kk * nb + m]
            lo, hi, mcol = _span(kk, c0, c1, mc)
            for col in range(lo, hi):
                At[col, r] += lkm * G[kk, 0, col]
                At[col, r + 1] += lkm * G[kk, 1, col]
            if mcol >= 0:
                At[mcol, r] += lkm * G[kk, 0, mcol]
                At[mcol, r + 1] += lkm * G[kk, 1, mcol]
            a0 += lkm * h[kk, 0]
            a1 += lkm * h[kk, 1]
        b[r] = a0
        b[r + 1] = a1


@njit_noref
def _gram(H, c, At, b, R, R1, nb, N):
    """H = A^T A (upper triangle, then mirrored) and c = A^T b over the R rows of A, with A's
    structural zeros (layout of :func:`_rows`): the link-1 rows [0, R1) are zero in the
    link-2 mode columns 5 + N .., and the base translation columns 0, 1 are non-zero only in the
    x (y) rows of the first virtual point of each beam, of the hub and of the payload.

    Strict IEEE arithmetic keeps every dot product a serial chain of dependent additions (the
    compiler may not reassociate it into vector lanes), so four entries of a row are summed
    side by side, sharing the loads of A^T's row i: each entry keeps its own summation order."""
    n = 5 + 2 * N
    n1 = 5 + N
    for a in range(2):
        x0, x1, x2, x3 = a, 2 * nb + a, R1 + a, R1 + 2 * nb + a
        for j in range(a, n):
            H[a, j] = At[a, x0] * At[j, x0] + At[a, x1] * At[j, x1] + At[a, x2] * At[j, x2] + At[a, x3] * At[j, x3]
        c[a] = At[a, x0] * b[x0] + At[a, x1] * b[x1] + At[a, x2] * b[x2] + At[a, x3] * b[x3]
    for i in range(2, n):
        si = 0 if i < n1 else R1
        s0 = 0.0
        s1 = 0.0
        for r in range(si, R):
            v = At[i, r]
            s0 += v * b[r]
            s1 += v * v
        c[i] = s0
        H[i, i] = s1
        j = i + 1
        while j < n:
            sj = si if j < n1 else R1  # rows [si, R1) of a later column j' >= n1 are zero
            if j + 3 < n:
                s0 = 0.0
                s1 = 0.0
                s2 = 0.0
                s3 = 0.0
                for r in range(sj, R):
                    v = At[i, r]
                    s0 += v * At[j, r]
                    s1 += v * At[j + 1, r]
                    s2 += v * At[j + 2, r]
                    s3 += v * At[j + 3, r]
                H[i, j] = s0
                H[i, j + 1] = s1
                H[i, j + 2] = s2
                H[i, j + 3] = s3
                j += 4
            else:
                s0 = 0.0
                for r in range(sj, R):
                    s0 += At[i, r] * At[j, r]
                H[i, j] = s0
                j += 1
    for i in range(n):
        for j in range(i):
            H[i, j] = H[j, i]


@njit(cache=True, nogil=True)
def workspace(N):
    """Work arrays of the dynamics, allocated once per integration segment (at this size
    allocating them costs more than half the arithmetic, see benchmarks/bench_dynamics.py),
    grouped by shape into nine arrays (numba passes each array of a tuple argument as its 7-11
    words on the stack; 23 separate arrays were 1.76 kB per call of mass_bias_ws): the basis
    Jacobians of both beams [2, nb, 2, n] (zeroed: geometry writes only their structural
    non-zeros, the same ones at every call), their accelerations and coefficients [4, nb, 2], the point Jacobians of hub
    and payload [2, 2, n], their accelerations and positions [4, 2], their rotation Jacobians
    [2, n], A^T [n x R] (zeroed: its structural zeros are never written), H and E [2, n, n], c,
    f, rhs, e, f2 [5, n] (E, e: scratch of :func:`payload_rows`), b [R] (R = 4 nb + 6 rows of A,
    see :func:`_rows`); the comment below names the pieces."""
    nb = N + 2
    n = 5 + 2 * N
    R = 4 * nb + 6
    return (np.zeros((2, nb, 2, n)), np.empty((4, nb, 2)), np.empty((2, 2, n)), np.empty((4, 2)), np.empty((2, n)),
            np.zeros((n, R)), np.empty((2, n, n)), np.empty((5, n)), np.empty(R))


# The pieces of a workspace w, as views (indexed where they are used):
#   geometry: G1 = w[0][0], h1 = w[1][0], R1 = w[1][1], G2 = w[0][1], h2 = w[1][2], R2 = w[1][3],
#             JH = w[2][0], hH = w[3][0], rH = w[3][1], JE = w[2][1], hE = w[3][2], rE = w[3][3],
#             gH = w[4][0], gE = w[4][1];
#   dynamics: A^T = w[5], b = w[8], H = w[6][0], E = w[6][1], c, f, rhs, e, f2 = w[7][0 .. 4].


@njit_noref
def _rows(p, q, qd, w):
    """The rows of A and b (A^T = w[5], b = w[8]) and the geometry at (q, q'),
    of H = A^T A + diag(mB, mB, IB, 0..), c = A^T b: every mass element is a row pair of A
    (sqrt(m) J) and of b (sqrt(m) (dJ/dt) q'): the nb virtual points of each beam (their
    masses are in the Cholesky factor of the Gram matrix), hub and payload; the rotary
    inertias of hub and payload are one row each (sqrt(I) g, no bias: g is constant).
    Rows: link 1 (its 2 nb points, hub, hub rotation), then link 2 (its points, payload,
    payload rotation); the link-1 rows stay zero in the link-2 mode columns (A^T comes zeroed
    from :func:`workspace` and those entries are never written)."""
    N = int(p[P_N])
    nb = N + 2
    n = 5 + 2 * N
    G1, h1, G2, h2 = w[0][0], w[1][0], w[0][1], w[1][2]
    JH, hH, JE, hE, gH, gE = w[2][0], w[3][0], w[2][1], w[3][2], w[4][0], w[4][1]
    At, b = w[5], w[8]
    geometry(p, q, qd, w)
    o = offsets(N)
    n1 = 5 + N  # the columns a link-1 row can touch
    r1 = 2 * nb  # hub rows
    R1 = r1 + 3
    r2 = R1 + 2 * nb  # payload rows
    _beam_rows(At, b, 0, G1, h1, p, o[1], nb, 3, 4, 5)
    _beam_rows(At, b, R1, G2, h2, p, o[6], nb, n1, n1, n1)
    sH = np.sqrt(p[P_MH])
    sE = np.sqrt(p[P_ME])
    iH = np.sqrt(p[P_IH])
    iE = np.sqrt(p[P_IE])
    for col in range(n1):
        At[col, r1] = sH * JH[0, col]
        At[col, r1 + 1] = sH * JH[1, col]
        At[col, r1 + 2] = iH * gH[col]
    for col in range(n):
        At[col, r2] = sE * JE[0, col]
        At[col, r2 + 1] = sE * JE[1, col]
        At[col, r2 + 2] = iE * gE[col]
    b[r1] = sH * hH[0]
    b[r1 + 1] = sH * hH[1]
    b[r1 + 2] = 0.0
    b[r2] = sE * hE[0]
    b[r2 + 1] = sE * hE[1]
    b[r2 + 2] = 0.0
    return r2 + 3, R1


@njit_noref
def mass_bias_ws(p, q, qd, H, c, w):
    """:func:`mass_bias` with the work arrays ``w`` of :func:`workspace` (their geometry is left
    at (q, q'))."""
    N = int(p[P_N])
    R, R1 = _rows(p, q, qd, w)
    _gram(H, c, w[5], w[8], R, R1, N + 2, N)
    H[0, 0] += p[P_MB]
    H[1, 1] += p[P_MB]
    H[2, 2] += p[P_IB]


@njit(cache=True, nogil=True)
def mass_bias(p, q, qd, H, c):
    """Fill H(q) [n x n] and c(q, q') [n] (velocity-product forces), eq 19 without K q."""
    mass_bias_ws(p, q, qd, H, c, workspace(int(p[P_N])))


@njit_noref
def payload_rows(w, E, eh):
    """Keep the payload's Jacobians from the geometry in ``w``: E[0:2] = JE, E[2] = gE, eh[0:2] =
    hE (the inputs of :func:`scale_plant`; the geometry in w may be overwritten meanwhile)."""
    JE, hE, gE = w[2][1], w[3][2], w[4][1]
    for j in range(JE.shape[1]):
        E[0, j] = JE[0, j]
        E[1, j] = JE[1, j]
        E[2, j] = gE[j]
    eh[0] = hE[0]
    eh[1] = hE[1]


@njit_noref
def scale_plant(p, s, H, c, E, eh):
    """H, c of ``p``'s robot with its masses and inertias s times those in ``p`` and the captured
    object's (mo, Io in p) as they are, in place: s H - (s - 1) Ho, s c - (s - 1) co with the
    object's share Ho = mo JE^T JE + Io gE gE^T, co = mo JE^T hE (E, eh from :func:`payload_rows`
    at the state of H, c). H and c are linear in the masses and inertias. Only the lower
    triangle of H is written, what the Cholesky factor reads."""
    n = H.shape[0]
    mo, io = p[P_MO], p[P_IO]
    a = s - 1.0
    for i in range(n):
        e0 = mo * E[0, i]
        e1 = mo * E[1, i]
        g = io * E[2, i]
        c[i] = s * c[i] - a * (e0 * eh[0] + e1 * eh[1])
        for j in range(i + 1):
            H[i, j] = s * H[i, j] - a * (e0 * E[0, j] + e1 * E[1, j] + g * E[2, j])


@njit_noref
def elastic_forces(p, q, qd, out):
    """out = K q + D q' (zero on the rigid rows) [N, N m]."""
    N = int(p[P_N])
    o = offsets(N)
    out[:5] = 0.0
    for j in range(2 * N):
        out[5 + j] = p[o[10] + j] * q[5 + j] + p[o[11] + j] * qd[5 + j]


@njit_noref
def accel_ws(p, q, qd, tau, qdd, w):
    """q'' = H^-1 (tau - c - K q - D q'); tau has all n entries (zeros on flexible rows);
    ``w`` the work arrays of :func:`workspace`. Returns False when H is not positive definite."""
    n = q.shape[0]
    H, c, f, rhs = w[6][0], w[7][0], w[7][1], w[7][2]
    mass_bias_ws(p, q, qd, H, c, w)
    elastic_forces(p, q, qd, f)
    for i in range(n):
        rhs[i] = tau[i] - c[i] - f[i]
    return cholesky_solve(H, rhs, qdd)


@njit(cache=True, nogil=True)
def accel(p, q, qd, tau, qdd):
    """:func:`accel_ws` with freshly allocated work arrays."""
    return accel_ws(p, q, qd, tau, qdd, workspace(int(p[P_N])))


@njit_noref
def task_jacobian_ws(p, q, qd, J, kappa, w):
    """J = dp_s/dq [5 x n] and kappa = (dJ/dt) q' [5] for p_s = [xb, yb, theta0, xe, ye], with
    the work arrays ``w`` of :func:`workspace` (their geometry is left at (q, q')); returns
    the end-effector position (xe, ye)."""
    geometry(p, q, qd, w)
    JE, hE, rE = w[2][1], w[3][2], w[3][3]
    for col in range(J.shape[1]):
        for r in range(3):
            J[r, col] = 0.0
        J[3, col] = JE[0, col]
        J[4, col] = JE[1, col]
    J[0, 0] = 1.0
    J[1, 1] = 1.0
    J[2, 2] = 1.0
    kappa[0] = 0.0
    kappa[1] = 0.0
    kappa[2] = 0.0
    kappa[3] = hE[0]
    kappa[4] = hE[1]
    return rE[0], rE[1]


@njit(cache=True, nogil=True)
def task_jacobian(p, q, qd, J, kappa):
    """:func:`task_jacobian_ws` with freshly allocated work arrays."""
    return task_jacobian_ws(p, q, qd, J, kappa, workspace(int(p[P_N])))


@njit(cache=True, nogil=True)
def payload_jacobian(p, q, JE3):
    """[end-effector velocity; payload rate] = JE3 q' [3 x n] (docs/model.md)."""
    N = int(p[P_N])
    n = 5 + 2 * N
    qd = np.zeros(n)
    w = workspace(N)
    geometry(p, q, qd, w)
    JE, gE = w[2][1], w[4][1]
    JE3[0, :] = JE[0, :]
    JE3[1, :] = JE[1, :]
    JE3[2, :] = gE


@njit_noref
def energy_momentum_ws(p, q, qd, w):
    """(kinetic [J], potential [J], Px, Py [kg m/s], Lz about the inertial origin [kg m^2/s]),
    with the work arrays ``w`` of :func:`workspace` (their geometry is left at (q, q'), so the
    end-effector position is rE = w[3][3])."""
    N = int(p[P_N])
    nb = N + 2
    n = 5 + 2 * N
    o = offsets(N)
    nrows, _ = _rows(p, q, qd, w)
    G1, R1, G2, R2 = w[0][0], w[1][1], w[0][1], w[1][3]
    JH, rH, JE, rE, gH, gE = w[2][0], w[3][1], w[2][1], w[3][3], w[4][0], w[4][1]
    At = w[5]
    T = p[P_MB] * (qd[0] * qd[0] + qd[1] * qd[1]) + p[P_IB] * qd[2] * qd[2]
    for r in range(nrows):  # T = |A q'|^2 / 2 + the base's share: no H needed
        v = 0.0
        for col in range(n):
            v += At[col, r] * qd[col]
        T += v * v
    T *= 0.5
    V = 0.0
    for j in range(2 * N):
        V += 0.5 * p[o[10] + j] * q[5 + j] ** 2
    mb = p[P_MB]
    Px = mb * qd[0]
    Py = mb * qd[1]
    Lz = mb * (q[0] * qd[1] - q[1] * qd[0]) + p[P_IB] * qd[2]
    for beam in range(2):
        G, R = (G1, R1) if beam == 0 else (G2, R2)
        go, mo = (o[0], o[2]) if beam == 0 else (o[5], o[7])
        for l in range(nb):
            vx = 0.0
            vy = 0.0
            for col in range(n):
                vx += G[l, 0, col] * qd[col]
                vy += G[l, 1, col] * qd[col]
            Px += p[mo + l] * vx
            Py += p[mo + l] * vy
            for kk in range(nb):
                Lz += p[go + kk * nb + l] * (R[kk, 0] * vy - R[kk, 1] * vx)
    for point in range(2):
        J, r, g = (JH, rH, gH) if point == 0 else (JE, rE, gE)
        m, inertia = (p[P_MH], p[P_IH]) if point == 0 else (p[P_ME], p[P_IE])
        vx = 0.0
        vy = 0.0
        wz = 0.0
        for col in range(n):
            vx += J[0, col] * qd[col]
            vy += J[1, col] * qd[col]
            wz += g[col] * qd[col]
        Px += m * vx
        Py += m * vy
        Lz += m * (r[0] * vy - r[1] * vx) + inertia * wz
    return T, V, Px, Py, Lz


@njit(cache=True, nogil=True)
def energy_momentum(p, q, qd):
    """:func:`energy_momentum_ws` with freshly allocated work arrays."""
    return energy_momentum_ws(p, q, qd, workspace(int(p[P_N])))


@njit(cache=True, nogil=True)
def body_coefficients(p, q, R1, R2):
    """Basis coefficients R_k of both beams (positions of every beam point, eq 4 and 6)."""
    N = int(p[P_N])
    n = 5 + 2 * N
    qd = np.zeros(n)
    w = workspace(N)
    geometry(p, q, qd, w)
    R1[:] = w[1][1]
    R2[:] = w[1][3]
