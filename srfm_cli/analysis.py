"""Linearised closed-loop eigenvalues of a run's controller, before and after the capture.

The closed loop is linearised at rest at a design pose with its reference held there (an
equilibrium): before the capture at the initial pose (robot alone), after it at the desired
pose at the impact instant (robot plus object, the controller designed there, as when
control resumes after the blackout). The Jacobians are central differences of the compiled
right-hand side that the simulation integrates (plant, law and the controller's own states),
so what they show is what a run does near that pose.

A continuous law (``control_period`` 0) is judged by the eigenvalues lambda of that Jacobian.
A sampled law (a zero-order hold of period Tc) is judged by its map over one period, the
sample taken at the period's start and held: x_{k+1} = (Phi + Gamma K) x_k with
[[Phi, Gamma], [0, I]] = expm([[A, B], [0, 0]] Tc), A the plant's Jacobian with the input held
(the reference shift, if any, evolving), B its Jacobian in the held input and K the law's in the
sampled state. Its eigenvalues mu are shown as lambda = ln(mu) / Tc, so that Re(lambda) < 0 means
|mu| < 1 in both cases.

Each eigenvalue carries an error estimate: the largest distance to the same eigenvalue of the
Jacobians with difference steps 10 times larger and 10 times smaller. The verdict is "stable"
when every Re(lambda) + error < 0, "unstable" when some Re(lambda) - error > 0, "marginal"
otherwise (an undamped mode within the estimate's reach).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import integrator as ig
from .controllers import Design
from .model.impact import post_impact_robot
from .model.robot import SHIFT_NAMES, Model, coordinate_names, inverse_kinematics
from .trajectory import evaluate, pack_quintic

STEP = 1e-7  # the central difference's relative step; the error estimate uses 10x and 0.1x


@dataclass(frozen=True)
class Mode:
    """One eigenvalue (of a complex pair, the one with positive imaginary part)."""

    eigenvalue: complex
    error: float  # estimated error of the eigenvalue [1/s]
    dominant: str  # the coordinate (or controller state) with the largest share of the mode
    flexible: bool  # the beams' modal amplitudes hold most of the mode

    @property
    def frequency(self) -> float:
        """Undamped natural frequency |lambda| [rad/s]."""
        return abs(self.eigenvalue)

    @property
    def damping_ratio(self) -> float:
        """-Re(lambda) / |lambda| (negative: growing)."""
        return -self.eigenvalue.real / abs(self.eigenvalue) if self.eigenvalue != 0 else 0.0

    @property
    def oscillatory(self) -> bool:
        """A complex pair: its imaginary part is beyond the eigenvalue's error and round-off."""
        return self.eigenvalue.imag > max(self.error, 1e-9 * abs(self.eigenvalue))


@dataclass(frozen=True)
class PoleSet:
    point: str  # "before capture" | "after capture"
    eigenvalues: np.ndarray  # lambda [1/s] (a sampled loop: ln(mu) / Tc)
    errors: np.ndarray  # each eigenvalue's estimated error [1/s]
    modes: tuple[Mode, ...]  # every complex pair once and every real eigenvalue
    notes: tuple[str, ...]
    locked: np.ndarray  # the beams' locked-joint frequencies at the pose [rad/s]
    control_period: float = 0.0  # > 0: the eigenvalues are those of the map over one period [s]
    smc_gain: float | None = None  # SMC: the switching gain k at rest at the pose (f* = 0: g* + alpha)
    smc_condition: float | None = None  # SMC: cond(M_O) of the rigid nominal task-space inertia there

    @property
    def max_real(self) -> float:
        return float(np.max(self.eigenvalues.real))

    @property
    def slowest(self) -> Mode:
        """The mode with the largest real part."""
        return max(self.modes, key=lambda m: m.eigenvalue.real)

    @property
    def tolerance(self) -> float:
        """The error estimate of the largest real part [1/s]."""
        return self.slowest.error

    @property
    def verdict(self) -> str:
        """"stable", "unstable" or "marginal" (an eigenvalue whose real part is within its error
        of zero, and none beyond it: e.g. beams left as undamped zero dynamics)."""
        re, err = self.eigenvalues.real, self.errors
        if np.any(re - err > 0.0):
            return "unstable"
        return "stable" if np.all(re + err < 0.0) else "marginal"

    def flexible_pairs(self) -> list[Mode]:
        return [m for m in self.modes if m.flexible and m.oscillatory]


