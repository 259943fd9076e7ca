"""The srfm command line: a thin adapter over the library. Bad input: one line on stderr, exit 2."""

from __future__ import annotations

import contextlib
import json
import math
import os
from pathlib import Path
from typing import Annotated

import typer

from . import __version__
from .errors import SrfmError

# srfm's matrices are at most a few dozen rows: a BLAS call never gains from threads, and
# OpenBLAS's idle threads spin on the cores the runs need (measured on the main job with
# --jobs 2: 18.5 s of CPU for 11.7 s of wall time, against 12.9 s and 8.6 s single-threaded).
# Set before numpy and scipy load their OpenBLAS; a value the user set stays.
for _var in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "BLIS_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    help="Batch studies of post-impact NMPC-LQR and SMC-LQR control of a flexible-arm space robot.",
)


def console() -> None:
    """The ``srfm`` command: the application, then the process's end without Python's teardown.

    Once a command has finished, Python's own end of the process (every module's objects freed,
    numba's and LLVM's among them) took 0.13-0.16 s of every `srfm` process here, a seventh of a
    study's serial start. The command's work is done and its files closed by then; what the end
    still owes is done as Python does it, in its order (the threads that are not daemons joined
    and the executors' exit hooks run, ``threading._shutdown``; the ``atexit`` functions; stdout
    and stderr flushed), then the process exits with the command's code (``os._exit``). Only
    where `srfm` is the program: called from the ``srfm`` script or ``python -m srfm_cli`` (every
    frame above is a module's body or runpy's), on the main thread, with no profiler, tracer or
    monitoring tool set and no ``python -i``. A profiler or debugger that runs srfm
    (``python -m cProfile -m srfm_cli``, pdb, coverage) does its work after the command returns
    and gets Python's usual end, as does ``app`` called as a library."""
    import atexit
    import sys
    import threading

    try:
        app(prog_name="srfm")
    except SystemExit as exc:
        code = exc.code
        shutdown, run_exit = getattr(threading, "_shutdown", None), getattr(atexit, "_run_exitfuncs", None)
        if shutdown is None or run_exit is None or not _the_program(sys._getframe(1)):
            raise
        if code is not None and not isinstance(code, int):  # (a message: as Python prints it)
            print(code, file=sys.stderr)
            code = 1
        shutdown()
        run_exit()
        for stream in (sys.stdout, sys.stderr):
            with contextlib.suppress(Exception):  # (a closed pipe: the command's code stands)
                stream.flush()
        os._exit(code or 0)


def _the_program(frame) -> bool:
    """Whether the caller's ``frame`` is srfm run as the program (see :func:`console`): every frame
    from it up is a module's body or runpy's, and nothing else watches the process."""
    import sys
    import threading

    if sys.flags.inspect or sys.getprofile() is not None or sys.gettrace() is not None or \
            threading.current_thread() is not threading.main_thread():
        return False
    monitoring = getattr(sys, "monitoring", None)  # (Python 3.12: cProfile and coverage may use it)
    if monitoring is not None and any(monitoring.get_tool(i) is not None for i in range(6)):
        return False
    while frame is not None:
        if frame.f_code.co_name != "<module>" and frame.f_globals.get("__name__") != "runpy":
            return False
        frame = frame.f_back
    return True


def _fail(exc: Exception, code: int = 2):
    typer.echo(f"srfm: {exc}", err=True)
    raise typer.Exit(code) from None


def _version(value: bool):
    if value:
        typer.echo(f"srfm {__version__}")
        raise typer.Exit()


@app.callback()
def main(
    version: Annotated[bool, typer.Option("--version", callback=_version, is_eager=True, help="Print the version.")] = False,
):
    """srfm: study files in, a Parquet results store and reports out."""


# the settings whose problems srfm simulate reports under the option that sets them (by their
# parameter name or the last part of their study-file key)
_OPTION_OF = {"method": "--method", "control_period": "--control-period", "slow_model": "--slow-model",
              "fast": "--fast", "t_end": "--t-end", "record_dt": "--t-end", "kind": "CONTROLLER", "delta": "--delta",
              "t": "impact.t (5 s; see --t-end)", "duration": "impact.duration (0.3 s; see --t-end)"}


