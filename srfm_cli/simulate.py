"""One closed-loop run: pre-impact tracking, the velocity jump at t_impact, the control
blackout, post-impact control with the combined model (docs/model.md).

:func:`simulate` takes a fully resolved :class:`RunConfig` and returns a :class:`RunResult`;
it never raises for a run that fails or diverges, so a study of hundreds of runs goes on.
"""

from __future__ import annotations

import math
import os
import time
import traceback
from dataclasses import dataclass, field, replace
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from . import integrator as ig
from .controllers import Controller, Design
from .controllers import layout as L
from .controllers.laws import SINGULAR_SIN
from .controllers.layout import size as controller_size
from .controllers.nmpc_lqr import NmpcLqr
from .errors import KinematicsError, SrfmError
from .metrics import channel_metrics
from .model import kernel as k
from .model.impact import capture, object_state, post_impact_robot
from .model.jit import njit
from .model.robot import INPUT_NAMES, SHIFT_NAMES, TASK_NAMES, Model, coordinate_names, initial_state, inverse_kinematics
from .model.taskspace import rigid_kinematics
from .params import ImpactParams, RobotParams, ScenarioParams
from .radau import radau_segment
from .trajectory import pack_quintic, quintic

if TYPE_CHECKING:
    import pandas as pd


@dataclass(frozen=True)
class RunConfig:
    """Everything one run needs. ``robot`` and ``impact`` are what the controllers know; the
    plant is ``robot.scaled(delta)`` and ``impact`` with the values of ``plant`` put in
    (docs/model.md, docs/robustness.md)."""

    robot: RobotParams = field(default_factory=RobotParams)
    delta: float = 0.0
    impact: ImpactParams = field(default_factory=ImpactParams)
    scenario: ScenarioParams = field(default_factory=ScenarioParams)
    controller: Controller = field(default_factory=NmpcLqr)
    # the plant's drawn values: (dotted key, value), sorted by key; robot.X replaces the scaled
    # robot's X, impact.X (impact.velocity[i]: a component) the impact's (where the controllers
    # know a key too, ``robot`` or ``impact`` holds the same value)
    plant: tuple[tuple[str, float], ...] = ()

    def plant_params(self) -> tuple[RobotParams, ImpactParams]:
        """The plant's robot and impact (a value out of the model's range raises ParameterError)."""
        robot = self.robot.scaled(self.delta) if self.delta else self.robot
        if not self.plant:
            return robot, self.impact
        rob, imp = {}, {}
        velocity = list(self.impact.velocity)
        for key, value in self.plant:
            section, _, name = key.partition(".")
            if section == "robot":
                rob["alpha" if name == "alpha_deg" else name] = math.radians(value) if name == "alpha_deg" else value
            elif name.startswith("velocity["):
                velocity[int(name[9])] = value
                imp["velocity"] = tuple(velocity)
            else:
                imp[name] = value
        return (replace(robot, **rob) if rob else robot), (replace(self.impact, **imp) if imp else self.impact)


@dataclass
class RunResult:
    """status: "ok", "diverged" (the state or the law broke down), "stiff" (the explicit step
    collapsed under an explicit method the study chose: use "auto" or "radau"), "failed"
    (set-up error or step budget) or "error" (an unexpected exception: a defect of srfm, with
    its ``traceback``)."""

    status: str
    reason: str
    columns: tuple[str, ...]  # the time series' column names
    block: np.ndarray  # the time series, shape (samples, columns), column-major
    metrics: dict
    stats: dict
    warning: str = ""  # what the controller's design found, e.g. an uncontrollable beam mode
    traceback: str = ""  # status "error": where the unexpected exception came from

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    @cached_property
    def timeseries(self) -> pd.DataFrame:
        """The time series as a DataFrame (built on first use: a study run stores the block
        as it is and never imports pandas, whose import costs ~0.5 s a process)."""
        import pandas as pd

        return pd.DataFrame(self.block, columns=list(self.columns))


@dataclass
class _Segment:
    t0: float
    t1: float
    plant: Model
    nominal: Model | None  # None: no control (blackout)
    object: tuple[float, float] | None = None  # (mo, Io) carried by the payload after capture