def _modes(eig: np.ndarray, err: np.ndarray, vec: np.ndarray, n: int, nz: int, names: list[str],
           fmax: float, nshift: int = 0) -> tuple[Mode, ...]:
    """Label each eigenvalue by its eigenvector's position part: modal amplitudes as tip
    deflections (x 2, the cantilever tip value), angles as arcs of 1 m, the shift as itself. A
    mode is flexible when the modal amplitudes hold most of it and its frequency is below
    ``fmax`` (1.5 times the highest locked-joint beam frequency: above it are the servo's own
    error dynamics, which move the beams too). Controller states: ``nshift`` of the reference
    shift (the shift s labels them, not its rate), then the law's own."""
    scale = np.ones(n + nz)
    scale[5:n] = 2.0
    out = []
    for lam, e, v in zip(eig, err, vec.T, strict=True):
        if lam.imag < 0:
            continue
        pos = np.abs(np.r_[v[:n], v[2 * n : 2 * n + nshift][:5], v[2 * n + nshift : 2 * n + nz]])
        pos = pos * scale[: pos.shape[0]]
        share = pos**2 / max(np.sum(pos**2), 1e-300)
        flexible = bool(np.sum(share[5:n]) > 0.5 and abs(lam) < fmax)
        out.append(Mode(complex(lam), float(e), names[int(np.argmax(share))], flexible))
    return tuple(sorted(out, key=lambda m: (m.frequency, m.eigenvalue.imag)))


def _central_jacobian(f, x0: np.ndarray, step: float) -> np.ndarray:
    """d f / d x at x0 by central differences of relative step ``step``."""
    cols = []
    for j in range(x0.shape[0]):
        h = step * max(1.0, abs(x0[j]))
        xp, xm = x0.copy(), x0.copy()
        xp[j] += h
        xm[j] -= h
        cols.append((f(xp) - f(xm)) / (2.0 * h))
    return np.column_stack(cols)


def _loop_matrix(t, y0, m, pp, cp, law, pn, active, control_period, step, held_rates=slice(0, 0)) -> np.ndarray:
    """The matrix whose eigenvalues judge the loop: the Jacobian of the continuous closed loop
    (``control_period`` 0), or the sampled loop's map over one hold period (its eigenvalues mu;
    :func:`_eigen` turns them into ln(mu) / Tc). Under the hold, the sample is the input and the
    rates of the law's own states (rows ``held_rates`` of dy/dt)."""
    tail = y0[m:]
    nh = 5 + (held_rates.stop - held_rates.start)
    zero = np.zeros(nh)

    def state(x):
        return np.r_[x, tail]

    if control_period <= 0.0:
        return _central_jacobian(lambda x: ig.rhs_vector(t, state(x), pp, cp, law, pn, active, False, zero)[0][:m],
                                 y0[:m], step)

    def sample(x):
        dy, u, _ = ig.rhs_vector(t, state(x), pp, cp, law, pn, active, False, zero)
        return np.r_[u, dy[held_rates]]

    v0 = sample(y0[:m])
    A = _central_jacobian(lambda x: ig.rhs_vector(t, state(x), pp, cp, law, pn, active, True, v0)[0][:m], y0[:m], step)
    B = _central_jacobian(lambda v: ig.rhs_vector(t, y0, pp, cp, law, pn, active, True, v)[0][:m], v0, step)
    K = _central_jacobian(sample, y0[:m], step)
    from scipy.linalg import expm

    aug = np.zeros((m + nh, m + nh))
    aug[:m, :m], aug[:m, m:] = A, B
    E = expm(aug * control_period)
    return E[:m, :m] + E[:m, m:] @ K


def _eigen(M: np.ndarray, control_period: float) -> tuple[np.ndarray, np.ndarray]:
    """(lambda, eigenvectors) of a loop matrix: its eigenvalues, or ln(mu) / Tc of a period's map."""
    mu, vec = np.linalg.eig(M)
    if control_period <= 0.0:
        return mu, vec
    lam = (np.log(np.maximum(np.abs(mu), 1e-300)) + 1j * np.angle(mu)) / control_period
    return lam, vec


