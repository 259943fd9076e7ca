"""Packed layout of a controller's parameters for the compiled loop.

A controller object (one per module) fills one float vector ``cp`` with this layout;
the compiled law in :mod:`srfm_cli.controllers.laws` reads it. The LQR gain of the
fast part sits at the end, row-major: 5 x 4N for the paper's fast part (on fs), 5 x (4N + 10)
for the reference-shift one (on [q_F, q_F', s, s']).
"""

SLOW_NONE = 0
SLOW_NMPC = 1
SLOW_SMC = 2
SLOW_PD = 3

MODEL_RIGID = 0
MODEL_COUPLED = 1

FAST_PAPER = 0  # LQR torque on the fast subsystem of eqs 93-96, added to the slow input
FAST_REFERENCE = 1  # LQR on the beams commanding a shift s of the rigid task reference

BOUND_RELATIVE = 0  # SMC eq 91 bounds in relative (dimensionless) form
BOUND_PRINTED = 1  # SMC eq 91 bounds as printed: products of absolute norms

#: controller states of the reference-shift fast part: z = [s (5), s' (5)]
SHIFT_STATES = 10

# scalars
CP_SLOW = 0  # slow law id (SLOW_*)
CP_MODEL = 1  # slow model id (MODEL_*)
CP_LQR = 2  # 1.0: fast LQR part on
CP_EPS = 3  # singular-perturbation eps of the nominal model [sqrt(m/N)]
CP_TS = 4  # NMPC prediction horizon Ts [s]
CP_TAUMAX = 5  # SMC tau_Rmax of eq 91 [N, N m]
CP_PI = 6  # SMC pi_bar of eq 91
CP_Q2 = 7  # SMC q2_bar
CP_R2 = 8  # SMC r2_bar
CP_NF = 9  # number of flexible coordinates 2N
CP_SHARE = 10  # 1.0: plant = nominal robot x (1 + delta) + object, so one dynamics evaluation serves both
CP_FAST = 11  # fast part id (FAST_*), read when CP_LQR is on
CP_BOUND = 12  # SMC bound form (BOUND_*)
# vectors of five
CP_QP = 16  # NMPC Qp diagonal
CP_RP = 21  # NMPC Rp diagonal
CP_LAMBDA = 26  # SMC Lambda diagonal [1/s]
CP_ALPHA = 31  # SMC alpha_i
CP_EPSB = 36  # SMC boundary layer eps_i
CP_SAT = 41  # actuator limits per input (inf: none)
CP_KP = 46  # PD proportional gains
CP_KD = 51  # PD derivative gains
CP_TRAJ = 56  # quintic trajectory, 12 entries
CP_KGAIN = 68  # LQR gain: 5 x 2*nf (paper) or 5 x (2*nf + SHIFT_STATES) (reference)


def size(nf: int) -> int:
    return CP_KGAIN + 5 * (2 * nf + SHIFT_STATES)