@njit(cache=True, nogil=True)
def _mass_linear(pp, pn, y, n):
    """Whether the plant is the nominal robot scaled by s = mb_plant / mb_nominal plus the
    object, checked on H and c at the current state: then one dynamics evaluation per
    right-hand side serves both the coupled control law and the plant."""
    q, qd = y[:n].copy(), y[n : 2 * n].copy()
    Hp, cp_ = np.empty((n, n)), np.empty(n)
    k.mass_bias(pp, q, qd, Hp, cp_)
    H, c, E, eh = np.empty((n, n)), np.empty(n), np.empty((3, n)), np.empty(2)
    w = k.workspace((n - 5) // 2)
    k.mass_bias_ws(pn, q, qd, H, c, w)
    k.payload_rows(w, E, eh)
    k.scale_plant(pn, pp[k.P_MB] / pn[k.P_MB], H, c, E, eh)  # what rhs does (lower triangle)
    scale = np.max(np.abs(Hp))
    worst = 0.0
    for i in range(n):
        for j in range(i + 1):
            worst = max(worst, abs(H[i, j] - Hp[i, j]))
    return worst <= 1e-12 * scale and np.max(np.abs(c - cp_)) <= 1e-12 * max(scale, 1.0)


def _status_of(code: int) -> str:
    if code == ig.ST_OK:
        return "ok"
    if code == ig.ST_STIFF:
        return "stiff"
    if code == ig.ST_BUDGET:
        return "failed"
    return "diverged"


def _exogenous(sc: ScenarioParams, n: int) -> tuple[np.ndarray, int, int]:
    """What the compiled loop reads after the controller in ``cp`` (see integrator.measured and
    integrator.disturbance_at): the noise table, then the disturbance, each where present, and
    where each starts in it (-1: absent). The noise is generated before the integration from
    ``noise_seed`` alone, so that it is the same on every backend and in every run of that seed."""
    parts, noise_at, dist_at = [], -1, -1
    if sc.noisy:
        dt = 0.5 / sc.noise_bandwidth
        m = int(math.floor(sc.t_end / dt)) + 2
        # linear interpolation between independent samples has the variance ((1 - f)^2 + f^2)
        # sigma^2, 2/3 sigma^2 on average over f: the samples' std is sqrt(3/2) times the
        # setting, so that the noise the law sees has the set std, averaged over time
        table = np.random.default_rng(sc.noise_seed).standard_normal((m, 2 * n)) * math.sqrt(1.5)
        table[:, :n] *= sc.noise_q
        table[:, n:] *= sc.noise_qd
        noise_at = 0
        parts.append(np.r_[dt, m, table.ravel()])
    if sc.disturbed:
        start, stop = sc.disturbance_window if sc.disturbance_window is not None else (0.0, math.inf)
        dist_at = sum(p.size for p in parts)
        parts.append(np.array([start, stop, sc.disturbance_frequency, *sc.disturbance]))
    return (np.concatenate(parts) if parts else np.empty(0)), noise_at, dist_at


def _measured_q(exo: tuple[np.ndarray, int, int], t: float, q: np.ndarray) -> np.ndarray:
    """The q the controller sees at t (integrator.measured's arithmetic, in numpy): what a
    design at a segment's start is made at."""
    values, noise_at, _ = exo
    if noise_at < 0:
        return q.copy()
    n = q.shape[0]
    dt, m = values[noise_at], int(values[noise_at + 1])
    table = values[noise_at + 2 : noise_at + 2 + m * 2 * n].reshape(m, 2 * n)
    i = min(max(int(math.floor(t / dt)), 0), m - 2)
    f = min(max(t / dt - i, 0.0), 1.0)
    return q + (1.0 - f) * table[i, :n] + f * table[i + 1, :n]


def _with_exogenous(cp: np.ndarray, exo: tuple[np.ndarray, int, int]) -> np.ndarray:
    """``cp`` with the exogenous inputs of :func:`_exogenous` after it and their offsets set."""
    values, noise_at, dist_at = exo
    if not values.size:
        return cp
    if noise_at >= 0:
        cp[L.CP_NOISE] = cp.size + noise_at
    if dist_at >= 0:
        cp[L.CP_DIST] = cp.size + dist_at
    return np.concatenate([cp, values])


@njit(cache=True, nogil=True)
def _derive(pp_pre, pp_post, t_switch, traj, t, Y):
    """Per sample, the columns: actual end-effector (xe, ye), slow (rigid) end-effector, desired
    task state [5], tip deflections u1, u2, energy, momentum (Px, Py, Lz)."""
    ns = Y.shape[0]
    n = ig.coordinates(pp_pre)
    N = (n - 5) // 2
    out = np.empty((ns, 2 + 2 + 5 + 2 + 1 + 3))
    w = k.workspace(N)
    rE = w[3][3]  # the payload position (kernel.workspace)
    q = np.empty(n)
    qd = np.empty(n)
    JR = np.empty((5, 5))
    kap, ps, psd = np.empty(5), np.empty(5), np.empty(5)
    pd = np.empty(5)
    pd1 = np.empty(5)
    pd2 = np.empty(5)
    o = k.offsets(N)
    for i in range(ns):
        pp = pp_pre if t[i] < t_switch else pp_post
        for j in range(n):
            q[j] = Y[i, j]
            qd[j] = Y[i, n + j]
        T, V, px, py, lz = k.energy_momentum_ws(pp, q, qd, w)
        out[i, 0] = rE[0]  # the geometry of (q, q') is left in w
        out[i, 1] = rE[1]
        rigid_kinematics(pp, q, qd, JR, kap, ps, psd)  # p_s_bar: the end-effector at q_F = 0
        out[i, 2] = ps[3]
        out[i, 3] = ps[4]
        quintic(traj, t[i], pd, pd1, pd2)
        u1 = 0.0
        u2 = 0.0
        for j in range(N):
            u1 += pp[o[3] + 2 + j] * q[5 + j]
            u2 += pp[o[8] + 2 + j] * q[5 + N + j]
        for c in range(5):
            out[i, 4 + c] = pd[c]
        out[i, 9] = u1
        out[i, 10] = u2
        out[i, 11] = T + V
        out[i, 12] = px
        out[i, 13] = py
        out[i, 14] = lz
    return out


def _columns(t, Y, U, derived, modes, nshift=0, law_states=()) -> dict[str, np.ndarray]:
    """The recorded time series, one array per stored column (``nshift`` reference-shift states,
    then the law's own states, named ``law_states``, follow the coordinates in Y)."""
    names = coordinate_names(modes)
    n = len(names)
    aux = Y[:, Y.shape[1] - ig.NAUX :]
    shifted = nshift > 0  # the controller has the reference-shift states
    cols: dict[str, np.ndarray] = {"t": t}
    for i, name in enumerate(names):
        cols[name] = Y[:, i]
    for i, name in enumerate(names):
        cols[f"{name}_dot"] = Y[:, n + i]
    cols["xe"], cols["ye"] = derived[:, 0], derived[:, 1]
    cols["xe_rigid"], cols["ye_rigid"] = derived[:, 2], derived[:, 3]
    for c, name in enumerate(TASK_NAMES):
        cols[f"{name}_d"] = derived[:, 4 + c]
    slow = {"xb": Y[:, 0], "yb": Y[:, 1], "theta0": Y[:, 2], "xe": derived[:, 2], "ye": derived[:, 3]}
    for c, name in enumerate(TASK_NAMES):
        cols[f"e_{name}"] = slow[name] - derived[:, 4 + c]
    cols["e_xe_actual"] = derived[:, 0] - derived[:, 7]
    cols["e_ye_actual"] = derived[:, 1] - derived[:, 8]
    for c, name in enumerate(SHIFT_NAMES):  # the reference shift s (zero without that fast part)
        cols[name] = Y[:, 2 * n + c] if shifted else np.zeros(len(t))
    for c, name in enumerate(law_states):  # the law's own states (an adaptive law's estimates, ...)
        cols[name] = Y[:, 2 * n + nshift + c]
    cols["u1_tip"], cols["u2_tip"] = derived[:, 9], derived[:, 10]
    for c, name in enumerate(INPUT_NAMES):
        cols[name] = U[:, c]
    cols["energy"] = derived[:, 11]
    cols["work"] = aux[:, 0]
    cols["dissipated"] = aux[:, 1]
    cols["px"], cols["py"], cols["lz"] = derived[:, 12], derived[:, 13], derived[:, 14]
    cols["impulse_x"], cols["impulse_y"], cols["angular_impulse"] = aux[:, 2], aux[:, 3], aux[:, 4]
    return cols


STATIC_SIN = 2.0 * SINGULAR_SIN  # |sin(theta2)| a study's start, goal and path keep: 1.15 deg from straight or folded
# tip deflection / link length beyond which the small-deflection model is flagged: there the terms
# the assumed-mode model leaves out (the beam's axial shortening, 0.62 (u/L)^2 of its length for the
# first mode, and the second order of the linearised rotation by the tip slope, 1.38 u/L) reach
# about 1.5-2% of the link's length
VALID_DEFLECTION = 0.15


def static_problems(robot: RobotParams, scenario: ScenarioParams, impact: ImpactParams) -> list[tuple[str, str]]:
    """What a run of this set-up could only fail on, found without running it, as (dotted key,
    message) pairs: an initial or goal end-effector out of the arm's reach or at a straight (or
    folded) arm, where the task Jacobian is singular and the elbow branch undefined; a desired
    path (the straight task-space segment of the quintic) that leaves the reach or comes within
    1.15 deg of a straight or folded arm (|sin theta2| < 0.02); an impact at or
    after t_end, or a blackout that lasts to t_end (every metric is taken after it)."""
    out: list[tuple[str, str]] = []
    start, goal = np.array(scenario.start_task()), np.array(scenario.goal_task())

    def problem(task) -> str:
        try:
            qr = inverse_kinematics(robot, task, elbow=scenario.elbow)
        except KinematicsError as exc:
            return str(exc)
        if abs(np.sin(qr[4])) < STATIC_SIN:
            return (f"end-effector ({task[3]:.4g}, {task[4]:.4g}) m needs a straight or folded arm (theta2 = "
                    f"{np.degrees(qr[4]):.4g} deg, |sin theta2| = {abs(np.sin(qr[4])):.2g} < {STATIC_SIN:g}): the "
                    "task Jacobian is singular there (its inverse grows like 1 / sin theta2)")
        return ""

    for key, task in (("scenario.end_effector", start), ("scenario.goal_end_effector", goal)):
        text = problem(task)
        if text:
            out.append((key, text))
    if not out:
        for x in np.linspace(0.0, 1.0, 65)[1:-1]:
            text = problem(start + x * (goal - start))
            if text:
                out.append(("scenario.goal_end_effector",
                            f"the desired path from the initial to the goal task state leaves the arm's reach "
                            f"{100 * x:.0f}% of the way: {text}"))
                break
    out += impact_problems(scenario, impact)
    if scenario.record_dt > scenario.t_end:
        out.append(("scenario.record_dt", f"expected at most scenario.t_end = {scenario.t_end:g} s, "
                                          f"got {scenario.record_dt:g} s"))
    return out


def impact_problems(scenario: ScenarioParams, impact: ImpactParams) -> list[tuple[str, str]]:
    """The part of :func:`static_problems` that the impact's timing decides."""
    if not impact.enabled:
        return []
    if impact.t >= scenario.t_end:
        return [("impact.t", f"expected an impact before scenario.t_end = {scenario.t_end:g} s, "
                             f"got {impact.t:g} s (set impact.enabled = false for none)")]
    if impact.t + impact.duration >= scenario.t_end:
        return [("impact.duration", f"the blackout lasts to t = {impact.t + impact.duration:g} s, at or after "
                                    f"scenario.t_end = {scenario.t_end:g} s: nothing after it to measure")]
    return []


RAISE_ENV = "SRFM_RAISE_ERRORS"


def _compiled_marker() -> Path:
    """The file that says this version's kernels are compiled: in the compiled-code cache, which
    is keyed on the sources' content (any checkout of the same sources shares it)."""
    from . import compiled_cache_root

    return compiled_cache_root() / "srfm.compiled"


def warm_up() -> None:
    """Compile (or load from the cache) every kernel a study uses: short runs under both
    integrators, with and without the capture, and one linearisation."""
    from .analysis import closed_loop_poles

    short = dict(t_end=0.04, move=(0.0, 0.04))
    impact = ImpactParams(t=0.01, duration=0.01)
    for method in ("dop853", "radau"):
        simulate(RunConfig(delta=0.1, impact=impact, scenario=ScenarioParams(method=method, **short)))
    closed_loop_poles(RunConfig())
    # the fast part's solve and PBH test called from Python (damped beams, a failed design, the
    # paper's fast part): the runs above design in one compiled call
    from .controllers.composite import reference_lqr, reference_weights
    from .model.split import reference_design_model

    damped = Model(RobotParams(damping_ratio=0.01))
    q = initial_state(damped.robot, ScenarioParams().start_task())[0]
    A, B = reference_design_model(damped, q)
    reference_lqr(A, B, *reference_weights(damped, q, 2e-2, 1e-6, 1e-6, 1.6e-2, 0.2, "actual"))
    from .controllers import REGISTRY

    for cls in REGISTRY.values():  # every built-in law (each is compiled on its own)
        if cls.law is not None:
            cls.law.handle()
    from .controllers.plugins import smoke_check

    smoke_check(RunConfig())  # what srfm validate runs for a plug-in


def ensure_compiled(notify=None) -> None:
    """Make sure the compiled kernels of this version are in the cache; the first time on a
    machine (minutes) tell ``notify`` first, later calls cost a file check."""
    marker = _compiled_marker()
    if marker.exists():
        return
    if notify is not None:
        notify("compiling the numerical kernels for this installation (once; about 3 minutes on a 2-core machine, "
               "later runs load them in about a second)")
    warm_up()
    try:
        marker.parent.mkdir(parents=True, exist_ok=True)
        marker.touch()
    except OSError:
        pass  # an unwritable cache: numba compiles in memory, the notice comes again next time


def simulate(config: RunConfig) -> RunResult:
    """Run one closed-loop simulation; failures come back as a status, never as an exception.

    An :class:`~srfm_cli.errors.SrfmError` (a set-up the run cannot have, e.g. an unreachable
    goal) gives status ``failed``; any other exception is a defect of srfm, not of the run, and
    gives status ``error`` with its traceback in ``RunResult.traceback`` (a study goes on). With
    the environment variable ``SRFM_RAISE_ERRORS=1`` such an exception propagates instead (the
    tests run that way)."""
    wall0 = time.perf_counter()
    try:
        return _simulate(config, wall0)
    except SrfmError as exc:
        return _failed(str(exc), wall0)
    except Exception as exc:
        if os.environ.get(RAISE_ENV, "") not in ("", "0"):
            raise
        result = _failed(f"{type(exc).__name__}: {exc}", wall0)
        result.status = "error"
        result.traceback = traceback.format_exc()
        return result


def _failed(reason: str, wall0: float) -> RunResult:
    return RunResult("failed", reason, (), np.empty((0, 0)), {}, {"wall_s": time.perf_counter() - wall0})


def _simulate(config: RunConfig, wall0: float) -> RunResult:
    sc, known, ctrl = config.scenario, config.impact, config.controller
    plant_robot, imp = config.plant_params()  # the plant's; ``known``: the object the controllers know
    nominal_pre = Model(config.robot)
    plant_pre = Model(plant_robot)
    captured = imp.enabled and 0.0 <= imp.t < sc.t_end
    nominal_post = Model(post_impact_robot(config.robot, known)) if captured else nominal_pre
    plant_post = Model(post_impact_robot(plant_robot, imp)) if captured else plant_pre
    traj = pack_quintic(sc.start_task(), sc.goal_task(), *sc.move)
    q0, qd0 = initial_state(config.robot, sc.start_task(), elbow=sc.elbow)
    inverse_kinematics(config.robot, sc.goal_task(), elbow=sc.elbow)  # the goal must be reachable
    n = nominal_pre.n
    nz = ctrl.state_size
    nrec = int(math.floor(sc.t_end / sc.record_dt + 1e-9)) + 1
    rec_t = np.arange(nrec) * sc.record_dt
    Y = np.full((nrec, 2 * n + nz + ig.NAUX), np.nan)
    U = np.full((nrec, 5), np.nan)

    if captured:
        t_resume = min(imp.t + imp.duration, sc.t_end)
        segments = [_Segment(0.0, imp.t, plant_pre, nominal_pre), _Segment(imp.t, t_resume, plant_post, None)]
        if t_resume < sc.t_end:
            segments.append(_Segment(t_resume, sc.t_end, plant_post, nominal_post, (known.mass, known.inertia)))
    else:
        t_resume = 0.0
        segments = [_Segment(0.0, sc.t_end, plant_pre, nominal_pre)]

    update = getattr(ctrl, "lqr_update", 0.0) if ctrl.lqr_enabled else 0.0
    if update > 0:  # reschedule the LQR gain along the motion: split the controlled segments
        split = []
        for seg in segments:
            edges = [seg.t0]
            if seg.nominal is not None:
                k_ = 1
                while seg.t0 + k_ * update < seg.t1 - 1e-9:
                    edges.append(seg.t0 + k_ * update)
                    k_ += 1
            edges.append(seg.t1)
            split += [_Segment(a, b, seg.plant, seg.nominal, seg.object)
                      for a, b in zip(edges[:-1], edges[1:], strict=True)]
        segments = split

    y = np.concatenate([q0, qd0, np.zeros(nz + ig.NAUX)])
    counters = np.zeros(3, dtype=np.int64)
    u_hold = np.zeros(5 + ctrl.law_states)  # the zero-order hold's current sample (input, law-state rates)
    law = ctrl.compiled_law()
    exo = _exogenous(sc, n)
    steps_by_method = [0, 0]  # accepted steps under the explicit and the implicit method
    switch_t = math.nan  # method "auto": when the explicit method found the loop stiff
    starts = []  # (t, y, plant) at the start of every segment, for the audit
    status, reason, ri = ig.ST_OK, "", 0
    jump = {}
    notes: list[str] = []  # what the controller's designs found (e.g. an uncontrollable mode)
    t_reached = 0.0
    for seg in segments:
        if captured and seg.t0 == imp.t and seg.nominal is None:
            y[n : 2 * n], residual = capture(plant_pre.p, plant_post.p, y[:n].copy(), y[n : 2 * n].copy(),
                                             object_state(imp))
            jump = {"jump_momentum_residual": float(residual)}
        starts.append((seg.t0, y.copy(), seg.plant))
        active = seg.nominal is not None and ctrl.active
        if active:
            seg_notes: list[str] = []
            cp = ctrl.pack(Design(seg.nominal, _measured_q(exo, seg.t0, y[:n]), traj), seg_notes)
            notes += [f"t = {seg.t0:g} s: {note}" for note in seg_notes]
            pn = seg.nominal.p
            if seg.object is not None:
                pn = pn.copy()
                pn[k.P_MO], pn[k.P_IO] = seg.object
            # (the law sees the plant's own state unless there is measurement noise)
            cp[L.CP_SHARE] = 1.0 if cp[L.CP_MODEL] == L.MODEL_COUPLED and not sc.noisy and \
                _mass_linear(seg.plant.p, pn, y, n) else 0.0
        else:
            cp = np.zeros(controller_size(2 * nominal_pre.modes, 0))
            pn = nominal_pre.p
        cp = _with_exogenous(cp, exo)
        limits = (sc.rtol, sc.atol, sc.dt, sc.max_steps, sc.divergence_bound, counters)
        hold = (ctrl.control_period, seg.t0)
        before = int(counters[1])
        if sc.method == "radau":
            code, t_reached, y, ri = radau_segment(seg.plant.p, cp, law, pn, active, *hold, True, u_hold, y, seg.t0, seg.t1,
                                                   rec_t, Y, U, ri, *limits)
            steps_by_method[1] += int(counters[1]) - before
        else:
            tableau = ig.TABLEAUS["dop853" if sc.method == "auto" else sc.method]
            code, t_reached, y, ri = ig.rk_segment(seg.plant.p, cp, law, pn, active, *hold, True, u_hold, y, seg.t0,
                                                   seg.t1, rec_t, Y, U, ri, *limits, *tableau)
            steps_by_method[0] += int(counters[1]) - before
            if code == ig.ST_STIFF and sc.method == "auto":
                # stiff from here on: Radau from the last accepted step to the segment's end
                if math.isnan(switch_t):
                    switch_t = t_reached
                before = int(counters[1])
                code, t_reached, y, ri = radau_segment(seg.plant.p, cp, law, pn, active, *hold, False, u_hold, y,
                                                       t_reached, seg.t1, rec_t, Y, U, ri, *limits)
                steps_by_method[1] += int(counters[1]) - before
        if code != ig.ST_OK:
            status, reason = code, f"t = {t_reached:.4f} s: {ig.STATUS_TEXT[code]}"
            break
    if status == ig.ST_OK and ri == nrec - 1 and abs(rec_t[-1] - sc.t_end) < 1e-9:
        # the final instant closes the record; the input is the law evaluated there, or under a
        # zero-order hold the sample held since the last sample instant
        Y[ri] = y
        if active and ctrl.control_period > 0.0:
            U[ri] = u_hold[:5]
        else:
            _, U[ri], _ = ig.rhs_vector(sc.t_end, y, segments[-1].plant.p, cp, law, pn, active, False, u_hold)
        ri += 1
    filled = np.all(np.isfinite(Y), axis=1)
    filled[ri:] = False
    t = rec_t[filled]
    Yf, Uf = Y[filled], U[filled]
    derived = _derive(plant_pre.p, plant_post.p, imp.t if captured else np.inf, traj, t, Yf)
    cols = _columns(t, Yf, Uf, derived, config.robot.modes, ctrl.shift_states, ctrl.state_columns())
    beyond, why = _deflection_check(cols, config.robot, notes)
    if status == ig.ST_OK:
        status, reason = beyond, why
    # one float block, column-major: the store hands each column to pyarrow as it is
    block = np.empty((len(t), len(cols)), order="F")
    for i, values in enumerate(cols.values()):
        block[:, i] = values
    metrics = channel_metrics(t, cols, t_resume, sc.tail) if len(t) else {}
    metrics.update(_audit(cols, starts, segments, n))
    metrics.update(jump)
    stats = {
        "wall_s": time.perf_counter() - wall0,
        "rhs_evaluations": int(counters[0]),
        "steps": int(counters[1]),
        "rejected_steps": int(counters[2]),
        "steps_explicit": steps_by_method[0],
        "steps_implicit": steps_by_method[1],
        "method_switch_t": switch_t,
        "t_reached": float(t_reached if status != ig.ST_OK else sc.t_end),
    }
    return RunResult(_status_of(status), reason, tuple(cols), block, metrics, stats, "; ".join(notes))


def _deflection_check(cols: dict[str, np.ndarray], robot: RobotParams, notes: list[str]) -> tuple[int, str]:
    """The small-deflection (assumed-mode) model's range: a tip deflection beyond
    ``VALID_DEFLECTION`` of the link's length flags the run in ``notes`` (its figures are
    qualitative there); beyond the length itself the numbers mean nothing, and the status to
    give the run is diverged. Returns (status, reason)."""
    t = cols["t"]
    for link, length in ((1, robot.L1), (2, robot.L2)):
        u = np.abs(cols[f"u{link}_tip"])
        if not len(u):
            continue
        i = int(np.argmax(u))
        if u[i] > length:
            notes.append(f"model validity: the tip deflection of link {link} passed the link's length")
            return ig.ST_DIVERGED, (f"t = {t[i]:.4f} s: the tip deflection of link {link} reached {u[i]:.3g} m, more "
                                    f"than the link's length ({length:g} m): far outside the small-deflection model")
        if u[i] > VALID_DEFLECTION * length:
            notes.append(f"model validity: the tip deflection of link {link} reached {u[i]:.3g} m at t = {t[i]:.2f} s, "
                         f"{u[i] / length:.0%} of its length, beyond the small-deflection model's range "
                         f"({VALID_DEFLECTION:.0%}): the results past it are qualitative")
    return ig.ST_OK, ""


def _audit(cols: dict[str, np.ndarray], starts, segments, n) -> dict:
    """Largest relative energy-balance and momentum-balance residual over the run's segments."""
    t = cols["t"]
    if len(t) == 0:
        return {}
    t0 = np.array([start[0] for start in starts])
    t1 = np.array([seg.t1 for seg in segments[: len(starts)]])
    y0 = np.stack([start[1] for start in starts])
    plants = np.stack([start[2].p for start in starts])  # (a robot's packed length is its modes')
    mom = np.column_stack([cols["px"], cols["py"], cols["lz"]])
    imp = np.column_stack([cols["impulse_x"], cols["impulse_y"], cols["angular_impulse"]])
    e_worst, m_worst = _audit_residuals(np.ascontiguousarray(t), *(np.ascontiguousarray(cols[c]) for c in (
        "energy", "work", "dissipated")), mom, imp, t0, t1, y0, plants, n)
    return {"audit_energy": e_worst, "audit_momentum": m_worst}


@njit(cache=True, nogil=True)
def _audit_residuals(t, energy, work, diss, mom, imp, t0, t1, y0, plants, n):
    """(energy, momentum) balance residuals of :func:`_audit`: per segment [t0, t1) (the last
    closed at t_end), max |E - E0 - (W - W0) + (D - D0)| over max(|E|, |W - W0|), and
    max |P - P0 - (I - I0)| over max(|P|, |I - I0|), with E0, P0 of the segment's plant
    (``plants[s]``) at its start state ``y0[s]`` and [W0, D0, I0] its auxiliary states; the
    largest over the segments."""
    e_worst = 0.0
    m_worst = 0.0
    last = t0.size - 1
    E0 = np.empty(t0.size)
    M0 = np.empty((t0.size, 3))
    aux0 = y0[:, y0.shape[1] - ig.NAUX :]
    for s in range(t0.size):
        T, V, px, py, lz = k.energy_momentum(plants[s], y0[s, :n].copy(), y0[s, n : 2 * n].copy())
        E0[s] = T + V
        M0[s, 0], M0[s, 1], M0[s, 2] = px, py, lz
    for s in range(t0.size):
        seen = False
        e_nan = m_nan = False  # (a segment with a NaN residual is left out, as numpy's max and Python's did)
        e_max = w_max = r_max = p_max = i_max = d_max = 0.0
        for i in range(t.size):
            if not (t[i] >= t0[s] - 1e-12 and (t[i] < t1[s] - 1e-12 or s == last)):
                continue
            seen = True
            res = (energy[i] - E0[s]) - (work[i] - aux0[s, 0]) + (diss[i] - aux0[s, 1])  # E - E0 - (W - W0) + (D - D0)
            e_max = max(e_max, abs(energy[i]))
            w_max = max(w_max, abs(work[i] - aux0[s, 0]))
            r_max = max(r_max, abs(res))
            e_nan = e_nan or np.isnan(res) or np.isnan(energy[i]) or np.isnan(work[i] - aux0[s, 0])
            for c in range(3):
                impulse = imp[i, c] - aux0[s, 2 + c]
                p_max = max(p_max, abs(mom[i, c]))
                i_max = max(i_max, abs(impulse))
                d = mom[i, c] - M0[s, c] - impulse
                d_max = max(d_max, abs(d))
                m_nan = m_nan or np.isnan(d) or np.isnan(mom[i, c]) or np.isnan(impulse)
        if seen and not e_nan:
            e_worst = max(e_worst, r_max / max(e_max, w_max, 1e-12))
        if seen and not m_nan:
            m_worst = max(m_worst, d_max / max(p_max, i_max, 1e-12))
    return e_worst, m_worst
