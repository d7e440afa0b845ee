"""The ``nonholo`` command line. Bad input exits with status 2 and a one-line reason."""

from __future__ import annotations

import sys
import time
from pathlib import Path as FsPath
from typing import Annotated

import numpy as np
import typer
from rich.console import Console
from rich.markup import escape
from rich.text import Text

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    help="Simulate nonholonomic wheeled mobile robots along guide paths.",
)
err = Console(stderr=True)
out = Console()

#: The persistent compilation cache options every computing verb takes: a program compiled
#: once on this machine is read back by the next command that needs it.
CacheDir = Annotated[
    FsPath | None,
    typer.Option(
        help="JAX compilation cache folder (default: $NONHOLO_CACHE_DIR, else ~/.cache/nonholo/jax)"
    ),
]
Cache = Annotated[bool, typer.Option(help="use JAX's persistent compilation cache")]


def _configure_jax(cache_dir: FsPath | None, cache: bool):
    """The persistent cache (and equinox's checks as NaN, which the cache needs) for this
    command; returns the cache folder (None: off)."""
    from nonholo._runners import runner

    path = runner.cache_dir(cache_dir, enabled=cache)
    runner.configure_jax(path)
    return path


def _robot_kinds() -> tuple[str, ...]:
    from nonholo._model.robots import ROBOTS

    return tuple(ROBOTS)


@app.callback()
def _root() -> None:
    """nonholo: kinematics and dynamics of nonholonomic wheeled robots (JAX)."""


def _reflowed(command):
    """The command with each paragraph of its docstring on one line: typer's help keeps a
    docstring's line breaks, and rich wraps the lines to the terminal again."""
    import inspect

    doc = inspect.cleandoc(command.__doc__ or "")
    command.__doc__ = "\n\n".join(" ".join(p.split()) for p in doc.split("\n\n"))
    return command


def _fail(message: str) -> None:
    # escaped: a message names TOML tables ([envelope]) and extras (nonholo[dask]), which
    # rich would otherwise take for markup and drop
    err.print(f"[bold red]error:[/] {escape(message)}", highlight=False)
    raise typer.Exit(code=2)


def _print_path(path) -> None:
    """A written file's path on stdout, one line as it is: no markup, no wrapping (scripts
    read it)."""
    out.print(str(path), markup=False, highlight=False, soft_wrap=True)


