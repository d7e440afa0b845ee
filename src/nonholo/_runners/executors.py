r"""Where a sweep's chunks are computed: in this process (`LocalExecutor`) or as tasks on
dask.distributed (`DaskExecutor`, the optional extra ``nonholo[dask]``).

A chunk is one call of the compiled chunk function (`Evaluator.evaluate`) followed by its
write into the store and only then its mark in the manifest (`store`). Either
way the same function computes a chunk (`compute_chunk`), so the results are the same: a
dask task builds its own plan and `Evaluator` from the config file (the worker keeps them for
its later tasks: one compile per worker), checks that the file still has the sha256 the
sweep started with, and writes into the same store under a `distributed.Lock` (chunks may
share zarr chunks). Repeating a task writes the same values again.

Several local JAX devices (GPUs, or ``--xla_force_host_platform_device_count``): each chunk
is sharded over them along its run axis (`chunk_sharding`, a mesh with `AxisType.Auto`:
`jax.make_mesh` defaults to Explicit axes, which break diffrax's while loops), passed to the
evaluator as ``evaluate(i, sharding=...)`` (and to ``compile(sharding=...)`` where it takes
one); on one device, or with ``--no-shard``, nothing is passed.
"""

from __future__ import annotations

import collections
import inspect
import itertools
import os
import sys
import time
import uuid
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path as FsPath
from typing import Any

from .._files.store import ChunkWriter, StoreError, SweepStore, chunk_layout
from .._malloc import keep_freed_memory


def _load_sweep(path):
    from .._files.sweep_file import load_sweep

    return load_sweep(path)


def _make_evaluator(plan):
    from .compute import Evaluator

    return Evaluator(plan)


@dataclass(frozen=True)
class Backend:
    """How a process builds a sweep from its config file: ``load(path) -> SweepPlan`` and
    ``evaluator(plan) -> Evaluator``. Module-level functions (dask ships them by name)."""

    load: Callable[[FsPath], Any] = _load_sweep
    evaluator: Callable[[Any], Any] = _make_evaluator


BACKEND = Backend()


def configure_jax(cache_dir: FsPath | None) -> None:
    """Sweep mode for this process: equinox's runtime checks as NaN and JAX's persistent
    compilation cache in ``cache_dir`` (None: off).

    The cache refuses programs with host callbacks, which is what equinox's checks are
    (DESIGN.md, pitfalls), so ``EQX_ON_ERROR=nan`` unless the user chose a value. equinox
    reads the variable once, when it is imported (``equinox/_config.py``), and importing
    ``nonholo`` imports equinox, so where it is already imported the module global its
    checks read at trace time (``equinox._errors.EQX_ON_ERROR``) is set as well."""
    mode = os.environ.setdefault("EQX_ON_ERROR", "nan")
    errors = sys.modules.get("equinox._errors")
    if errors is not None and getattr(errors, "EQX_ON_ERROR", mode) != mode:
        errors.EQX_ON_ERROR = mode
    import jax

    if cache_dir is not None:
        cache_dir = FsPath(cache_dir).expanduser()
        cache_dir.mkdir(parents=True, exist_ok=True)
        jax.config.update("jax_compilation_cache_dir", str(cache_dir))
        # Cache every program that took a noticeable time to compile (default: 1 s).
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.2)


def use_compilation_cache(folder=None) -> FsPath:
    """Keep this process's compiled programs in JAX's persistent compilation cache, in the
    folder the ``nonholo`` commands use (``folder``, else ``NONHOLO_CACHE_DIR``, else
    ``JAX_COMPILATION_CACHE_DIR``, else ``~/.cache/nonholo/jax``), and return it: a notebook
    or script that calls it first compiles each program once per machine, and later runs
    (and the commands) read it back.

    The cache refuses programs with host callbacks, which equinox's runtime checks are; so
    like the commands it makes those checks return NaN (``EQX_ON_ERROR=nan``, unless the
    environment chose a mode). nonholo reports failures as statuses, not exceptions, so
    its results do not change; a check of the caller's own code then gives NaN instead of
    raising."""
    from .runner import cache_dir

    path = cache_dir(folder)
    configure_jax(path)
    return path


def chunk_sharding(enabled: bool = True):
    """A sharding of a chunk's leading (run) axis over all local devices; None on one (or
    when not ``enabled``: ``--no-shard``)."""
    if not enabled:
        return None
    import jax

    devices = jax.local_devices()
    if len(devices) < 2:
        return None
    from jax.sharding import AxisType, NamedSharding, PartitionSpec

    mesh = jax.make_mesh((len(devices),), ("run",), axis_types=(AxisType.Auto,), devices=devices)
    return NamedSharding(mesh, PartitionSpec("run"))


