r"""The sweep loop: config -> plan and `Evaluator` -> store -> chunks -> table and figures.

    plan = backend.load(config)          # `sweep_file.load_sweep`: refuses bad keys
    evaluator = backend.evaluator(plan)  # `compute.Evaluator`: fixed-size chunks
    store, resumed = prepare_store(out, plan, evaluator, fresh=...)
    run_sweep(job, store, evaluator, executor)   # compile once, then every unfinished chunk

A chunk is written into the store before the manifest marks it (`store`), so
Ctrl-C or a kill leaves the finished chunks on disk, and the same command resumes from them.
One process writes a store at a time: the runner holds an exclusive lock on the OUT folder
(`out_lock`); the dask workers it drives serialise their writes with a `distributed.Lock`.

JAX's persistent compilation cache is on by default, in ``$NONHOLO_CACHE_DIR``, else
``$JAX_COMPILATION_CACHE_DIR``, else ``$XDG_CACHE_HOME/nonholo/jax``, else
``~/.cache/nonholo/jax`` (`cache_dir`).
"""

from __future__ import annotations

import contextlib
import os
import time
from dataclasses import dataclass, field
from pathlib import Path as FsPath

import numpy as np

from .._files.store import StoreError, SweepStore, inspect_store, prepare_store
from .executors import BACKEND, Backend, ChunkDone, SweepJob, configure_jax

__all__ = [
    "BACKEND",
    "Backend",
    "SweepReport",
    "cache_dir",
    "configure_jax",
    "describe",
    "human_bytes",
    "out_lock",
    "prepare_store",
    "run_sweep",
    "store_status",
]


def cache_dir(option: FsPath | None = None, *, enabled: bool = True) -> FsPath | None:
    """The compilation cache folder: ``option`` (``--cache-dir``), else ``NONHOLO_CACHE_DIR``,
    else JAX's own ``JAX_COMPILATION_CACHE_DIR``, else the user's cache folder; None when
    ``enabled`` is false (``--no-cache``)."""
    if not enabled:
        return None
    if option is not None:
        return FsPath(option).expanduser()
    for var in ("NONHOLO_CACHE_DIR", "JAX_COMPILATION_CACHE_DIR"):
        if os.environ.get(var):
            return FsPath(os.environ[var]).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or FsPath.home() / ".cache"
    return FsPath(base) / "nonholo" / "jax"