def _as_option(key: str, message: str) -> str:
    name = key.rsplit(".", 1)[-1]
    return f"{_OPTION_OF.get(name, key)}: {message}"


@app.command()
def simulate(
    controller: Annotated[str, typer.Argument(help=(
        "Controller kind, as a study's \\[controllers.NAME] kind (an unknown kind lists the known ones)."))] = "nmpc_lqr",
    slow_model: Annotated[str, typer.Option(help="Slow model the law inverts: coupled or rigid.")] = "coupled",
    lqr: Annotated[bool, typer.Option("--lqr/--no-lqr", help="Fast part on or off.")] = True,
    fast: Annotated[str, typer.Option(help=(
        "Fast part: reference (an LQR on the beams shifts the slow law's reference) or paper "
        "(the paper's LQR torque on the fast subsystem)."))] = "reference",
    delta: Annotated[float, typer.Option(help="Mass/inertia uncertainty of the plant, m -> (1 + delta) m.")] = 0.0,
    t_end: Annotated[float, typer.Option(help="Simulated time, s.")] = 20.0,
    method: Annotated[str, typer.Option(help="Integrator: auto (DOP853, Radau once stiff), dop853, dopri5 or radau.")] = "auto",
    control_period: Annotated[float, typer.Option(help="0: continuous; > 0: zero-order hold period, s.")] = 0.0,
    run: Annotated[tuple[Path, str] | None, typer.Option(
        "--run", help="Run a stored case again: STUDY_DIR RUN_ID (its configuration from the store; the other "
        "options are ignored). Its Figs. 2-5 go to STUDY_DIR/report/runs/RUN_ID/.", show_default=False)] = None,
):
    """Run the paper's scenario once (or a stored run again) and print the summary.

    Example: srfm simulate smc_lqr --fast paper --slow-model rigid --method radau
             srfm simulate --run results/uncertainty 3f2a9c0d41b7e655
    """
    from .controllers import make_controller
    from .params import ScenarioParams
    from .simulate import RunConfig
    from .simulate import simulate as run_one
    from .study import run_problems

    stored = None
    try:
        if run is not None:
            from .store import StudyStore
            from .study import config_from_resolved

            folder, run_id = run
            stored = StudyStore(folder).run_row(run_id)
            cfg = config_from_resolved(json.loads(stored["config_json"]))
        else:
            params = {"control_period": control_period}
            from .controllers.composite import Composite
            from .controllers.plugins import controller_class

            if issubclass(controller_class(controller), Composite):
                params.update(slow_model=slow_model, lqr=lqr, fast=fast)
            ctrl = make_controller(controller, **params)
            cfg = RunConfig(controller=ctrl, delta=delta, scenario=ScenarioParams(t_end=t_end, method=method))
            for key, message in run_problems(cfg):  # what a study file with these values is refused for
                _fail(_as_option(key, message))
    except SrfmError as exc:  # a parameter's message starts with its name
        name, _, message = str(exc).partition(": ")
        _fail(_as_option(name, message) if run is None and name in _OPTION_OF else exc)
    _ensure_compiled()
    result = run_one(cfg)
    ctrl = cfg.controller
    variant = "" if not hasattr(ctrl, "slow_model") else (
        f" (slow model {ctrl.slow_model}, fast part {ctrl.fast if ctrl.lqr else 'off'})")
    name = f"{stored['controller']}: {ctrl.kind}" if stored else ctrl.kind
    typer.echo(f"controller {name}{variant}, delta = {cfg.delta:g}")
    if cfg.plant:
        typer.echo("the plant departs from the controllers' model: "
                   + ", ".join(f"{k} = {v:.6g}" for k, v in cfg.plant))
    typer.echo(f"status: {result.status}" + (f" - {result.reason}" if result.reason else ""))
    if result.warning:
        typer.echo(f"warning: {result.warning}")
    st = result.stats
    typer.echo(
        f"wall time {st['wall_s'] * 1e3:.0f} ms (the first run of a process includes loading the compiled code), "
        f"{st.get('rhs_evaluations', 0)} right-hand-side evaluations, {st.get('steps', 0)} steps"
    )
    if stored is not None:
        _compare_with_stored(stored, result)
        try:
            _draw_rerun(run[0], run[1], stored, result)
        except SrfmError as exc:  # (a full disk, a read-only results root)
            _fail(exc)
    m = result.metrics
    if not m or "e_xb_max" not in m:
        raise typer.Exit(1 if result.status != "ok" else 0)
    typer.echo("errors after the blackout (slow task state vs desired) and tip deflections; lengths in mm, angles "
               "in deg (the store holds m and rad):")
    typer.echo(f"  {'channel':<17}{'max':>11}{'median':>11}{'last 5 s max':>14}")
    mm, deg = 1e3, 180 / math.pi
    rows = [("e_xb [mm]", "e_xb", mm), ("e_yb [mm]", "e_yb", mm), ("e_theta0 [deg]", "e_theta0", deg),
            ("e_xe [mm]", "e_xe", mm), ("e_ye [mm]", "e_ye", mm), ("e_xe_actual [mm]", "e_xe_actual", mm),
            ("e_ye_actual [mm]", "e_ye_actual", mm), ("u1_tip [mm]", "u1_tip", mm), ("u2_tip [mm]", "u2_tip", mm)]
    for label, key, f in rows:
        typer.echo(f"  {label:<17}{m[key + '_max'] * f:>11.3e}{m[key + '_median'] * f:>11.3e}"
                   f"{m[key + '_tail_max'] * f:>14.3e}")
    typer.echo("peak inputs: " + ", ".join(f"{u} {m[u + '_peak']:.3g}" for u in ("Fx", "Fy", "tau_b", "tau_1", "tau_2"))
               + " [N, N m]")
    typer.echo(f"physics audit: energy balance {m['audit_energy']:.1e}, momentum balance {m['audit_momentum']:.1e}"
               " (relative residuals)")
    raise typer.Exit(0 if result.status == "ok" else 1)