@dataclass(frozen=True)
class SweepJob:
    """What a process needs to compute chunks of a sweep (picklable)."""

    config: FsPath
    config_sha256: str
    store: FsPath
    backend: Backend = BACKEND
    cache_dir: FsPath | None = None
    shard: bool = True


@dataclass(frozen=True)
class ChunkDone:
    """A finished chunk: its index, number of runs, seconds to compute and write it, the
    compile time if this task compiled (else 0), and who computed it."""

    index: int
    runs: int
    seconds: float
    compile_s: float = 0.0
    worker: str = "local"


def compile_evaluator(evaluator, sharding=None) -> float:
    """``evaluator.compile()``, for ``sharding`` where its compile takes one (else the first
    sharded `evaluate` compiles again, outside the reported compile time)."""
    if sharding is not None and "sharding" in inspect.signature(evaluator.compile).parameters:
        return float(evaluator.compile(sharding=sharding))
    return float(evaluator.compile())


def compute_chunk(evaluator, store: SweepStore, i: int, *, sharding=None, lock=None) -> int:
    """Compute chunk ``i``, write it, then mark it done. Returns its number of runs."""
    runs = evaluator.chunk_runs(i)
    results = (
        evaluator.evaluate(i) if sharding is None else evaluator.evaluate(i, sharding=sharding)
    )
    if lock is None:
        store.write_chunk(runs, results)
        store.mark_done(i)
    else:
        with lock:
            store.write_chunk(runs, results)
            store.mark_done(i)
    return len(runs)


#: Chunks that `LocalExecutor` computes at once, each from its own thread. One chunk's
#: program is mostly a chain of small while-loop steps that XLA:CPU runs on one core; a
#: second chunk in flight keeps the other core busy (two_wheel_design.toml on the 2-core
#: development machine: 36 -> 22-25 ms per chunk; radius_speed_friction.toml 49 -> 28-36 ms).
CHUNK_THREADS = 2


def evaluate_chunks(
    evaluator, indices: Iterable[int], *, sharding=None, threads: int = CHUNK_THREADS
) -> Iterator[tuple[int, dict, float]]:
    """Evaluate chunks ``indices`` with at most ``threads`` of them in flight at once (JAX
    releases the GIL while a compiled function runs), yielding ``(index, results, seconds)``
    in the order of ``indices``. The compiled function is the same for every thread, so the
    results do not depend on ``threads``. Closing the generator early (Ctrl-C in the caller)
    drops the chunks not yet started and waits for those running."""
    if threads < 1:
        raise ValueError(f"threads must be >= 1, got {threads}")

    def one(i: int):
        start = time.perf_counter()
        results = (
            evaluator.evaluate(i) if sharding is None else evaluator.evaluate(i, sharding=sharding)
        )
        return i, results, time.perf_counter() - start

    pending = iter(indices)
    if threads == 1:
        for i in pending:
            yield one(i)
        return
    with ThreadPoolExecutor(threads, thread_name_prefix="nonholo-chunk") as pool:
        running = collections.deque(pool.submit(one, i) for i in itertools.islice(pending, threads))
        try:
            while running:
                done = running.popleft().result()
                nxt = next(pending, None)
                if nxt is not None:
                    running.append(pool.submit(one, nxt))
                yield done
        finally:
            for future in running:
                future.cancel()


class LocalExecutor:
    """Chunks in this process, with the evaluator the runner built: ``threads`` at a time
    (`evaluate_chunks`), while a background thread writes each finished chunk
    (`store.ChunkWriter`)."""

    name = "local"

    def __init__(self, threads: int = CHUNK_THREADS):
        if threads < 1:
            raise ValueError(f"threads must be >= 1, got {threads}")
        self.threads = int(threads)

    def run(
        self,
        job: SweepJob,
        pending: Sequence[int],
        on_compiled: Callable[[str, float], None],
        on_done: Callable[[ChunkDone], None],
        *,
        evaluator,
    ) -> None:
        if not pending:
            return
        store = SweepStore.open(job.store)
        sharding = chunk_sharding(job.shard)
        on_compiled("local", compile_evaluator(evaluator, sharding))
        seconds: dict[int, float] = {}
        writer = ChunkWriter(
            store,
            runs_per_chunk=len(evaluator.chunk_runs(pending[0])),
            on_written=lambda i, n: on_done(ChunkDone(i, n, seconds.pop(i, 0.0))),
        )
        chunks = evaluate_chunks(evaluator, pending, sharding=sharding, threads=self.threads)
        try:
            for i, results, took in chunks:
                seconds[i] = took
                writer.put(i, evaluator.chunk_runs(i), results)
        finally:
            chunks.close()  # on Ctrl-C: start no more chunks
            writer.close()  # and write the ones computed so far


