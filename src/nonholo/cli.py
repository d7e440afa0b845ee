"""The ``nonholo`` command line. Bad input exits with status 2 and a one-line reason."""

from __future__ import annotations

import sys
import time
from pathlib import Path as FsPath
from typing import Annotated

import typer
from rich.console import Console

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    help="Simulate nonholonomic wheeled mobile robots along guide paths.",
)
err = Console(stderr=True)
out = Console()


def _robot_kinds() -> tuple[str, ...]:
    from nonholo.robots import ROBOTS

    return tuple(ROBOTS)


@app.callback()
def _root() -> None:
    """nonholo: kinematics and dynamics of nonholonomic wheeled robots (JAX)."""


def _fail(message: str) -> None:
    err.print(f"[bold red]error:[/] {message}", highlight=False)
    raise typer.Exit(code=2)


@app.command()
def simulate(
    robot: Annotated[str, typer.Option(help="robot kind (its preset), e.g. three_wheel")],
    out_dir: Annotated[FsPath, typer.Option("--out", help="output folder")],
    scenario: Annotated[str, typer.Option(help="'paper' or a scenario TOML file")] = "paper",
    rtol: Annotated[float, typer.Option(help="relative tolerance of the ODE solver")] = 1e-10,
    atol: Annotated[float, typer.Option(help="absolute tolerance of the ODE solver")] = 1e-10,
    figures: Annotated[bool, typer.Option(help="write PNG figures")] = True,
    with_events: Annotated[
        bool,
        typer.Option(help="also write the event instants (joins, knots; both one-sided values)"),
    ] = False,
) -> None:
    """Run one scenario: writes OUT/timeseries.nc and the figures (paper Figs. 5-8).

    Peaks, energy and the slip check come from the sampling grid plus every join and knot
    instant, refined inside smooth pieces, so they do not depend on the scenario's dt."""
    for name, value in (("--rtol", rtol), ("--atol", atol)):
        if not (0.0 < value < 1.0):
            _fail(f"{name} must lie in (0, 1), got {value!r}")
    if out_dir.exists() and not out_dir.is_dir():
        _fail(f"--out: {out_dir} exists and is not a folder")

    with err.status("importing JAX ..."):
        import equinox as eqx
        import jax.numpy as jnp

        import nonholo as nh
        from nonholo.config import ConfigError, load_scenario
        from nonholo.evaluate import STATUS, run
        from nonholo.io import run_dataset, slip_report, write_dataset

    kinds = _robot_kinds()
    if robot not in kinds:
        _fail(f"--robot: unknown robot {robot!r}; accepted: {', '.join(kinds)}")
    try:
        loaded = load_scenario(scenario)
    except ConfigError as e:
        _fail(str(e))
    model = nh.robot_preset(robot)
    settings = nh.SolverSettings(rtol=rtol, atol=atol)
    t = jnp.asarray(loaded.t)
    start = time.perf_counter()
    with err.status(
        f"compiling and solving {robot} on '{loaded.name}' ({t.shape[0]} samples + events) ..."
    ):
        result = eqx.filter_jit(run)(model, loaded.scenario, t, settings)
        result.summary.ok.block_until_ready()
    elapsed = time.perf_counter() - start
    summary = result.summary
    status = STATUS[int(summary.status)]
    err.print(
        f"solved in {elapsed:.1f} s (compile included): {int(summary.num_steps)} steps, {status}"
    )

    out_dir.mkdir(parents=True, exist_ok=True)
    ds = run_dataset(result, model, loaded.name, with_events=with_events)
    nc = out_dir / "timeseries.nc"
    write_dataset(ds, nc)
    written = [nc]
    if figures and bool(summary.ok):
        with err.status("drawing figures ..."):
            from nonholo import plotting

            grid = ds if not with_events else run_dataset(result, model, loaded.name)
            written += plotting.run_figures(grid, model, loaded.scenario.path, out_dir)
    for p in written:
        out.print(str(p))
    if not bool(summary.ok):
        if status == "infeasible":
            err.print(
                "[bold red]infeasible:[/] the path is too tight for this robot: its kinematics "
                f"turns singular (an angle reaches 87 deg) where E is at s_E = "
                f"{float(summary.stop_s_E):.3f} m; "
                "outputs are NaN"
            )
        else:
            err.print(f"[bold red]the run failed ({status}): outputs are NaN[/]")
        raise typer.Exit(code=1)
    for line in slip_report(result, model):
        err.print(f"[bold yellow]warning:[/] {line}", highlight=False)


def main() -> None:
    try:
        app()
    except KeyboardInterrupt:  # pragma: no cover
        err.print("interrupted")
        sys.exit(130)


if __name__ == "__main__":  # pragma: no cover
    main()