@app.command()
def poles(
    study_file: Annotated[Path, typer.Argument(help="The study's TOML file.", show_default=False)],
    delta: Annotated[float | None, typer.Option(help=(
        "Plant uncertainty to linearise at (default: the study's delta nearest 0)."), show_default=False)] = None,
    every: Annotated[bool, typer.Option("--all", help="List every eigenvalue, not only the flexible pairs.")] = False,
):
    """Print the linearised closed-loop eigenvalues of each controller of a study.

    For every controller (and sweep cell) of the study: the closed loop linearised at rest at
    the design pose before the capture (the initial pose) and after it (the desired pose at the
    impact instant, robot plus object), its verdict (stable, unstable, or marginal: within the
    eigenvalues' error estimate of zero), its largest real part, and the frequency and damping
    ratio of each flexible pair (beam modes: below 1.5 times the highest locked-joint beam
    frequency). A sampled law (control_period > 0) is judged by its map over one period. Runs
    nothing. Example: srfm poles studies/uncertainty.toml
    """
    from .analysis import closed_loop_poles

    study = _load(study_file)
    _ensure_compiled()
    deltas = sorted({r.delta for r in study.runs}, key=abs)
    d = deltas[0] if delta is None else delta
    cells = {}
    for r in study.runs:
        cells.setdefault((r.controller, tuple(sorted(r.sweep.items()))), r)
    typer.echo(f"{study.path}: study {study.name!r}, linearised at delta = {d:g}"
               + (" with the plant as the controllers know it (the draws of [uncertainty.plant] left out)"
                  if study.plan else ""))
    for (name, sweep), r in cells.items():
        from dataclasses import replace

        c = r.config.controller
        variant = ", ".join(f"{k} {getattr(c, k)}" for k in ("slow_model", "fast") if hasattr(c, k))
        if hasattr(c, "lqr") and not c.lqr:
            variant = variant.split(", fast")[0] + ", fast part off"
        cell = "".join(f", {k} = {v}" for k, v in sweep)
        typer.echo(f"{name} ({r.kind}{', ' + variant if variant else ''}{cell})")
        try:
            sets = closed_loop_poles(replace(r.config, delta=d, plant=()))
        except SrfmError as exc:
            typer.echo(f"  cannot linearise: {exc}")
            continue
        if c.control_period > 0:
            typer.echo(f"  sampled loop (zero-order hold, control period {c.control_period * 1e3:g} ms): the eigenvalues "
                       "are those of the map over one period, shown as ln(mu) / Tc")
        for ps in sets:
            typer.echo(f"  {ps.point}: {_pole_verdict(ps)}")
            for note in ps.notes:
                typer.echo(f"    note: {note}")
            if ps.smc_gain is not None:
                typer.echo(f"    SMC switching gain at rest k = g* + alpha = {ps.smc_gain:.4g} (gain_bound "
                           f"{c.gain_bound}; cond(M_O) = {ps.smc_condition:.3g}), boundary-layer pole "
                           f"-k/eps_b = {-ps.smc_gain / c.boundary_layer:.4g} 1/s")
            shown = ps.modes if every else ps.flexible_pairs()
            label = "eigenvalues" if every else "flexible pairs"
            typer.echo(f"    {label} (frequency rad/s / damping ratio): " + (", ".join(
                f"{m.frequency:.4g}/{m.damping_ratio:.3f}" + (f" {m.dominant}" if every else "") for m in shown)
                or "none"))


