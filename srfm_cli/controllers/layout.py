"""Packed layout of a controller for the compiled loop.

A controller fills one float vector ``cp``: a header that the framework of
:mod:`srfm_cli.controllers.laws` reads (the slow model, the fast part, saturation, the
trajectory, what the law asks of the framework), then the law's own parameters
(``cp[CP_PRM : CP_PRM + cp[CP_NPRM]]``, the ``prm`` a law receives, see
:mod:`srfm_cli.api`), then the fast part's LQR gain, row-major: 5 x 4N for the paper's fast
part (on fs), 5 x (4N + 10) for the reference-shift one (on [q_F, q_F', s, s']). Nothing here is
specific to a kind: a new law needs no slot.
"""

MODEL_RIGID = 0
MODEL_COUPLED = 1

FAST_PAPER = 0  # LQR torque on the fast subsystem of eqs 93-96, added to the slow input
FAST_REFERENCE = 1  # LQR on the beams commanding a shift s of the rigid task reference

#: controller states of the reference-shift fast part: z = [s (5), s' (5)], before the law's own
SHIFT_STATES = 10

CP_LAW = 0  # 1.0: a slow law is evaluated (0.0: none, the input is the fast part's alone or zero)
CP_MODEL = 1  # slow model id (MODEL_*)
CP_LQR = 2  # 1.0: fast LQR part on
CP_EPS = 3  # singular-perturbation eps of the nominal model [sqrt(m/N)]
CP_INVERSE = 4  # 1.0: the law reads M^-1 (computed only then)
CP_RIGID = 5  # 1.0: the law reads the rigid nominal model (computed only then, for the coupled model)
CP_NZL = 6  # number of the law's own states
CP_NPRM = 7  # number of the law's packed parameters
CP_NF = 9  # number of flexible coordinates 2N
CP_SHARE = 10  # 1.0: plant = nominal robot x (1 + delta) + object, so one dynamics evaluation serves both
CP_FAST = 11  # fast part id (FAST_*), read when CP_LQR is on
CP_NOISE = 12  # 0.0: none; else the offset in cp of the measurement-noise table (see integrator.measured)
CP_DIST = 13  # 0.0: none; else the offset in cp of the base disturbance (see integrator.disturbance_at)
CP_SAT = 16  # actuator limits per input (inf: none), five
CP_TRAJ = 21  # quintic trajectory, 12 entries
CP_PRM = 33  # the law's parameters, then the LQR gain


def size(nf: int, nprm: int = 0) -> int:
    """Length of ``cp`` for 2N = ``nf`` flexible coordinates and ``nprm`` law parameters."""
    return CP_PRM + nprm + 5 * (2 * nf + SHIFT_STATES)
