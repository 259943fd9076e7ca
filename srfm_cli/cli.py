"""The srfm command line: a thin adapter over the library. Bad input: one line on stderr, exit 2."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated

import typer

from . import __version__
from .errors import SrfmError

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    help="Batch studies of post-impact NMPC-LQR and SMC-LQR control of a flexible-arm space robot.",
)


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


@app.command()
def simulate(
    controller: Annotated[str, typer.Argument(help="Controller kind: nmpc_lqr, smc_lqr, pd or none.")] = "nmpc_lqr",
    slow_model: Annotated[str, typer.Option(help="Slow model the law inverts: coupled or rigid.")] = "coupled",
    lqr: Annotated[bool, typer.Option("--lqr/--no-lqr", help="Fast LQR part on or off.")] = False,
    delta: Annotated[float, typer.Option(help="Mass/inertia uncertainty of the plant, m -> (1 + delta) m.")] = 0.0,
    t_end: Annotated[float, typer.Option(help="Simulated time [s].")] = 20.0,
    method: Annotated[str, typer.Option(help="Integrator: dop853, dopri5 or radau (stiff loops).")] = "dop853",
    control_period: Annotated[float, typer.Option(help="0: continuous; > 0: zero-order hold [s].")] = 0.0,
):
    """Run the paper's scenario once and print the summary.

    Example: srfm simulate smc_lqr --no-lqr
    """
    from .controllers import make_controller
    from .params import ScenarioParams
    from .simulate import RunConfig, simulate as run_one

    try:
        params = {"control_period": control_period}
        if controller != "none":
            params.update(slow_model=slow_model, lqr=lqr)
        ctrl = make_controller(controller, **params)
        cfg = RunConfig(controller=ctrl, delta=delta, scenario=ScenarioParams(t_end=t_end, method=method))
    except SrfmError as exc:
        _fail(exc)
    result = run_one(cfg)
    typer.echo(f"controller {controller} (slow model {slow_model}, LQR {'on' if lqr else 'off'}), delta = {delta:g}")
    typer.echo(f"status: {result.status}" + (f" - {result.reason}" if result.reason else ""))
    st = result.stats
    typer.echo(
        f"wall time {st['wall_s'] * 1e3:.0f} ms, {st.get('rhs_evaluations', 0)} right-hand-side evaluations, "
        f"{st.get('steps', 0)} steps"
    )
    m = result.metrics
    if not m or "e_xb_max" not in m:
        raise typer.Exit(1 if result.status != "ok" else 0)
    typer.echo("errors after the blackout (slow task state vs desired):")
    typer.echo(f"  {'channel':<17}{'max':>11}{'median':>11}{'last 5 s max':>14}")
    rows = [("e_xb [m]", "e_xb", 1), ("e_yb [m]", "e_yb", 1), ("e_theta0 [deg]", "e_theta0", 180 / math.pi),
            ("e_xe [m]", "e_xe", 1), ("e_ye [m]", "e_ye", 1), ("e_xe_actual [m]", "e_xe_actual", 1),
            ("e_ye_actual [m]", "e_ye_actual", 1), ("u1_tip [m]", "u1_tip", 1), ("u2_tip [m]", "u2_tip", 1)]
    for label, key, f in rows:
        typer.echo(f"  {label:<17}{m[key + '_max'] * f:>11.3e}{m[key + '_median'] * f:>11.3e}"
                   f"{m[key + '_tail_max'] * f:>14.3e}")
    typer.echo("peak inputs: " + ", ".join(f"{u} {m[u + '_peak']:.3g}" for u in ("Fx", "Fy", "tau_b", "tau_1", "tau_2"))
               + " [N, N m]")
    typer.echo(f"physics audit: energy balance {m['audit_energy']:.1e}, momentum balance {m['audit_momentum']:.1e}"
               " (relative residuals)")
    raise typer.Exit(0 if result.status == "ok" else 1)