def _pole_verdict(ps) -> str:
    """The verdict line of one linearisation: the largest real part with its error estimate, and
    for a slow growth its e-folding time (a real instability, however slow)."""
    m = ps.slowest
    text = (f"{ps.verdict}, largest real part {ps.max_real:.3g} +- {ps.tolerance:.1g} 1/s ({m.dominant}; the error "
            "estimated from difference steps 10x apart)")
    if ps.verdict == "unstable" and ps.max_real < 0.1:
        text += f"; it grows slowly, by e in {1.0 / ps.max_real:.3g} s"
    return text


ResultsOpt = Annotated[
    Path | None,
    typer.Option("--results", help="Results root (default: $SRFM_RESULTS or ./results).", show_default=False),
]


def _load(study_file: Path):
    from .study import load_study

    try:  # a plug-in's law is called once at load (compiled kernels first, with the notice)
        return load_study(study_file, before_plugins=_ensure_compiled)
    except SrfmError as exc:
        _fail(exc)


@app.command()
def run(
    study_file: Annotated[Path, typer.Argument(help="The study's TOML file.", show_default=False)],
    results: ResultsOpt = None,
    jobs: Annotated[int, typer.Option("--jobs", "-j", help="Parallel workers; 0: every core.")] = 0,
    backend: Annotated[str, typer.Option(help=(
        "threads (this process, the default), loky (worker processes) or dask (a cluster, with --scheduler)."
    ))] = "threads",
    scheduler: Annotated[str | None, typer.Option(help="Dask scheduler address for --backend dask.")] = None,
    force: Annotated[bool, typer.Option("--force", help="Recompute runs already in the store.")] = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress bar.")] = False,
):
    """Run every run of a study (controllers x delta x sweep) and store the results.

    Runs already in the store (same run id) are skipped; a study killed halfway completes on
    the next call. Example: srfm run studies/uncertainty.toml --jobs 2
    """
    from .runner import check_engine, run_study
    from .store import results_root

    study = _load(study_file)
    if jobs < 0:
        _fail(f"--jobs: expected 0 (every core) or a positive number, got {jobs}")
    try:
        check_engine(backend, scheduler)
        _ensure_compiled()
        report = run_study(study, results_root(results), jobs=jobs, backend=backend, scheduler=scheduler,
                           force=force, progress=not quiet)
    except SrfmError as exc:
        _fail(exc)
    except KeyboardInterrupt:
        typer.echo("srfm: interrupted; the runs that finished are stored, `srfm run` again completes the rest",
                   err=True)
        raise typer.Exit(130) from None
    parts = ", ".join(f"{n} {s}" for s, n in sorted(report.statuses.items()))
    typer.echo(
        f"{study.name}: {report.total} runs ({parts}); computed {report.computed}, "
        f"kept {report.skipped} already stored" + (f", reused {report.reused} from other studies" if report.reused else "")
        + f"; {report.wall_s:.1f} s; results in {report.folder}"
    )
    errors = report.statuses.get("error", 0)
    if errors:
        typer.echo(f"srfm: {errors} runs ended with an unexpected error (a defect of srfm; the traceback is stored "
                   "in the run's row, column traceback): please report it", err=True)
    if not report.all_ok:
        typer.echo("some runs did not finish ok: `srfm report` lists them with their reasons", err=True)
        raise typer.Exit(1)