def _matched_distance(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """For each eigenvalue of ``a``, its distance to the eigenvalue of ``b`` it is paired with (the
    pairing of least total distance)."""
    from scipy.optimize import linear_sum_assignment

    d = np.abs(a[:, None] - b[None, :])
    d = np.where(np.isfinite(d), d, 1e300)
    rows, cols = linear_sum_assignment(d)
    out = np.empty(len(a))
    out[rows] = d[rows, cols]
    return out


def loop_eigenvalues(t, y0, m, pp, cp, law, pn, active, control_period=0.0, held_rates=slice(0, 0)):
    """(lambda, errors, eigenvectors) of the loop at (t, y0): ``m`` states (q, q', controller
    states) of y0; errors the largest distance to the eigenvalues at 10x and 0.1x the step.
    ``held_rates``: the rows of dy/dt of the law's own states (held with the input under a hold)."""
    args = (t, y0, m, pp, cp, law, pn, active, control_period)
    lam, vec = _eigen(_loop_matrix(*args, STEP, held_rates), control_period)
    err = np.zeros(len(lam))
    for factor in (10.0, 0.1):
        other, _ = _eigen(_loop_matrix(*args, STEP * factor, held_rates), control_period)
        err = np.maximum(err, _matched_distance(lam, other))
    return lam, err, vec


def closed_loop_poles(config) -> list[PoleSet]:
    """Eigenvalues of the closed loop of ``config`` (a :class:`~srfm_cli.simulate.RunConfig`)
    linearised at rest before and after the capture."""
    sc, imp, ctrl = config.scenario, config.impact, config.controller
    robot = config.robot
    traj = pack_quintic(sc.start_task(), sc.goal_task(), *sc.move)
    plant, plant_impact = config.plant_params()  # (``imp``: the object as the controllers know it)
    points = [("before capture", 0.0, robot, plant)]
    if plant_impact.enabled and plant_impact.t < sc.t_end:
        points.append(("after capture", plant_impact.t, post_impact_robot(robot, imp),
                       post_impact_robot(plant, plant_impact)))
    n = robot.dof
    nz = ctrl.state_size
    nsh = ctrl.shift_states
    names = [*coordinate_names(robot.modes), *SHIFT_NAMES[: min(nsh, 5)], *ctrl.state_columns()]
    out = []
    for label, t, nominal_robot, plant_robot in points:
        task = evaluate(traj, [t])[0][0]
        q = np.zeros(n)
        q[:5] = inverse_kinematics(robot, task, elbow=sc.elbow)
        held = pack_quintic(task, task, 0.0, 0.0)  # the reference held at the pose
        nominal, plant = Model(nominal_robot), Model(plant_robot)
        notes: list[str] = []
        cp = ctrl.pack(Design(nominal, q.copy(), held), notes)
        y = np.r_[q, np.zeros(n + nz + ig.NAUX)]
        m = 2 * n + nz
        held = slice(2 * n + ctrl.shift_states, m)
        eig, err, vec = loop_eigenvalues(t, y, m, plant.p, cp, ctrl.compiled_law(), nominal.p, ctrl.active,
                                         ctrl.control_period, held)
        H = nominal.mass_matrix(q)
        locked = np.sort(np.sqrt(np.linalg.eigvals(np.linalg.solve(H[5:, 5:], nominal.K_FF)).real))
        gain = cond = None
        from .controllers.smc_lqr import SmcLqr

        if isinstance(ctrl, SmcLqr):
            gain, cond = _smc_gain_at_rest(nominal, q, cp)
        out.append(PoleSet(label, eig, err, _modes(eig, err, vec, n, nz, names, 1.5 * locked[-1], nsh), tuple(notes),
                           locked, ctrl.control_period, gain, cond))
    return out


def _smc_gain_at_rest(model: Model, q: np.ndarray, cp: np.ndarray) -> tuple[float, float]:
    """The SMC's switching gain k_1 (= g* + alpha at rest) and cond(M_O) of the rigid nominal
    task-space inertia at the pose, from the compiled gain law."""
    from .controllers import layout as L
    from .controllers.smc_lqr import smc_switching_gain
    from .model.split import slow_model

    s = slow_model(model, q, np.zeros(model.n), "rigid")
    k = np.empty(5)
    prm = np.ascontiguousarray(cp[L.CP_PRM : L.CP_PRM + int(cp[L.CP_NPRM])])
    smc_switching_gain(prm, s.M, s.Minv @ s.Cp, s.Cp, k, np.empty((5, 5)), np.empty((5, 5)), np.empty(5), np.empty(5))
    return float(k[0]), float(np.linalg.cond(s.M, 2))