@app.command()
@_reflowed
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
    set_: Annotated[
        list[str] | None,
        typer.Option(
            "--set",
            help="robot parameter NAME=VALUE over the preset (SI units; "
            "repeatable), e.g. --set h_z=0.5 --set mu=0.3",
        ),
    ] = None,
    cache_dir: CacheDir = None,
    cache: Cache = True,
) -> None:
    """Run one scenario: writes OUT/timeseries.nc and the figures (for the shipped robots
    after the paper's Figs. 5-8).

    Peaks, energy and the slip check come from the sampling grid plus every join and knot
    instant, refined inside smooth pieces, so they do not depend on the scenario's dt."""
    for name, value in (("--rtol", rtol), ("--atol", atol)):
        if not (0.0 < value < 1.0):
            _fail(f"{name} must lie in (0, 1), got {value!r}")
    if out_dir.exists() and not out_dir.is_dir():
        _fail(f"--out: {out_dir} exists and is not a folder")

    with err.status("importing JAX ..."):
        _configure_jax(cache_dir, cache)
        import jax.numpy as jnp

        import nonholo as nh
        from nonholo._errors import ConfigError
        from nonholo._evaluation.runs import STATUS, summary_from_record
        from nonholo._files.datasets import record_dataset, record_slip_report, write_dataset
        from nonholo._files.scenario_file import load_scenario
        from nonholo._runners.programs import recorded_run

    kinds = _robot_kinds()
    if robot not in kinds:
        _fail(f"--robot: unknown robot {robot!r}; accepted: {', '.join(kinds)}")
    try:
        loaded = load_scenario(scenario)
    except ConfigError as e:
        _fail(str(e))
    overrides = {}
    for item in set_ or []:
        name, eq, value = item.partition("=")
        try:
            overrides[name.strip()] = float(value) if eq else None
        except ValueError:
            overrides[name.strip()] = None
        if overrides[name.strip()] is None or not np.isfinite(overrides[name.strip()]):
            _fail(f"--set: expected NAME=VALUE with a finite number, got {item!r}")
    # the names a sweep's [robot] overrides accept: the preset's numeric parameters (kind,
    # the preset's name and the static structure are not)
    from nonholo._model.params import robot_fields
    from nonholo._model.robots import ROBOTS

    builder = ROBOTS[robot]
    accepted = robot_fields(builder())
    for name in overrides:
        if name not in accepted:
            _fail(f"--set: {builder.__name__}: unknown parameter {name!r} of {robot}; "
                  f"accepted: {', '.join(accepted)}")  # fmt: skip
    try:
        model = nh.robot_preset(robot, **overrides)
    except ValueError as e:
        _fail(f"--set: {e}")
    settings = nh.SolverSettings(rtol=rtol, atol=atol)
    t = jnp.asarray(loaded.t)
    start = time.perf_counter()
    with err.status(
        f"compiling and solving {robot} on '{loaded.name}' ({t.shape[0]} samples + events) ..."
    ):
        record, source = recorded_run(model, loaded.scenario, t, settings)
    elapsed = time.perf_counter() - start
    summary = summary_from_record(record, model)
    status = STATUS[int(summary.status)]
    how = "program read from the cache" if source == "read from the cache" else "compile included"
    err.print(f"solved in {elapsed:.1f} s ({how}): {int(summary.num_steps)} steps, {status}")

    out_dir.mkdir(parents=True, exist_ok=True)
    ds = record_dataset(record, model, loaded.name, with_events=with_events)
    nc = out_dir / "timeseries.nc"
    write_dataset(ds, nc)
    written = [nc]
    if figures and bool(summary.ok):
        with err.status("drawing figures ..."):
            from nonholo import plotting

            grid = ds if not with_events else record_dataset(record, model, loaded.name)
            written += plotting.run_figures(grid, model, loaded.scenario.path, out_dir,
                                            guide=record["guide_path"])  # fmt: skip
    for p in written:
        _print_path(p)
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
    for line in record_slip_report(record, model):
        err.print(f"[bold yellow]warning:[/] {escape(line)}", highlight=False)


def _rows_table(rows, title=None):
    from rich.table import Table

    table = Table(title=title, show_header=False, box=None, pad_edge=False)
    table.add_column(style="bold")
    table.add_column()
    for name, value in rows:  # as text: a path or a value may hold brackets
        table.add_row(Text(str(name)), Text(str(value)))
    return table