@app.command()
def worst(
    study_file: Annotated[Path, typer.Argument(help="The study's TOML file, with \\[uncertainty.plant].",
                                               show_default=False)],
    metric: Annotated[str, typer.Option(help=(
        "The run-index metric to maximise, e.g. e_xe_actual_tail_max, u1_tip_max, effort."), show_default=False)],
    controller: Annotated[str | None, typer.Option(help="The controller table to search (default: each in turn).",
                                                   show_default=False)] = None,
    generations: Annotated[int, typer.Option(help="Generations of the differential evolution.")] = 10,
    popsize: Annotated[int, typer.Option(help="Population per generation: popsize x the drawn keys, at least 5.")] = 8,
    seed: Annotated[int, typer.Option(help="The search's seed (default: the study's \\[uncertainty] seed).",
                                      show_default=False)] = -1,
    results: ResultsOpt = None,
    jobs: Annotated[int, typer.Option("--jobs", "-j", help="Parallel workers; 0: every core.")] = 0,
    backend: Annotated[str, typer.Option(help="threads, loky or dask (with --scheduler), as for srfm run.")] = "threads",
    scheduler: Annotated[str | None, typer.Option(help="Dask scheduler address for --backend dask.")] = None,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No line per generation.")] = False,
):
    """Search the box of \\[uncertainty.plant] for the draw that maximises a metric.

    Differential evolution (seeded), each generation's population run as one batch; every run
    is stored in the study's folder (in_study = false, column search), so a search run again
    computes nothing. A run that does not finish ok is the worst there is. Prints the worst
    parameter set and the command that re-runs it. Example:
    srfm worst studies/robustness.toml --metric e_xe_actual_tail_max --controller smc_lqr
    """
    from .metrics import metric_names
    from .runner import check_engine
    from .store import results_root
    from .worst import search_worst

    study = _load(study_file)
    if study.plan is None:
        _fail(f"{study_file}: srfm worst searches the box of [uncertainty.plant], and the study has none")
    if metric not in metric_names():
        _fail(f"--metric: expected a run-index metric such as e_xe_actual_tail_max, u1_tip_max or effort "
              f"(one of {len(metric_names())}: <channel>_max|_rms|_median|_final|_tail_max|_tail_rms, "
              f"<input>_peak|_rms|_peak_all|_rms_all, effort, effort_all), got {metric!r}")
    for name, value, low in (("--generations", generations, 1), ("--popsize", popsize, 2), ("--jobs", jobs, 0)):
        if value < low:
            _fail(f"{name}: expected an integer >= {low}, got {value}")
    names = list(dict.fromkeys(r.controller for r in study.runs))
    if controller is not None and controller not in names:
        _fail(f"--controller: expected one of the study's controllers ({', '.join(names)}), got {controller!r}")
    root = results_root(results)
    say = None if quiet else (lambda line: typer.echo(line, err=True))
    try:
        check_engine(backend, scheduler)
        _ensure_compiled()
        for name in [controller] if controller else names:
            found = search_worst(study, root, metric, name, generations, popsize, seed if seed >= 0 else study.plan.seed,
                                 jobs=jobs, backend=backend, scheduler=scheduler, progress=say)
            value = f"{found.value:.6g}" if math.isfinite(found.value) else f"the run did not finish ok ({found.status})"
            typer.echo(f"{study.name}: worst {metric} of {name} over the box of [uncertainty.plant]: {value}")
            for key, v in found.run.draws.items():
                typer.echo(f"  {key} = {v:.6g}")
            typer.echo(f"  {found.evaluations} candidates in {found.generations} generations, {found.stored} distinct runs "
                       f"stored in {root / study.name}"
                       + (f"; {found.refused} could not run (out of the model's range)" if found.refused else ""))
            typer.echo(f"  re-run it: srfm simulate --run {root / study.name} {found.run.run_id}")
    except SrfmError as exc:
        _fail(exc)
    except KeyboardInterrupt:
        typer.echo("srfm: interrupted; the runs that finished are stored, the same search again reuses them", err=True)
        raise typer.Exit(130) from None


