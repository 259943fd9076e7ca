"""The built-in NMPC law copied into a plug-in file, for ``bench_ab.py --plugin``: the same
arithmetic compiled on its own and called through the plug-in path."""

from dataclasses import dataclass

import numpy as np

from srfm_cli.api import Composite, law
from srfm_cli.model.linalg import cholesky_factor, cholesky_solve_vector


@law
def nmpc_copy(t, q, qd, z, M, Minv, Cp, a, J, Mr, Cpr, ar, e, ed, pdd, prm, tau, dz, work):
    Ts = prm[0]
    h = 0.5 * Ts * Ts
    A = work[0]
    w = work[1][0]
    b = work[1][1]
    for i in range(5):
        w[i] = e[i] + Ts * ed[i] - h * (a[i] + pdd[i])
    for i in range(5):
        for j in range(i, 5):
            s = 0.0
            for kk in range(5):
                s += Minv[kk, i] * prm[1 + kk] * Minv[kk, j]
            A[i, j] = h * h * s
            A[j, i] = h * h * s
        A[i, i] += prm[6 + i]
        s = 0.0
        for kk in range(5):
            s += Minv[kk, i] * prm[1 + kk] * w[kk]
        b[i] = -h * s
    if not cholesky_factor(A):
        return False
    cholesky_solve_vector(A, b, tau)
    return True


@dataclass(frozen=True)
class NmpcCopy(Composite):
    horizon: float = 0.01
    qp: float = 1.0e5
    rp: float = 1.0e-7

    law = nmpc_copy
    inverse_model = True

    def law_parameters(self, design):
        return np.r_[self.horizon, np.full(5, self.qp), np.full(5, self.rp)]
