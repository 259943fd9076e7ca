"""What NMPC-LQR, SMC-LQR and PD share: the slow-model choice and the fast part.

Two fast parts, chosen by ``fast``:

* ``"paper"`` (eqs 93-96): an LQR torque tau_FS = -K fs on the fast subsystem (A_FS, B_FS) of
  eq 58, added to the slow input. It presumes beams faster than the rigid loop; with Table 1's
  beams (locked-joint frequencies 1.4-31.6 rad/s) under a 141 rad/s rigid servo the servo
  cancels that torque or turns it into negative damping.
* ``"reference"``: the rigid servo stays the (fast) inner loop and an LQR on the beams commands
  a shift s of its task reference, p_ref = p_d + s, p_ref'' = p_d'' + v, on the design model of
  :func:`~srfm_cli.model.split.reference_design_model` (state [q_F, q_F', s, s'], input v = s'').
  The beams can only be damped by moving the rigid coordinates: the shift is a deliberate
  tracking error, traded against the decay of the deflection by the tolerances of
  :func:`reference_weights` (Bryson's rule).
"""

from __future__ import annotations

import contextlib
import math
from dataclasses import dataclass
from functools import lru_cache
from typing import ClassVar

import numpy as np

from ..errors import ParameterError
from ..model.modes import mode_shapes
from ..model.robot import Model
from ..model.split import fast_subsystem, reference_design_model
from ..params import require
from . import layout as L
from . import riccati
from .base import Controller, Design

SLOW_MODELS = {"rigid": L.MODEL_RIGID, "coupled": L.MODEL_COUPLED}
FAST_PARTS = {"paper": L.FAST_PAPER, "reference": L.FAST_REFERENCE}
TIPS = ("actual", "slow")  # what the reference shift's end-effector tolerance weighs


def lqr_weights(nf: int, q_deflection: float, q_rate: float, r_base: float, r_joint: float):
    """Q = blkdiag(q_deflection I_nf, q_rate I_nf), R = diag(r_base I_3, r_joint I_2)
    (Table 3: Q = 100 blkdiag(100 I, I), R = 0.1 blkdiag(I_3, 10 I_2))."""
    Q = np.diag(np.r_[np.full(nf, q_deflection), np.full(nf, q_rate)])
    R = np.diag(np.r_[np.full(3, r_base), np.full(2, r_joint)])
    return Q, R