def _compare_with_stored(stored: dict, result) -> None:
    """Say whether the run again reproduced the stored one: status and every stored metric."""
    keys = [k for k, v in result.metrics.items() if isinstance(stored.get(k), int | float)]
    worst, where = 0.0, ""
    for k in keys:
        a, b = result.metrics[k], stored[k]
        d = abs(a - b) / max(abs(b), 1e-300) if a != b else 0.0
        if d > worst:
            worst, where = d, k
    same = result.status == stored.get("status")
    typer.echo(f"the stored run: status {stored.get('status')}; {len(keys)} metrics "
               + ("equal to the bit" if worst == 0.0 else f"differ by up to {worst:.1e} relative ({where})")
               + ("" if same else " - the status differs"))


def _draw_rerun(folder: Path, run_id: str, stored: dict, result) -> None:
    from types import SimpleNamespace

    from .report import draw_timeseries

    cfg = json.loads(stored["config_json"])
    imp, ctrl = cfg["impact"], cfg["controller"]
    row = SimpleNamespace(run_id=run_id, variant=stored["controller"], kind=ctrl["kind"],
                          slow_model=ctrl.get("slow_model", "-"),
                          fast=ctrl.get("fast", "paper") if ctrl.get("lqr") else "off", status=result.status,
                          t_impact=imp["t"] if imp["enabled"] else float("nan"),
                          blackout=imp["duration"] if imp["enabled"] else 0.0)
    if result.timeseries.empty:
        return
    out = Path(folder) / "report" / "runs" / run_id
    files = draw_timeseries({run_id: result.timeseries}, [row], "", out,
                            where=f" - run {run_id} again (delta = {cfg['delta']:g})")
    typer.echo(f"figures: {len([p for p in files if p.suffix == '.png'])} in {out}")


def _ensure_compiled() -> None:
    """Compile the kernels before the first run on this machine, saying so once."""
    from .simulate import ensure_compiled

    ensure_compiled(lambda text: typer.echo(f"srfm: {text}", err=True))
    _byte_compile()


def _byte_compile(folder: Path | None = None) -> None:
    """srfm's own sources (``folder``: the package) as bytecode where Python is told to write none
    (PYTHONDONTWRITEBYTECODE, ``-B``): an editable install (``pip install -e .``) has none of its
    own, so every process compiled srfm's ~55 modules again, 0.2-0.3 s of each command's start
    (measured on the import of `srfm run`'s modules); a regular install has its bytecode from pip,
    which writes it whatever that setting says, and so does this, once. Only stale files are
    written (a check of 2-6 ms), by the source's timestamp (as Python's own import checks them,
    also under SOURCE_DATE_EPOCH); an unwritable installation keeps compiling in memory."""
    import sys

    if not sys.dont_write_bytecode:
        return
    import compileall
    import py_compile

    with contextlib.suppress(OSError):
        compileall.compile_dir(folder or Path(__file__).parent, quiet=2,
                               invalidation_mode=py_compile.PycInvalidationMode.TIMESTAMP)