def human_bytes(n: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB", "TiB"):
        if abs(n) < 1024 or unit == "TiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    raise AssertionError  # pragma: no cover


def describe(plan, evaluator) -> list[tuple[str, str]]:
    """What a sweep will do, as (name, value) rows: ``--dry-run`` prints them."""
    if plan.mode == "grid":
        axes = " x ".join(f"{ax.label} ({len(ax.values)}, {ax.kind})" for ax in plan.axes)
    else:
        axes = ", ".join(f"{ax.label} ({ax.kind})" for ax in plan.axes)
    runs_per_chunk = len(evaluator.chunk_runs(0)) if evaluator.num_chunks else 0
    return [
        ("config", f"{plan.source} (sha256 {plan.config_sha256[:12]})"),
        ("robot", f"{plan.robot_kind} on {plan.scenario_name}"),
        ("axes", f"{plan.mode}: {axes}"),
        ("runs", f"{int(plan.num_runs):,}"),
        (
            "geometries",
            f"{int(evaluator.num_geometries):,} distinct (one ODE solve each, "
            f"{evaluator.steps_per_solve:,} steps at most"
            + (": sized from the path)" if evaluator.steps_from_path else ")"),
        ),
        ("chunks", f"{int(evaluator.num_chunks):,} of {runs_per_chunk:,} runs"),
        (
            "points",
            f"{int(evaluator.num_points):,} per run (the summary rule; dt sets the series only)",
        ),
        (
            "memory",
            f"~{human_bytes(evaluator.estimated_bytes)} per chunk (XLA temporaries, estimated)",
        ),
        *([("fastest", _fastest_row(plan))] if getattr(plan, "fastest", False) else []),
    ]


def _fastest_row(plan) -> str:
    from .fastest_grid import distinct_points

    count = len(distinct_points(plan)[0])
    return (f"{count:,} fastest-profile searches of {plan.fastest_points:,} knots after the "
            "chunks (runs that differ in profile axes alone share one)")  # fmt: skip


@contextlib.contextmanager
def out_lock(out_dir: FsPath):
    """Hold an exclusive lock on the OUT folder (a second sweep into it is refused)."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not POSIX: no lock
        yield
        return
    fd = os.open(out_dir, os.O_RDONLY)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise StoreError(f"another sweep is writing into {out_dir}") from None
        yield
    finally:
        os.close(fd)  # releases the lock


@dataclass
class SweepReport:
    """How a sweep went: run and chunk counts, failed and slipping runs (over the whole
    store, resumed chunks included), and times (s)."""

    out: FsPath
    runs: int
    chunks: int
    chunks_resumed: int
    chunks_computed: int = 0
    runs_computed: int = 0
    failed: int | None = None
    slipping: int | None = None
    lifted: int | None = None
    not_computed: int | None = None
    compile_s: float = 0.0
    compute_s: float = 0.0
    wall_s: float = 0.0
    interrupted: bool = False
    workers: dict[str, float] = field(default_factory=dict)
    program: str | None = None  # where this process's chunk function came from

    @property
    def complete(self) -> bool:
        return self.chunks_resumed + self.chunks_computed == self.chunks

    def rows(self) -> list[tuple[str, str]]:
        def count(n):
            return "-" if n is None else f"{n:,}"

        rate = f" ({self.runs_computed / self.compute_s:,.0f} runs/s)" if self.compute_s else ""
        compile_ = f"{self.compile_s:.2f} s"
        if len(self.workers) > 1:
            compile_ += f" (slowest of {len(self.workers)} workers)"
        elif self.program:
            compile_ += f" (program {self.program})"
        return [
            ("runs", f"{self.runs:,}"),
            (
                "chunks",
                f"{self.chunks_computed:,} computed, {self.chunks_resumed:,} resumed, "
                f"of {self.chunks:,}",
            ),
            ("failed", count(self.failed)),
            ("slipping", count(self.slipping)),
            *([("lifted", count(self.lifted))] if self.lifted is not None else []),
            *([("not computed", count(self.not_computed))] if self.not_computed else []),
            ("compile time", compile_),
            ("compute time", f"{self.compute_s:.2f} s{rate}"),
            ("wall time", f"{self.wall_s:.2f} s"),
        ]


def _tally(store: SweepStore, report: SweepReport) -> None:
    if "status" in store.variables:
        status = store.read("status")
        report.not_computed = int(np.count_nonzero(status < 0))
        report.failed = int(np.count_nonzero(status > 0))
    if "slips" in store.variables:
        report.slipping = int(np.count_nonzero(store.read("slips")))
    if "lifted" in store.variables:
        report.lifted = int(np.count_nonzero(store.read("lifted") > 0))


def run_sweep(
    job: SweepJob,
    store: SweepStore,
    evaluator,
    executor,
    *,
    console=None,
    progress: bool = True,
) -> SweepReport:
    """Compute every unfinished chunk of ``store`` with ``executor``; a rich progress bar on
    ``console`` (runs done, rate, ETA). Ctrl-C stops after the chunks already written and
    returns a report with ``interrupted``; finished chunks stay on disk."""
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        ProgressColumn,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )
    from rich.text import Text

    class RateColumn(ProgressColumn):
        def render(self, task):
            return Text("" if task.speed is None else f"{task.speed:,.0f} runs/s")

    start = time.perf_counter()
    done = store.done()
    pending = [int(i) for i in np.flatnonzero(~done)]
    n_runs = int(np.prod(store.shape))
    runs_done = n_runs - sum(len(evaluator.chunk_runs(i)) for i in pending)
    report = SweepReport(
        out=store.path.parent,
        runs=n_runs,
        chunks=store.num_chunks,
        chunks_resumed=int(done.sum()),
    )
    bar = Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("runs"),
        RateColumn(),
        TimeElapsedColumn(),
        TextColumn("ETA"),
        TimeRemainingColumn(),
        console=console,
        disable=not progress,
        transient=False,
    )

    def on_compiled(worker: str, seconds: float) -> None:
        report.workers[worker] = seconds
        report.compile_s = max(report.workers.values())
        bar.update(task, description="computing")

    def on_done(chunk: ChunkDone) -> None:
        report.chunks_computed += 1
        report.runs_computed += chunk.runs
        bar.advance(task, chunk.runs)

    with bar:
        task = bar.add_task("compiling" if pending else "done", total=n_runs, completed=runs_done)
        run_start = time.perf_counter()
        try:
            executor.run(job, pending, on_compiled, on_done, evaluator=evaluator)
        except KeyboardInterrupt:
            report.interrupted = True
    end = time.perf_counter()
    store.consolidate()  # the store's consolidated metadata, as the sweep leaves it
    if getattr(executor, "name", None) == "local":
        report.program = getattr(evaluator, "program_source", None)
    # Locally the compile precedes the first chunk; dask workers compile as their first
    # task starts, so there this is the time after the slowest worker's compile.
    report.compute_s = max(end - run_start - report.compile_s, 0.0) if pending else 0.0
    report.wall_s = end - start
    _tally(store, report)
    return report


def store_status(out_dir: FsPath, plan, evaluator, *, fresh: bool) -> str:
    """What ``nonholo sweep`` would do with ``out_dir`` (for ``--dry-run``); raises
    `StoreError` where it would refuse."""
    return inspect_store(out_dir, plan, evaluator, fresh=fresh).describe()