def _lqr(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(K, P) of the continuous LQR: P solves A^T P + P A - P B R^-1 B^T P + Q = 0, K = R^-1 B^T P,
    with A - B K stable beyond round-off (an unreachable undamped mode stays at Re ~ 1e-15 x
    |lambda|).

    Solved by the compiled :func:`~srfm_cli.controllers.riccati.care` (0.3-0.6 ms, without
    holding the GIL); where it finds no accurate stabilising solution, by scipy's
    ``solve_continuous_are`` (:func:`_scipy_lqr`), so that no design scipy solves is refused.
    The tests check the gains against scipy and python-control's ``lqr``."""
    A, B, Q, R = (np.ascontiguousarray(np.atleast_2d(x), dtype=float) for x in (A, B, Q, R))
    for name, M in (("Q", Q), ("R", R)):
        if not np.allclose(M, M.T, rtol=1e-12, atol=0.0):
            raise ParameterError(f"fast part: the LQR design failed ({name} is not symmetric)")
    try:
        status, P, K, _ = riccati.care(A, B, Q, R)
    except np.linalg.LinAlgError:  # (a singular basis of the stable subspace)
        return _scipy_lqr(A, B, Q, R)
    return (K, P) if status == riccati.CARE_OK else _scipy_lqr(A, B, Q, R)


def _scipy_lqr(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_lqr` by scipy's ``solve_continuous_are`` (QZ of the extended pencil: 2-3 ms, the GIL
    held): the fallback where the compiled solve finds no accurate stabilising solution."""
    from scipy.linalg import solve_continuous_are

    try:
        P = solve_continuous_are(A, B, Q, R)
    except (ValueError, np.linalg.LinAlgError) as exc:
        raise ParameterError(f"fast part: the LQR design failed ({exc})") from None
    K = np.linalg.solve(R, B.T @ P)
    closed = np.linalg.eigvals(A - B @ K) if np.all(np.isfinite(K)) else np.array([np.nan])
    if not np.max(closed.real) < -1e-9 * max(1.0, float(np.max(np.abs(closed)))):
        raise ParameterError("fast part: the LQR design failed (no stabilising solution of the Riccati equation)")
    return K, P


@contextlib.contextmanager
def one_blas_thread():
    """Run a design on one BLAS thread, whatever the process allows: LAPACK's results depend on
    its thread count in the last bits, and a design at the capture pose changes a run's steps
    (measured: 123 of 600 short runs differed, by up to 4e-6 in a median, between a design on
    one thread and on the machine's two). `srfm run` limits its whole process already (then
    this costs a ~10 us check, measured); this covers a design made by a library caller (35 us a design)."""
    from .. import lapack

    blas = lapack.blas_controller()  # (scipy's OpenBLAS loaded first, so that the controller sees it)
    if all(lib.num_threads == 1 for lib in blas.lib_controllers if lib.user_api == "blas"):
        yield
        return
    with blas.limit(limits=1, user_api="blas"):
        yield


def lqr_gain(design: Design, Q: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(K, P) of eqs 94-96 on the fast subsystem (A_FS, B_FS) at the design state."""
    with one_blas_thread():
        A, B = fast_subsystem(design.model, design.q)
        return _lqr(A, B, Q, R)


def reference_weights(model, q, deflection: float, base: float, attitude: float, end_effector: float,
                      accel: float, tip: str = "slow") -> tuple[np.ndarray, np.ndarray]:
    """Bryson's-rule weights (Q, R) of the reference-shift LQR, from physical tolerances.

    deflection : float  Tip deflection [m] whose energy counts as one unit: the beams are weighed
        by their modal energy, x^T Q x = (q_F^T K q_F + q_F'^T H_FF q_F') / (2 E_tol) with E_tol
        the strain energy of link 1's first cantilever mode at that tip deflection, so that every
        mode is weighed alike (a weight on the tip deflections alone left the 31 rad/s mode with
        a damping ratio of 0.01-0.03)
    base, attitude, end_effector : float  Shift tolerances [m, rad, m] of (xb, yb), theta0, (xe, ye)
    accel : float  Tolerance of the shift acceleration v [m/s^2, rad/s^2]
    tip : "slow" or "actual"  What the end-effector tolerance weighs: the shift of the slow
        end-effector s_ee, or the actual end-effector's departure from the desired one,
        s_ee + J_eF q_F (the slow end-effector tracks p_d + s; the beams add J_eF q_F), so that
        the joints damp the beams while the tip is held

    The shift rates s' carry no weight.
    """
    return riccati.reference_weights(model.p, model._check(q), _unit_energy(model, deflection), base, attitude,
                                     end_effector, accel, tip == "actual")


def _unit_energy(model: Model, deflection: float) -> float:
    """The strain energy of link 1's first cantilever mode at the tip deflection ``deflection`` [J]."""
    return 0.5 * model.stiffness[0] * (deflection / _first_mode_tip(model.modes)) ** 2


@lru_cache(maxsize=8)
def _first_mode_tip(modes: int) -> float:
    """The first cantilever mode at the tip (2.0)."""
    return float(mode_shapes(np.array([1.0]), modes)[0, 0])


def uncontrollable_modes(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray, rel: float = 1e-9) -> list[complex]:
    """Beam modes that the shift cannot move, by the PBH test on states and inputs scaled by
    their Bryson tolerances (sqrt of the inverse weights; the unweighted s' by the scale of s):
    rank [A - lambda I, B] < n for an eigenvalue lambda of the beams' block (the shift's double
    integrators are controllable by construction) when the smallest singular value falls below
    ``rel`` times the largest. (A plain rank of [B, AB, ..., A^(n-1) B] is meaningless here: its
    columns span ~20 orders of magnitude.)"""
    f64 = np.ascontiguousarray
    return [complex(lam) for lam in riccati.pbh_lost(f64(A, float), f64(B, float), f64(Q, float), f64(R, float), rel)]


WEAK_DAMPING = 1e-3  # a closed-loop damping ratio below which the PBH test looks for a mode out of reach


@lru_cache(maxsize=256)
def _reference_design(robot, q: bytes, tolerances: tuple) -> tuple[np.ndarray, tuple[complex, ...]]:
    """The reference-shift LQR of ``robot`` at the pose ``q`` (cached: every run of a study
    starts from the same pose). One compiled call (0.3-0.6 ms) makes the design model, the
    weights and the gain. The PBH test follows where it can find a mode the shift cannot move:
    with damped beams (such a mode keeps its own damping and the gain stabilises); where the
    closed loop has a mode damped less than WEAK_DAMPING (a mode barely within reach: 3.4e-6 and
    3.4e-5 for a mode coupled by 1e-5 and 1e-4 of its share, against 0.015-0.039 in 72 designs of
    the main job and the campaign's runs); and where the design fails (:func:`reference_lqr`
    names the mode)."""
    model = Model(robot)
    qv = np.frombuffer(q, dtype=float)
    deflection, base, attitude, end_effector, accel, tip = tolerances
    try:
        status, K, A, B, Q, R, zeta = riccati.design_gain(model.p, qv, _unit_energy(model, deflection), base,
                                                          attitude, end_effector, accel, tip == "actual")
    except np.linalg.LinAlgError:  # a singular design model (KinematicsError) or Riccati subspace
        A, B = reference_design_model(model, qv)
        Q, R = reference_weights(model, qv, *tolerances)
        status, zeta = -1, np.nan
    if status != riccati.CARE_OK:
        K, lost = reference_lqr(A, B, Q, R)
    elif robot.damping_ratio > 0 or not zeta >= WEAK_DAMPING:
        lost = uncontrollable_modes(A, B, Q, R)
    else:
        lost = []
    K.setflags(write=False)
    return K, tuple(lost)


def reference_lqr(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, list[complex]]:
    """(K, uncontrollable beam eigenvalues) of the reference-shift LQR. A beam mode the shift
    cannot move (PBH test) is left as it is; undamped, it leaves the Riccati equation without a
    stabilising solution, and the error names it."""
    lost = uncontrollable_modes(A, B, Q, R)
    try:
        K, _ = _lqr(A, B, Q, R)
    except ParameterError:
        if not lost:
            raise
        modes = ", ".join(f"{abs(lam):.4g} rad/s (real part {lam.real:.2g} 1/s)" for lam in lost)
        raise ParameterError(f"fast part: the LQR design failed: the beam mode(s) at {modes} cannot be moved by the "
                             "reference shift (PBH test) and are not damped, so no stabilising gain exists; give the "
                             "beams structural damping (robot.damping_ratio > 0) or design at another pose") from None
    return K, lost


@dataclass(frozen=True)
class Composite(Controller):
    """A slow law on the rigid subsystem plus a fast part on the beams.

    slow_model : "coupled" (default: the full model at the current deflection) or
        "rigid" (eq 50 as written)
    lqr : bool  Fast part on or off
    fast : "reference" (default: an LQR on the beams shifts the slow law's reference) or
        "paper" (an LQR torque on the fast subsystem of eqs 93-96, added to the slow input)
    lqr_q_deflection, lqr_q_rate : float  ``"paper"``: LQR state weights on fs1 and fs2 (Table 3: 1e4, 100)
    lqr_r_base, lqr_r_joint : float  ``"paper"``: LQR input weights on [Fx, Fy, tau_b] and [tau_1, tau_2] (0.1, 1.0)
    ref_deflection : float  ``"reference"``: tip-deflection tolerance [m] (see :func:`reference_weights`)
    ref_base, ref_attitude_deg, ref_end_effector : float  ``"reference"``: tolerances of the shift
        of the base position [m], the attitude [deg] and the end-effector [m]
    ref_accel : float  ``"reference"``: tolerance of the shift acceleration [m/s^2, rad/s^2]
    ref_tip : "actual" (default) or "slow"  ``"reference"``: what ``ref_end_effector`` weighs, the
        actual end-effector's departure from the desired one (slow position plus the beams'
        contribution) or the shift of the slow end-effector alone
    lqr_update : float  Period [s] at which the fast part's gain is recomputed at the current
        configuration along the motion; 0 (default): only at the start and when control
        resumes after the blackout. Zero-order-hold samples restart at each update.
    """

    _framework: ClassVar[bool] = True

    slow_model: str = "coupled"
    lqr: bool = True
    fast: str = "reference"
    lqr_q_deflection: float = 1.0e4
    lqr_q_rate: float = 100.0
    lqr_r_base: float = 0.1
    lqr_r_joint: float = 1.0
    # Bryson tolerances of the reference shift, chosen over delta in {-0.2, 0, 0.2} for both
    # composites (docs/model.md): the end-effector tolerance weighs the actual tip (the joints
    # damp the beams while the tip is held); the base and attitude tolerances cost nothing in
    # damping down to 1e-7 m and 1e-5 deg, and at 1e-6 m and 1e-4 deg NMPC reaches its own floor
    # (~2e-8 m, ~2e-6 deg). Holding the tip tighter bends the beams more after the capture: the
    # tip and deflection tolerances sit where the actual end-effector's last-5-s distance from the
    # desired point (0.6-1.6 mm) and the deflection's peak (0.17-0.19 m, at most 9.5% of the
    # links) are both moderate, inside
    # the stable region (the design model leaves out the servo: a deflection tolerance above
    # ~3x the tip's diverges).
    ref_deflection: float = 2.3e-2
    ref_base: float = 1.0e-6
    ref_attitude_deg: float = 1.0e-4
    ref_end_effector: float = 1.6e-2
    ref_accel: float = 0.2
    ref_tip: str = "actual"
    lqr_update: float = 0.0

    def _validate(self) -> None:
        if self.slow_model not in SLOW_MODELS:
            raise ParameterError(f"slow_model: expected 'coupled' or 'rigid', got {self.slow_model!r}")
        if not isinstance(self.lqr, bool):
            raise ParameterError(f"lqr: expected true or false, got {self.lqr!r}")
        if self.ref_tip not in TIPS:
            raise ParameterError(f"ref_tip: expected 'actual' or 'slow', got {self.ref_tip!r}")
        if self.fast not in FAST_PARTS:
            raise ParameterError(f"fast: expected 'reference' or 'paper', got {self.fast!r}")
        require(self, ("lqr_q_deflection", "lqr_q_rate", "lqr_r_base", "lqr_r_joint"), lambda v: v > 0,
                "a positive weight")
        require(self, ("ref_deflection", "ref_base", "ref_attitude_deg", "ref_end_effector", "ref_accel"),
                lambda v: 1e-9 <= v <= 1e3, "a tolerance in [1e-9, 1e3] [m, deg, m/s^2]")
        require(self, ("lqr_update",), lambda v: v == 0 or 1e-3 <= v, "0 (no update) or a period of at least 1e-3 s")
        self.validate()

    def validate(self) -> None:
        """Subclasses check the law's parameters here (raise ``ValueError`` naming the field:
        ``"kp: expected a positive gain, got -1"``); the types are checked already."""

    @property
    def lqr_enabled(self) -> bool:
        return self.lqr

    @property
    def shifts_reference(self) -> bool:
        """Whether the fast part is the reference shift (with its 10 controller states)."""
        return self.lqr and self.fast == "reference"

    @property
    def shift_states(self) -> int:
        return L.SHIFT_STATES if self.shifts_reference else 0

    def reference_gain(self, design: Design) -> tuple[np.ndarray, list[complex]]:
        """(K, uncontrollable eigenvalues) of the reference-shift LQR at the design pose:
        v = -K [q_F, q_F', s, s'], K of shape 5 x (2 nf + 10)."""
        q = np.ascontiguousarray(design.q, dtype=float)
        tolerances = (self.ref_deflection, self.ref_base, math.radians(self.ref_attitude_deg), self.ref_end_effector,
                      self.ref_accel, self.ref_tip)
        with one_blas_thread():  # (also the cached design: every later run uses it)
            K, lost = _reference_design(design.model.robot, q.tobytes(), tolerances)
        return K, list(lost)

    def _fill(self, cp: np.ndarray, design: Design, notes: list[str]) -> None:
        cp[L.CP_MODEL] = SLOW_MODELS[self.slow_model]
        cp[L.CP_LQR] = 1.0 if self.lqr else 0.0
        cp[L.CP_FAST] = FAST_PARTS[self.fast]
        if self.shifts_reference:
            K, lost = self.reference_gain(design)
            if lost:
                notes.append("fast part: uncontrollable mode(s) at " + ", ".join(
                    f"{abs(lam):.3g} rad/s" for lam in lost if lam.imag >= 0) + " (PBH test); they are not damped")
            gain = L.CP_PRM + int(cp[L.CP_NPRM])
            cp[gain : gain + K.size] = K.ravel()
        elif self.lqr:
            nf = 2 * design.model.modes
            Q, R = lqr_weights(nf, self.lqr_q_deflection, self.lqr_q_rate, self.lqr_r_base, self.lqr_r_joint)
            K, _ = lqr_gain(design, Q, R)
            gain = L.CP_PRM + int(cp[L.CP_NPRM])
            cp[gain : gain + K.size] = K.ravel()