@app.command()
def validate(study_file: Annotated[Path, typer.Argument(help="The study's TOML file.", show_default=False)]):
    """Check a study file and print its expanded run grid; runs nothing.

    Example: srfm validate studies/uncertainty.toml
    """
    study = _load(study_file)
    typer.echo(f"{study.path}: study {study.name!r}, {len(study.runs)} runs")
    if study.description:
        typer.echo(f"  {study.description}")
    for plugin in study.plugins:
        typer.echo(f"  loads and runs the code of the plug-in {plugin}")
    plan = study.plan
    if plan is not None:
        design = f"{plan.samples} Saltelli base samples, {plan.draws} draws" if plan.sampling == "sobol" else \
            f"{plan.draws} draws"
        typer.echo(f"  the plant departs from the controllers' model: {design} ({plan.sampling}, seed {plan.seed}) of")
        for d in plan.dispersions:
            typer.echo(f"    {d.key} ~ {d.describe()}" + (", known to the controllers" if d.key in plan.known else ""))
    keys = list(study.sweep_keys)
    drawn = list(plan.keys) if plan is not None else []
    wk = max([9, *(len(r.kind) for r in study.runs)])
    header = f"{'run_id':<17} {'controller':<16} {'kind':<{wk}} {'delta':>8}" + "".join(f" {k:>14}" for k in keys) \
        + (f" {'sample':>7}" if drawn else "") + "".join(f" {k:>14}" for k in drawn)
    typer.echo(header)
    for r in study.runs:
        vals = "".join(f" {str(r.sweep.get(k, '-')):>14}" for k in keys)
        if drawn:
            vals += f" {r.sample:>7}" + "".join(f" {r.draws[k]:>14.6g}" for k in drawn)
        typer.echo(f"{r.run_id:<17} {r.controller:<16} {r.kind:<{wk}} {r.delta:>8.4g}{vals}")


@app.command()
def query(
    sql: Annotated[str, typer.Argument(help="An SQL query over the views runs and timeseries (DuckDB).",
                                       show_default=False)],
    results: ResultsOpt = None,
    all_versions: Annotated[bool, typer.Option("--all", help=(
        "Include the runs of earlier versions of a study (in_study = false).")) ] = False,
    csv: Annotated[bool, typer.Option("--csv", help="Print CSV (for a script) instead of a table.")] = False,
):
    """Query every study of the results root as one database: the views runs (one row per run)
    and timeseries (one row per sample, with run_id and study).

    Example: srfm query "SELECT controller, median(e_xb_median) FROM runs GROUP BY 1"
    """
    from .query import query as run_query
    from .store import results_root

    try:
        df = run_query(results_root(results), sql, all_versions)
    except SrfmError as exc:
        _fail(exc)
    if csv:
        typer.echo(df.to_csv(index=False), nl=False)
    elif df.empty:
        typer.echo(f"(no rows; columns: {', '.join(df.columns)})")
    else:
        typer.echo(df.to_string(index=False))