@app.command()
@_reflowed
def sweep(
    config: Annotated[FsPath, typer.Argument(help="sweep config (TOML), e.g. sweeps/paper.toml")],
    out_dir: Annotated[
        FsPath, typer.Option("--out", help="output folder: results.zarr and the figures")
    ],
    dry_run: Annotated[
        bool, typer.Option(help="validate; print runs, geometries, chunks, memory; exit")
    ] = False,
    fresh: Annotated[
        bool, typer.Option(help="delete OUT/results.zarr and start over (else: resume)")
    ] = False,
    executor: Annotated[str, typer.Option(help="where chunks run: local | dask")] = "local",
    workers: Annotated[int, typer.Option(help="dask LocalCluster worker processes")] = 2,
    threads: Annotated[int, typer.Option(help="chunks computed at once by the local executor")] = 2,
    scheduler: Annotated[
        str | None, typer.Option(help="address of a running dask scheduler (tcp://host:port)")
    ] = None,
    cache_dir: CacheDir = None,
    cache: Cache = True,
    shard: Annotated[
        bool, typer.Option(help="shard each chunk over the local JAX devices (if several)")
    ] = True,
    figures: Annotated[bool, typer.Option(help="write the PNG figures")] = True,
    progress: Annotated[bool, typer.Option(help="show the progress bar")] = True,
) -> None:
    """Run every combination of a sweep config's axes into OUT/results.zarr, with figures.

    Chunk by chunk (an unfinished OUT resumes), then draws OUT/slip_ratio.png and
    OUT/torque.png."""
    if not config.is_file():
        _fail(f"CONFIG: no such file: {config}")
    if out_dir.exists() and not out_dir.is_dir():
        _fail(f"--out {out_dir} is an existing file, not a folder")
    if executor not in ("local", "dask"):
        _fail(f"--executor: unknown executor {executor!r}; accepted: local, dask")
    if workers < 1:
        _fail(f"--workers must be >= 1, got {workers}")
    if threads < 1:
        _fail(f"--threads must be >= 1, got {threads}")
    if scheduler is not None and executor != "dask":
        _fail("--scheduler needs --executor dask")

    with err.status("importing JAX ..."):
        from nonholo._errors import ConfigError
        from nonholo._files.store import StoreError, prepare_store
        from nonholo._runners import executors, runner

        if executor == "dask" and not executors.DaskExecutor.available():
            _fail("--executor dask needs dask.distributed: pip install 'nonholo[dask]'")
        cache_path = _configure_jax(cache_dir, cache)
    backend = executors.BACKEND
    try:
        plan = backend.load(config)
        evaluator = backend.evaluator(plan)
    except ConfigError as e:
        _fail(str(e))

    if dry_run:
        rows = runner.describe(plan, evaluator)
        try:
            rows.append(("store", runner.store_status(out_dir, plan, evaluator, fresh=fresh)))
        except StoreError as e:
            _fail(str(e))
        rows.append(("executor", f"local ({threads} chunks at once)" if executor == "local"
                     else f"dask ({workers} workers)"))  # fmt: skip
        rows.append(("cache", str(cache_path) if cache_path else "off"))
        out.print(_rows_table(rows, title="dry run: nothing computed"))
        return

    out_dir.mkdir(parents=True, exist_ok=True)
    try:
        with runner.out_lock(out_dir):
            store, resumed = prepare_store(out_dir, plan, evaluator, fresh=fresh)
            if resumed:
                err.print(f"resuming: {resumed} of {store.num_chunks} chunks already on disk")
            job = executors.SweepJob(
                config=config.resolve(),
                config_sha256=plan.config_sha256,
                store=store.path.resolve(),
                backend=backend,
                cache_dir=cache_path,
                shard=shard,
            )
            chosen = (
                executors.LocalExecutor(threads=threads)
                if executor == "local"
                else executors.DaskExecutor(workers=workers, scheduler=scheduler)
            )
            report = runner.run_sweep(job, store, evaluator, chosen, console=err, progress=progress)
            fastest = None
            if report.complete and not report.interrupted and not store.post_done():
                fastest = _sweep_fastest(plan, store, progress)
    except StoreError as e:
        _fail(str(e))
    err.print(_rows_table(report.rows()))
    if fastest:
        err.print(fastest)
    if report.interrupted:
        err.print(
            f"[bold yellow]interrupted:[/] {report.chunks_resumed + report.chunks_computed} of "
            f"{report.chunks} chunks are on disk in {escape(str(store.path))}; run the same "
            "command to resume"
        )
        raise typer.Exit(code=130)
    _print_path(store.path)
    if getattr(plan, "series", None) and getattr(plan, "series_runs", 0):
        from nonholo._runners.series import write_series

        with err.status(f"time series of {plan.series_runs} runs ..."):
            path = write_series(plan, evaluator.num_samples, out_dir)
        _print_path(path)
    if figures:
        _draw(out_dir)