# One (evaluator, store) per sweep in each dask worker process: one compile per worker.
_WORKER: dict[tuple[str, str], tuple[Any, SweepStore]] = {}


def _worker_state(job: SweepJob):
    """This worker's evaluator and store for ``job``, and the compile seconds if this call
    built them (else 0)."""
    keep_freed_memory()  # a worker of the `nonholo` command: the command's settings
    key = (str(job.config), job.config_sha256)
    if key in _WORKER:
        return (*_WORKER[key], 0.0)
    configure_jax(job.cache_dir)
    plan = job.backend.load(job.config)
    if plan.config_sha256 != job.config_sha256:
        raise StoreError(f"{job.config} changed while the sweep was running")
    evaluator = job.backend.evaluator(plan)
    store = SweepStore.open(job.store)
    # Chunk widths follow the device's memory (`compute.Budget`): a worker on another kind of
    # device would cut the sweep into other chunks than the store's, and chunk i would name
    # other runs here than in the runner.
    if chunk_layout(evaluator, int(plan.num_runs)) != store.layout_sha256:
        raise StoreError(
            f"this worker cuts {job.config} into other chunks than {job.store} holds "
            "(chunk widths follow the device: run the workers on the runner's kind of device)"
        )
    compile_s = compile_evaluator(evaluator, chunk_sharding(job.shard))
    _WORKER[key] = (evaluator, store)
    return (*_WORKER[key], compile_s)


def dask_task(job: SweepJob, i: int, lock_name: str | None) -> ChunkDone:
    """One chunk as a dask task (runs in the worker)."""
    evaluator, store, compile_s = _worker_state(job)
    lock = None
    worker = "worker"
    if lock_name is not None:
        from distributed import Lock, get_worker

        lock = Lock(lock_name)
        worker = str(get_worker().address)
    start = time.perf_counter()
    n = compute_chunk(evaluator, store, i, sharding=chunk_sharding(job.shard), lock=lock)
    return ChunkDone(i, n, time.perf_counter() - start, compile_s, worker)


class DaskExecutor:
    """Chunks as tasks on dask.distributed: a `LocalCluster` of ``workers`` processes (one
    thread each), or the running cluster at ``scheduler``. Workers must see the config file
    and the store at the same paths (a shared file system)."""

    name = "dask"

    def __init__(self, workers: int = 2, scheduler: str | None = None):
        if workers < 1:
            raise ValueError(f"--workers must be >= 1, got {workers}")
        self.workers = workers
        self.scheduler = scheduler
        self.dashboard: str | None = None

    @staticmethod
    def available() -> bool:
        try:
            import distributed  # noqa: F401
        except ImportError:
            return False
        return True

    def _client(self, stack):
        import logging

        from distributed import Client, LocalCluster

        if self.scheduler is not None:
            return stack.enter_context(Client(self.scheduler))
        env = {"EQX_ON_ERROR": os.environ.get("EQX_ON_ERROR", "nan")}
        cluster = stack.enter_context(
            LocalCluster(
                n_workers=self.workers,
                threads_per_worker=1,
                processes=True,
                dashboard_address=None,
                silence_logs=logging.ERROR,
                env=env,
            )
        )
        return stack.enter_context(Client(cluster))

    def run(
        self,
        job: SweepJob,
        pending: Sequence[int],
        on_compiled: Callable[[str, float], None],
        on_done: Callable[[ChunkDone], None],
        *,
        evaluator=None,
    ) -> None:
        if not pending:
            return
        from contextlib import ExitStack

        from distributed import as_completed

        token = uuid.uuid4().hex[:8]
        lock_name = f"nonholo-store-{job.config_sha256[:16]}"
        with ExitStack() as stack:
            client = self._client(stack)
            futures = [
                client.submit(dask_task, job, i, lock_name, key=f"nonholo-chunk-{i}-{token}")
                for i in pending
            ]
            try:
                for future in as_completed(futures):
                    done = future.result()
                    if done.compile_s:
                        on_compiled(done.worker, done.compile_s)
                    on_done(done)
            except BaseException:
                client.cancel(futures)
                raise