@app.command("list")
def list_(results: ResultsOpt = None):
    """List the studies in the results root with run counts and statuses.

    Example: srfm list --results results
    """
    from .store import StudyStore, list_studies, results_root

    root = results_root(results)
    try:
        folders = list_studies(root)
    except SrfmError as exc:
        _fail(exc)
    if not folders:
        typer.echo(f"no studies in {root}" + ("" if root.is_dir() else " (no such folder)"))
        return
    typer.echo(f"{'study':<24} {'runs':>6}  statuses")
    for folder in folders:
        try:
            store = StudyStore(folder)
            names = store.runs_columns()
            df = store.runs(["run_id", "status", *(c for c in ("in_study", "search") if c in names)])
        except SrfmError as exc:
            typer.echo(f"{folder.name:<24} {'?':>6}  {exc}")
            continue
        stale = searched = 0
        if "in_study" in df.columns:
            out = ~df["in_study"].astype(bool)
            searches = out & df["search"].notna() if "search" in df.columns else out & False
            searched, stale = int(searches.sum()), int((out & ~searches).sum())
            df = df[~out]
        counts = df["status"].value_counts().to_dict() if len(df) else {}
        text = ", ".join(f"{n} {s}" for s, n in sorted(counts.items()))
        extra = [f"{stale} of an earlier version of the study"] if stale else []
        extra += [f"{searched} of `srfm worst` searches"] if searched else []
        if extra:
            text += f" (and {' and '.join(extra)}, kept but not reported)"
        writer = store.writer()
        if writer:
            text += f"; being written by a `srfm run` ({writer}): counts as of its last index"
        typer.echo(f"{folder.name:<24} {len(df):>6}  {text}")


@app.command()
def animate(
    study_dir: Annotated[Path, typer.Argument(help="The study folder (under the results root).", show_default=False)],
    run_id: Annotated[str, typer.Argument(help="The run's id (runs.parquet, or the report's tables).",
                                          show_default=False)],
    out: Annotated[Path | None, typer.Option(help="Output file, .gif or .mp4 (default STUDY_DIR/report/RUN_ID.gif).",
                                             show_default=False)] = None,
    exaggerate: Annotated[float, typer.Option(help="Factor on the beams' deflections (written on every frame).")] = 1.0,
    fps: Annotated[int, typer.Option(help="Frames per second.")] = 20,
    speed: Annotated[float, typer.Option(help="Simulated seconds per second of the animation.")] = 2.0,
):
    """Animate a stored run: the robot with its deflected links, the object and its capture.

    Drawn from the store alone (nothing is simulated). MP4 needs ffmpeg; GIF needs nothing more.
    Example: srfm animate results/uncertainty 3f2a9c0d41b7e655 --exaggerate 5
    """
    from .motion import animate as write_animation
    from .store import StudyStore

    target = out if out is not None else study_dir / "report" / f"{run_id}.gif"
    try:
        path = write_animation(StudyStore(study_dir), run_id, target, exaggerate=exaggerate, fps=fps, speed=speed)
    except SrfmError as exc:
        _fail(exc)
    typer.echo(f"{path}: animation of run {run_id}" + (f", deflections x {exaggerate:g}" if exaggerate != 1 else ""))


@app.command()
def report(
    study_dirs: Annotated[list[Path] | None, typer.Argument(help="Study folders (default: every study).",
                                                           show_default=False)] = None,
    results: ResultsOpt = None,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress output.")] = False,
    svg: Annotated[bool, typer.Option("--svg", help="Every figure as SVG too (for publication), beside the PNG.")] = False,
):
    """Draw figures and tables from the results store into <study>/report/.

    Example: srfm report            (every study under ./results)
             srfm report results/uncertainty
    """
    from .report import write_report
    from .store import list_studies, results_root

    if study_dirs:
        folders = list(study_dirs)
    else:
        root = results_root(results)
        try:
            folders = list_studies(root)
        except SrfmError as exc:
            _fail(exc)
        if not folders:
            _fail(f"no studies in {root} (run `srfm run STUDY.toml` first, or give --results)")
    code = 0
    from .store import StudyStore

    for folder in folders:
        writer = StudyStore(folder).writer()
        if writer:
            typer.echo(f"srfm: {folder}: a `srfm run` is writing this study ({writer}): the report shows the runs "
                       "stored when it read them", err=True)
        try:
            res = write_report(folder, progress=not quiet, svg=svg)
        except SrfmError as exc:
            _fail(exc)
        typer.echo(f"{folder}: report in {res.folder / 'report.md'} ({res.ok_runs} ok runs, "
                   f"{res.failed_runs} failed or diverged; {len(res.files)} files)")
        if res.message:
            typer.echo(f"srfm: {res.message}", err=True)
            code = 1
    raise typer.Exit(code)