def _sweep_fastest(plan, store, progress: bool) -> str:
    """``[outputs] fastest = true``: the fastest slip-safe profile of every distinct run (the
    non-profile axes), after the chunks, into the store's post variables; returns a line
    saying how it went."""
    import time

    from rich.progress import Progress

    from nonholo._runners.fastest_grid import sweep_fastest

    start = time.perf_counter()
    with Progress(console=err, transient=True, disable=not progress) as bar:
        task = bar.add_task("fastest profiles", total=None)
        results = sweep_fastest(
            plan, progress=lambda done, total: bar.update(task, completed=done, total=total)
        )
    store.write_post(results)
    T = results["fastest_travel_time"]
    found = int(np.count_nonzero(np.isfinite(T)))
    return (
        f"fastest profiles: {found:,} of {T.size:,} runs found, T* "
        + (f"{np.nanmin(T):.3f} .. {np.nanmax(T):.3f} s" if found else "-")
        + f" ({time.perf_counter() - start:.1f} s, compile included)"
    )


def _draw(out_dir: FsPath, x: str | None = None, y: str | None = None) -> None:
    from nonholo import plotting
    from nonholo._files.store import open_results

    fig_dir = out_dir.parent if out_dir.suffix == ".zarr" else out_dir  # OUT/results.zarr
    with err.status("drawing figures ..."):
        ds = open_results(out_dir)
        try:
            written = plotting.sweep_figures(ds, fig_dir, x=x, y=y)
        except ValueError as e:
            _fail(str(e))
    for p in written:
        _print_path(p)


@app.command()
@_reflowed
def export(
    out_dir: Annotated[
        FsPath, typer.Argument(help="a sweep's output folder (or its results.zarr)")
    ],
    to: Annotated[FsPath, typer.Option("--to", help="netCDF file to write, e.g. results.nc")],
    allow_partial: Annotated[
        bool, typer.Option(help="export an unfinished sweep (runs not computed are NaN)")
    ] = False,
) -> None:
    """Write a sweep's results as one netCDF file (flags as CF flag_values/flag_meanings)."""
    from nonholo._files.store import StoreError, export_netcdf

    try:
        path = export_netcdf(out_dir, to, allow_partial=allow_partial)
    except StoreError as e:
        _fail(str(e))
    _print_path(path)


@app.command()
@_reflowed
def plot(
    out_dir: Annotated[FsPath, typer.Argument(help="a sweep's output folder")],
    x: Annotated[str | None, typer.Option(help="axis across (default: the first)")] = None,
    y: Annotated[
        str | None, typer.Option(help="axis up the heatmap; the torque figure's lines (second)")
    ] = None,
) -> None:
    """Redraw a sweep's figures (OUT/slip_ratio.png, OUT/torque.png) from OUT/results.zarr."""
    from nonholo._files.store import StoreError

    try:
        _draw(out_dir, x, y)
    except StoreError as e:
        _fail(str(e))


