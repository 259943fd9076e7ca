import numpy as np

from srfm_cli.model.robot import inverse_kinematics
from srfm_cli.params import RobotParams

TABLE2_TASK = (0.2, -0.2, np.deg2rad(10.0), 4.3941, 1.1914)


def random_state(rng, modes, deflection=0.05, rate=0.5):
    """A random configuration near the Table 2 pose with deflections and rates."""
    n = 5 + 2 * modes
    q = np.zeros(n)
    q[:5] = inverse_kinematics(RobotParams(modes=modes), TABLE2_TASK)
    q[:5] += rng.uniform(-0.5, 0.5, 5)
    q[5:] = rng.uniform(-deflection, deflection, 2 * modes)
    qd = rng.uniform(-rate, rate, n)
    return q, qd


def without_mode(A, B, pair):
    """B with the beams' input rows stripped of their component along one beam mode pair (its left
    eigenvectors): that pair alone is then unreachable from the input, the others untouched."""
    lam, V = np.linalg.eig(A[:8, :8])
    W = np.linalg.inv(V)
    order = np.argsort(np.abs(lam))  # the pairs by frequency: (0, 1), (2, 3), ...
    modal = W @ B[:8]
    modal[order[2 * pair : 2 * pair + 2]] = 0.0
    B2 = B.copy()
    B2[:8] = (V @ modal).real
    return B2, np.sort(np.abs(lam))[2 * pair]