@app.command()
@_reflowed
def envelope(
    config: Annotated[
        FsPath,
        typer.Argument(help="sweep config with an \\[envelope] table, e.g. sweeps/envelope.toml"),
    ],  # fmt: skip
    out_dir: Annotated[
        FsPath, typer.Option("--out", help="output folder: envelope.zarr and the figures")
    ],
    figures: Annotated[bool, typer.Option(help="write the PNG figures")] = True,
    cache_dir: CacheDir = None,
    cache: Cache = True,
) -> None:
    """Largest slip-safe speed scale v* at every point of a config's axes.

    At each point: which wheel and friction component bind, where and when, and
    d v*/d(parameter) for the parameters the \\[envelope] table names. Writes
    OUT/envelope.zarr, OUT/v_star.png, OUT/v_star_map.png; with `fastest = true` also the
    time-optimal slip-safe profile of each point (its travel time in envelope.zarr,
    OUT/fastest.png; with `fastest_scenarios = true` each as OUT/fastest/<point>.toml, a
    scenario file)."""
    if not config.is_file():
        _fail(f"CONFIG: no such file: {config}")
    if out_dir.exists() and not out_dir.is_dir():
        _fail(f"--out {out_dir} is an existing file, not a folder")
    with err.status("importing JAX ..."):
        from nonholo._errors import ConfigError
        from nonholo._files.sweep_file import load_sweep
        from nonholo._runners import envelope_grid as envmod

        _configure_jax(cache_dir, cache)
    try:
        plan = load_sweep(config)
        opts = envmod.envelope_options(plan)
    except ConfigError as e:
        _fail(str(e))
    target = out_dir / "envelope.zarr"
    err.print(f"{plan.num_runs} envelope(s), {len(opts['derivatives'])} derivative(s) each")
    from rich.progress import Progress

    with Progress(console=err, transient=True) as bar:
        task = bar.add_task("envelopes", total=plan.num_runs)
        info: dict = {}
        results, compile_s, compute_s = envmod.compute_envelopes(
            plan, opts, progress=lambda k: bar.advance(task, k), info=info
        )
    out_dir.mkdir(parents=True, exist_ok=True)
    kept = []
    if opts["fastest"]:
        with Progress(console=err, transient=True) as bar:
            task = bar.add_task("fastest profiles", total=plan.num_runs)
            times, kept, failures = envmod.compute_fastest(
                plan, opts, out_dir, progress=lambda k: bar.advance(task, k)
            )
        results["fastest_travel_time"] = times
        for f in failures:
            err.print(f"[yellow]no fastest profile[/] {escape(str(f))}")
    ds = envmod.envelope_dataset(plan, opts, results)
    import warnings

    with warnings.catch_warnings():  # zarr 3 notes that v3 has no consolidated metadata yet
        warnings.filterwarnings("ignore", message="Consolidated metadata", category=UserWarning)
        ds.to_zarr(target, mode="w", consolidated=True)  # written once: open_zarr reads it
    status = results["status"]
    rows = [("envelopes", str(plan.num_runs))]
    from nonholo._analyses.envelope import ENVELOPE_STATUS

    for k, name in enumerate(ENVELOPE_STATUS):
        if np.any(status == k):
            rows.append((name, str(int(np.sum(status == k)))))
    rows += [("geometries", f"{info['geometries']} (solved once each)"),
             ("values program", info["values_program"])]  # fmt: skip
    if "derivative_program" in info:
        rows.append(("derivatives program", info["derivative_program"]))
    rows += [("compile", f"{compile_s:.1f} s"), ("compute", f"{compute_s:.2f} s")]
    err.print(_rows_table(rows))
    if plan.num_runs <= 12:  # a few points: each one's result
        wheels = plan.robot.wheel_contacts
        for i in range(plan.num_runs):
            line = (
                f"  point {i}: v* = {results['v_star'][i]:.6g} ({ENVELOPE_STATUS[int(status[i])]}"
            )
            if int(status[i]) == 0:
                line += (
                    f", wheel {wheels[int(results['binding_wheel'][i])]} at s_E = "
                    f"{results['binding_s_E'][i]:.3f} m"
                )
            line += ")"
            if "fastest_travel_time" in results:
                line += f", fastest profile {results['fastest_travel_time'][i]:.3f} s"
            err.print(line, markup=False, highlight=False)
    _print_path(target)
    if figures:
        from nonholo._files import figures as figs

        for p in figs.envelope_figures(ds, plan.robot, out_dir):
            err.print(f"figure: {p}", markup=False, highlight=False)
        p = figs.fastest_figure(kept, out_dir)
        if p is not None:
            err.print(f"figure: {p}", markup=False, highlight=False)


@app.command()
@_reflowed
def sensitivities(
    config: Annotated[
        FsPath,
        typer.Argument(
            help="sweep config (TOML): robot, scenario, "
            "sampling, solver; its axes are the default "
            "parameters"
        ),
    ],
    metric: Annotated[
        list[str] | None, typer.Option("--metric", help="metric name (repeat); default: all")
    ] = None,
    param: Annotated[
        list[str] | None,
        typer.Option("--param", help="dotted parameter name (repeat); default: the axes"),
    ] = None,
    out_file: Annotated[
        FsPath | None, typer.Option("--out", help="also write the table as netCDF (FILE.nc)")
    ] = None,
    cache_dir: CacheDir = None,
    cache: Cache = True,
) -> None:
    """Gradients and elasticities d ln(metric) / d ln(parameter) of the config's base run."""
    if not config.is_file():
        _fail(f"CONFIG: no such file: {config}")
    if out_file is not None and out_file.is_dir():
        _fail(f"--out {out_file} is a folder, not a file")
    with err.status("importing JAX ..."):
        _configure_jax(cache_dir, cache)
        from nonholo import sensitivities as sens
        from nonholo._errors import ConfigError
        from nonholo._files.sweep_file import load_sweep
    try:
        plan = load_sweep(config)
    except ConfigError as e:
        _fail(str(e))
    metrics = list(metric) if metric else sens.default_metrics(plan.robot)
    params = list(param) if param else sens.default_params(plan)
    known = sens.metric_names(plan.robot)
    for m in metrics:
        if m not in known:
            _fail(f"--metric: unknown metric {m!r}; accepted: {', '.join(known)}")
    try:
        sens.validate(plan.robot, plan.scenario, metrics, params)
    except ConfigError as e:
        _fail(f"--param: {e}")
    start = time.perf_counter()
    with err.status(f"compiling and differentiating ({len(metrics)} metrics x {len(params)} "
                    "parameters) ..."):  # fmt: skip
        ds = sens.from_plan(plan, metrics, params)
    err.print(f"done in {time.perf_counter() - start:.1f} s (compile included; "
              f"{ds.attrs['mode']} mode, {ds.attrs['num_samples']} samples, run "
              f"{ds.attrs['status']})")  # fmt: skip
    from rich.table import Table

    table = Table(title=f"sensitivities of {plan.robot_kind} ({config.name})")
    for c in sens.TABLE_COLUMNS:
        table.add_column(c, no_wrap=c in ("metric", "parameter"), justify="right" if c in (
            "value", "theta", "gradient", "elasticity") else "left")  # fmt: skip
    for row in sens.table_rows(ds):
        table.add_row(*row)
    # A pipe or file gets the whole table (rich would squeeze it into 80 columns).
    (out if out.is_terminal else Console(width=180)).print(table)
    if out_file is not None:
        from nonholo._files.conventions import global_attrs
        from nonholo._files.datasets import write_dataset

        title = f"nonholo sensitivities: {plan.robot_kind} on {plan.scenario_name} ({config.name})"
        ds.attrs.update(global_attrs(title, "sensitivities"))
        for name, what in (("metric", "metric name"), ("parameter", "parameter name"),
                           ("metric_units", "units of the metric"),
                           ("parameter_units", "units of the parameter"),
                           ("gradient_units", "units of the gradient"),
                           ("kind", "what the parameter changes")):  # fmt: skip
            if name in ds.variables:  # labels: dimensionless
                ds[name].attrs.update({"units": "1", "long_name": what, **ds[name].attrs})
        write_dataset(ds, out_file)
        _print_path(out_file)
    if ds.attrs["status"] != "ok":
        err.print(f"[bold red]the run failed ({ds.attrs['status']}): values are NaN[/]")
        raise typer.Exit(code=1)


def main() -> None:
    from nonholo._malloc import keep_freed_memory

    keep_freed_memory()  # the command's host-memory settings (docs/cli.md, "Host memory")
    try:
        app()
    except KeyboardInterrupt:  # pragma: no cover
        err.print("interrupted")
        sys.exit(130)


if __name__ == "__main__":  # pragma: no cover
    main()
