r"""Sweep results on disk: ``OUT/results.zarr``, written chunk by chunk, read with xarray.

Layout (zarr format 3; xarray reads every array of the root group as a variable):

    results.zarr/
      zarr.json          root attributes: the config text and its sha256, the versions of
                         nonholo, jax, diffrax and equinox, the date, robot, scenario, mode,
                         the CF globals (`conventions`); and the consolidated metadata
      <label>/           grid mode: one coordinate per axis (its values, ``units``)
      run/, <label>/     zip and lhs modes: a ``run`` dimension, the parameters on it
      <variable>/        one array per `Evaluator.variables` entry, dims = `SweepPlan.dims`
      _manifest/         a subgroup xarray does not read: ``done`` (uint8, one per chunk)

Every array is created in full before the first chunk runs, with a fill value that cannot
pass for a result: NaN for floats, -1 for integers (decoded as ``not_computed``), ``False``
for booleans (a run's ``status`` tells it was not computed). A chunk's runs are flat indices
in C order of ``plan.shape``; `SweepStore.write_chunk` scatters them into the N-d arrays
(zarr ``vindex``), and only then `SweepStore.mark_done` sets the chunk's byte in the
manifest. Zarr's local store writes each object through a temporary file and a rename, so a
killed sweep leaves every object old or new, never torn: finished chunks stay finished and an
unmarked chunk is computed again. Writing a chunk twice writes the same values (repeating a
task is safe). Two writers whose chunks share a zarr chunk must not write at the same time
(read-modify-write): the dask executor takes a `distributed.Lock` around each write.

The root zarr.json also holds the metadata of every array and group below it (zarr's
consolidated metadata, `consolidate`), so ``xarray.open_zarr`` reads the store with one
request and without a warning. Chunks change no metadata: the consolidated copy is written
when the store is created, again when it is resumed or its attributes change
(`SweepStore.update_attrs`), and when a sweep ends (`SweepStore.consolidate`). nonholo
itself reads each node's own zarr.json.

Opening a store executes no code: `check_store_safe` reads the JSON metadata and refuses
anything but zarr format 3 with numeric or boolean arrays and the plain codecs (no object
dtype, no pickle, no format-2 metadata), in each node's zarr.json and in the consolidated
copy, before xarray opens it.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import queue
import shutil
import threading
import time
import warnings
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path as FsPath

import numpy as np

from .conventions import (
    CONVENTIONS,
    VERSION_KEYS,
    append_history,
    derived_attrs,
    global_attrs,
    versions,
)

STORE_NAME = "results.zarr"
MANIFEST = "_manifest"
FORMAT = "nonholo-sweep/1"
NOT_COMPUTED = -1
NOT_COMPUTED_LABEL = "not_computed"
UNKNOWN_LABEL = "unknown"
#: Runs per zarr chunk (at least) and per batched write: zarr's cost is per call and per
#: object, so few large writes beat many small ones (1e6 runs x 20 variables on this
#: machine: 2.8 s in writes of 65,536 runs, 20 s in writes of 4,096).
BLOCK_RUNS = 65536
#: Seconds a writer gathers finished chunks before it writes them together (`ChunkWriter`):
#: a write costs ~50 ms whatever its size (every variable's zarr chunk is rewritten), so
#: writing two_wheel_design.toml's 410 small chunks one by one took 7-9 s of CPU from the
#: compute next to it (21-23 s against 14.5 s without writes, this 2-core machine). A kill
#: loses at most this much computed work; the resumed sweep recomputes it.
WRITE_INTERVAL = 1.0

#: Metadata `check_store_safe` accepts: numeric and boolean arrays, plain codecs.
SAFE_DATA_TYPES = frozenset(
    {"bool"}
    | {f"int{n}" for n in (8, 16, 32, 64)}
    | {f"uint{n}" for n in (8, 16, 32, 64)}
    | {"float32", "float64"}
)
SAFE_CODECS = frozenset(
    {"bytes", "zstd", "blosc", "gzip", "crc32c", "transpose", "sharding_indexed"}
)


class StoreError(ValueError):
    """A results store that cannot be used as asked (the CLI exits 2 with the message)."""


def store_path(out: str | FsPath) -> FsPath:
    """``OUT/results.zarr`` for a sweep folder ``OUT``; a path ending in ``.zarr`` as is."""
    out = FsPath(out)
    return out if out.suffix == ".zarr" else out / STORE_NAME


def _jsonable(value):
    """Attribute values as JSON (zarr attributes are JSON): numpy scalars and arrays too."""
    if isinstance(value, Mapping):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    if isinstance(value, np.generic):
        return value.item()
    if value is None or isinstance(value, str | bool | int | float):
        return value
    return str(value)


def fill_value(dtype: np.dtype):
    """The value an unwritten run reads as: NaN, -1 (``not_computed``), uint max, False."""
    dtype = np.dtype(dtype)
    if dtype.kind == "f":
        return np.nan
    if dtype.kind == "i":
        return NOT_COMPUTED
    if dtype.kind == "u":
        return np.iinfo(dtype).max
    if dtype.kind == "b":
        return False
    raise StoreError(f"variables must be numeric or boolean, not {dtype} (no object arrays)")


def zarr_chunks(shape: tuple[int, ...], target: int) -> tuple[int, ...]:
    """Zarr chunk shape of about ``target`` elements, whole trailing dimensions first, so a
    block of consecutive runs (C order) touches few zarr chunks."""
    chunks = []
    remaining = max(int(target), 1)
    for n in reversed(shape):
        c = max(min(n, remaining), 1)
        chunks.append(c)
        remaining = max(remaining // n, 1) if c == n else 1
    return tuple(reversed(chunks))


def chunk_layout(evaluator, num_runs: int) -> str:
    """sha256 of the run indices of every chunk, after checking that the chunks cover each
    run exactly once (else some runs would silently keep their fill values)."""
    h = hashlib.sha256()
    count = np.zeros(num_runs, dtype=np.int64)
    for i in range(evaluator.num_chunks):
        runs = np.asarray(evaluator.chunk_runs(i), dtype=np.int64)
        if runs.ndim != 1 or (runs.size and (runs.min() < 0 or runs.max() >= num_runs)):
            raise ValueError(f"chunk {i}: run indices must be 1-D in [0, {num_runs})")
        np.add.at(count, runs, 1)
        h.update(np.int64(i).tobytes())
        h.update(runs.tobytes())
    if not np.all(count == 1):
        bad = int(np.flatnonzero(count != 1)[0])
        raise ValueError(f"the chunks must cover each run once; run {bad} is in {count[bad]}")
    return h.hexdigest()


def check_store_safe(path: str | FsPath) -> None:
    """Refuse a store whose metadata could make reading it run code or build objects: only
    zarr format 3, numeric/boolean data types and the codecs in `SAFE_CODECS`, in every
    zarr.json and in the consolidated metadata a group's zarr.json holds (what a reader
    using it sees instead of the nodes' own files). Reads JSON only (nothing is decoded)."""
    path = FsPath(path)
    if not (path / "zarr.json").is_file():
        raise StoreError(f"{path} is not a zarr (format 3) store: no zarr.json")
    for legacy in (".zarray", ".zgroup", ".zattrs", ".zmetadata"):
        found = next(path.rglob(legacy), None)
        if found is not None:
            raise StoreError(f"{found}: zarr format 2 metadata is refused (format 3 only)")
    for meta_file in sorted(path.rglob("zarr.json")):
        _check_node(json.loads(meta_file.read_text()), meta_file.parent)


def _check_node(meta, where) -> None:
    if not isinstance(meta, dict):
        raise StoreError(f"{where}: metadata is not a JSON object")
    if meta.get("zarr_format") != 3:
        raise StoreError(f"{where}: zarr_format {meta.get('zarr_format')!r}, expected 3")
    node = meta.get("node_type")
    if node == "group":
        consolidated = meta.get("consolidated_metadata")
        if consolidated is None:
            return
        if not isinstance(consolidated, dict) or consolidated.get("kind") != "inline":
            raise StoreError(f"{where}: consolidated metadata refused (only kind 'inline')")
        members = consolidated.get("metadata") or {}
        if not isinstance(members, dict):
            raise StoreError(f"{where}: consolidated metadata is not a JSON object")
        for name, member in members.items():
            _check_node(member, f"{where} (consolidated metadata of {name!r})")
        return
    if node != "array":
        raise StoreError(f"{where}: node type {node!r} refused (group or array only)")
    dtype = meta.get("data_type")
    if not (isinstance(dtype, str) and dtype in SAFE_DATA_TYPES):
        raise StoreError(f"{where}: data type {dtype!r} refused (numeric or bool only)")
    if meta.get("storage_transformers"):
        raise StoreError(f"{where}: storage transformers are refused")
    _check_codecs(meta.get("codecs", []), where)


def consolidate(path: str | FsPath) -> None:
    """Write the metadata of every node below the store's root into its zarr.json (zarr's
    consolidated metadata), replacing what was there: ``xarray.open_zarr`` then reads it
    without a warning. Zarr notes that format 3 does not specify consolidated metadata yet;
    nonholo knows, so that note is silenced here."""
    import zarr

    with warnings.catch_warnings():
        warnings.filterwarnings(
            "ignore", message="Consolidated metadata is currently not part", category=UserWarning
        )
        zarr.consolidate_metadata(str(path), zarr_format=3)


def _check_codecs(codecs, where) -> None:
    for codec in codecs:
        name = codec.get("name") if isinstance(codec, dict) else codec
        if name not in SAFE_CODECS:
            raise StoreError(f"{where}: codec {name!r} refused (allowed: {sorted(SAFE_CODECS)})")
        if isinstance(codec, dict):
            config = codec.get("configuration") or {}
            for key in ("codecs", "index_codecs"):
                _check_codecs(config.get(key, []), where)


def _root_attrs(plan, num_chunks: int) -> dict:
    now = _dt.datetime.now(_dt.UTC)
    title = f"nonholo sweep: {plan.robot_kind} on {plan.scenario_name}"
    attrs = {
        **global_attrs(title, "sweep", when=now),
        "format": FORMAT,
        "config": plan.config_text,
        "config_sha256": plan.config_sha256,
        "config_source": str(plan.source),
        "robot_kind": plan.robot_kind,
        "scenario": plan.scenario_name,
        "mode": plan.mode,
        "dt": plan.dt,
        "duration": plan.duration,
        "num_runs": int(plan.num_runs),
        "num_chunks": int(num_chunks),
        "chunk": int(plan.chunk) if plan.chunk is not None else None,
        "created": now.isoformat(timespec="seconds"),
    }
    return _jsonable(attrs)


def _attrs(attrs: Mapping) -> dict:
    """JSON attributes without the unset ones (netCDF has no null)."""
    return {k: v for k, v in _jsonable(attrs).items() if v is not None}


class SweepStore:
    """The results store of one sweep, for writing. `create` makes it in full (coordinates
    written, variables at their fill values, an empty manifest); `open` reopens it (a dask
    worker, a resumed sweep)."""

    def __init__(self, path: FsPath, group):
        self.path = FsPath(path)
        self._group = group
        self._manifest = group[MANIFEST]
        self._done = self._manifest["done"]
        self.dims = tuple(self._manifest.attrs["dims"])
        self.shape = tuple(int(n) for n in self._manifest.attrs["shape"])
        self.variables = tuple(self._manifest.attrs["variables"])
        self.post_variables = tuple(self._manifest.attrs.get("post_variables", ()))
        self._arrays = {name: group[name] for name in (*self.variables, *self.post_variables)}

    @property
    def attrs(self) -> dict:
        return dict(self._group.attrs)

    @property
    def num_chunks(self) -> int:
        return int(self._done.shape[0])

    @property
    def layout_sha256(self) -> str:
        return str(self._manifest.attrs["layout_sha256"])

    @classmethod
    def open(cls, path: str | FsPath, *, mode: str = "r+") -> SweepStore:
        """Reopen a store (``mode="r"`` to read only). Reads each node's own metadata, not
        the consolidated copy."""
        import zarr

        path = FsPath(path)
        if not (path / MANIFEST / "zarr.json").is_file():
            raise StoreError(f"{path} is not a finished nonholo sweep store (no {MANIFEST})")
        group = zarr.open_group(path, mode=mode, zarr_format=3, use_consolidated=False)
        return cls(path, group)

    def consolidate(self) -> None:
        """Refresh the consolidated metadata (`consolidate`): after the store's arrays or
        attributes changed, and when a sweep ends."""
        consolidate(self.path)

    def update_attrs(self, attrs: Mapping) -> None:
        """Set root attributes (those set to None are left out), then refresh the
        consolidated metadata. The root's zarr.json keeps its consolidated copy
        meanwhile (the children did not change), so a reader never finds it missing."""
        import zarr

        group = zarr.open_group(self.path, mode="r+", zarr_format=3)  # keeps the copy
        group.attrs.update(_attrs(attrs))
        self.consolidate()
        self._group = zarr.open_group(self.path, mode="r+", zarr_format=3, use_consolidated=False)

    @classmethod
    def create(cls, path: str | FsPath, plan, evaluator, *, layout_sha256: str) -> SweepStore:
        """Create the store for ``plan`` and ``evaluator`` at ``path`` (which must not exist).
        The manifest is created last: a store without it was interrupted while being made."""
        import zarr

        path = FsPath(path)
        variables = dict(evaluator.variables)
        post = dict(getattr(evaluator, "post_variables", {}) or {})
        labels = [ax.label for ax in plan.axes]
        grid = plan.mode == "grid" and bool(plan.axes)
        dims = tuple(plan.dims)
        shape = tuple(int(n) for n in plan.shape) if grid else (int(plan.num_runs),)
        clash = (set(labels) | {"run"}) & (set(variables) | set(post))
        if clash:
            raise StoreError(f"variables named like a coordinate: {sorted(clash)}")
        per_chunk = len(evaluator.chunk_runs(0)) if evaluator.num_chunks else 1
        target = max(per_chunk, BLOCK_RUNS)
        group = zarr.open_group(
            path,
            mode="w-",
            zarr_format=3,
            attributes=_attrs(_root_attrs(plan, evaluator.num_chunks)),
        )

        def coord(name, dim, values, attrs):
            values = np.asarray(values)
            if values.dtype.kind not in "biuf":
                raise StoreError(f"axis {name!r}: values must be numeric, not {values.dtype}")
            arr = group.create_array(
                name,
                shape=values.shape,
                chunks=values.shape or None,
                dtype=values.dtype,
                fill_value=fill_value(values.dtype),
                dimension_names=[dim],
                attributes=_attrs(attrs),
            )
            arr[...] = values

        def axis_attrs(ax):
            return {
                "units": ax.units,
                "long_name": ax.param,
                "param": ax.param,
                "kind": getattr(ax, "kind", ""),
            }

        if grid:
            for ax in plan.axes:
                coord(ax.label, ax.label, ax.values, axis_attrs(ax))
            var_extra = {}
        else:
            n = int(plan.num_runs)
            run_attrs = {"units": "1", "long_name": "run index"}
            coord("run", "run", np.arange(n, dtype=np.int64), run_attrs)
            run_values = plan.run_values()
            for ax in plan.axes:
                values = np.asarray(run_values[ax.param])
                if values.shape != (n,):
                    raise StoreError(f"axis {ax.label!r}: {values.shape} values for {n} runs")
                coord(ax.label, "run", values, axis_attrs(ax))
            var_extra = {"coordinates": " ".join(labels)} if labels else {}
        chunks = zarr_chunks(shape, target)
        for name, info in {**variables, **post}.items():
            dtype = np.dtype(info.dtype)
            attrs = {"units": info.units, "long_name": info.long_name}
            attrs.update(getattr(info, "attrs", None) or {})
            attrs.update(var_extra)
            group.create_array(
                name,
                shape=shape,
                chunks=chunks,
                dtype=dtype,
                fill_value=fill_value(dtype),
                dimension_names=list(dims),
                attributes=_attrs(attrs),
            )
        manifest = zarr.open_group(
            path / MANIFEST,
            mode="w-",
            zarr_format=3,
            attributes={
                "config_sha256": plan.config_sha256,
                "layout_sha256": layout_sha256,
                "dims": list(dims),
                "shape": list(shape),
                "variables": list(variables),
                # computed over the whole sweep once its chunks are done (`write_post`)
                "post_variables": list(post),
                "post_done": False,
            },
        )
        manifest.create_array(
            "done", shape=(evaluator.num_chunks,), chunks=(1,), dtype="uint8", fill_value=0
        )
        consolidate(path)
        return cls.open(path)

    def done(self) -> np.ndarray:
        """Which chunks are finished (bool, one per chunk)."""
        if self.num_chunks == 0:
            return np.zeros(0, dtype=bool)
        return np.asarray(self._done[:]) == 1

    def write_chunk(self, runs, results: Mapping[str, np.ndarray]) -> None:
        """Write one chunk's results (each of shape ``(len(runs),)``) at its flat run indices.
        Does not mark the chunk done (`mark_done`, after this returns)."""
        runs = np.asarray(runs, dtype=np.int64)
        missing = set(self.variables) - set(results)
        extra = set(results) - set(self.variables)
        if missing or extra:
            raise ValueError(f"chunk results: missing {sorted(missing)}, unknown {sorted(extra)}")
        index = np.unravel_index(runs, self.shape)
        for name in self.variables:
            arr = self._arrays[name]
            value = np.asarray(results[name])
            if value.shape != runs.shape:
                raise ValueError(f"{name}: shape {value.shape}, expected {runs.shape}")
            if not np.can_cast(value.dtype, arr.dtype, "same_kind"):
                raise ValueError(f"{name}: dtype {value.dtype} does not fit {arr.dtype}")
            arr.vindex[index] = value.astype(arr.dtype, copy=False)

    def post_done(self) -> bool:
        """Whether the `post_variables` are written (trivially, where there are none)."""
        return not self.post_variables or bool(self._manifest.attrs.get("post_done", False))

    def write_post(self, results: Mapping[str, np.ndarray]) -> None:
        """Write every post variable in full (arrays of the store's shape), then mark them
        done and refresh the consolidated metadata."""
        if set(results) != set(self.post_variables):
            raise ValueError(f"post results: {sorted(results)}, expected "
                             f"{sorted(self.post_variables)}")  # fmt: skip
        for name in self.post_variables:
            value = np.asarray(results[name])
            if value.shape != self.shape:
                raise ValueError(f"{name}: shape {value.shape}, expected {self.shape}")
            arr = self._arrays[name]
            arr[...] = value.astype(arr.dtype, copy=False)
        self._manifest.attrs["post_done"] = True
        self.consolidate()

    def mark_done(self, *indices: int) -> None:
        """Mark chunks finished (after their data is written)."""
        if indices:
            self._done.vindex[(np.asarray(indices, dtype=np.int64),)] = 1

    def read(self, name: str) -> np.ndarray:
        return np.asarray(self._arrays[name][...])

    def resume_problem(self, plan, layout_sha256: str) -> str | None:
        """Why this store cannot be resumed for ``plan`` (None if it can)."""
        attrs = self.attrs
        if attrs.get("config_sha256") != plan.config_sha256:
            return (
                f"{self.path} holds results of another config "
                f"(sha256 {str(attrs.get('config_sha256'))[:12]}..., this config "
                f"{plan.config_sha256[:12]}...)"
            )
        now = versions()
        changed = [k for k in VERSION_KEYS if attrs.get(k) != now[k]]
        if changed:
            was = ", ".join(f"{k.removesuffix('_version')} {attrs.get(k)}" for k in changed)
            is_ = ", ".join(f"{now[k]}" for k in changed)
            return f"{self.path} was written by {was} (now {is_}): resuming would mix versions"
        if self.layout_sha256 != layout_sha256:
            return f"{self.path} was cut into other chunks than this sweep's"
        return None


class ChunkWriter:
    """Writes finished chunks into a store from a background thread, so the next chunk
    computes meanwhile. The chunks that finish within ``interval`` seconds of the last write
    (or of the writer's start) are written together (one zarr write per variable, up to
    ``max_runs`` runs), then marked done, then reported to ``on_written(index, runs)``.
    `close` writes whatever is queued (computed chunks are kept on Ctrl-C) and re-raises a
    failed write; `put` blocks while ``max_runs`` runs wait."""

    def __init__(
        self,
        store: SweepStore,
        *,
        runs_per_chunk: int,
        on_written: Callable[[int, int], None] | None = None,
        max_runs: int = BLOCK_RUNS,
        interval: float = WRITE_INTERVAL,
    ):
        self._store = store
        self._interval = float(interval)
        self._on_written = on_written or (lambda i, n: None)
        self._max_runs = max(max_runs, runs_per_chunk, 1)
        self._queue: queue.Queue = queue.Queue(
            maxsize=max(self._max_runs // max(runs_per_chunk, 1), 1)
        )
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._loop, name="nonholo-store-writer", daemon=True)
        self._thread.start()

    def put(self, i: int, runs, results: Mapping[str, np.ndarray]) -> None:
        if self._error is not None:
            raise self._error
        self._queue.put((int(i), np.asarray(runs, dtype=np.int64), dict(results)))

    def close(self) -> None:
        self._queue.put(None)
        self._thread.join()
        if self._error is not None:
            raise self._error

    def _loop(self) -> None:
        stop = False
        last_write = time.monotonic()
        while not stop:
            batch = [self._queue.get()]
            if batch[0] is None:
                return
            n = len(batch[0][1])
            due = last_write + self._interval
            while n < self._max_runs:
                wait = due - time.monotonic()
                try:
                    item = self._queue.get(timeout=wait) if wait > 0 else self._queue.get_nowait()
                except queue.Empty:
                    break
                if item is None:
                    stop = True
                    break
                batch.append(item)
                n += len(item[1])
            if self._error is None:
                try:
                    self._write(batch)
                except BaseException as e:  # reported by put / close
                    self._error = e
            last_write = time.monotonic()

    def _write(self, batch) -> None:
        runs = np.concatenate([b[1] for b in batch])
        names = batch[0][2].keys()
        results = {k: np.concatenate([np.asarray(b[2][k]) for b in batch]) for k in names}
        self._store.write_chunk(runs, results)
        self._store.mark_done(*(i for i, _, _ in batch))
        for i, r, _ in batch:
            self._on_written(i, len(r))


@dataclass(frozen=True)
class StorePlan:
    """What a sweep will do with its OUT folder: ``action`` is ``"new"``, ``"resume"``
    (``done`` of ``total`` chunks on disk), ``"replace"`` (``--fresh``) or ``"remake"`` (a
    store interrupted while being created: nothing was computed)."""

    path: FsPath
    action: str
    layout_sha256: str
    done: int = 0
    total: int = 0

    def describe(self) -> str:
        return {
            "new": f"{self.path}: new",
            "resume": f"{self.path}: resumes, {self.done:,} of {self.total:,} chunks on disk",
            "replace": f"{self.path}: exists, replaced (--fresh)",
            "remake": f"{self.path}: unfinished creation, made again",
        }[self.action]


def inspect_store(out_dir: str | FsPath, plan, evaluator, *, fresh: bool = False) -> StorePlan:
    """Decide, without changing anything, what `prepare_store` will do. Raises `StoreError`
    when ``out_dir`` is a file, holds something else than a sweep store, or a store of
    another config (or versions, or chunking) and ``fresh`` is false."""
    out_dir = FsPath(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise StoreError(f"--out {out_dir} is an existing file, not a folder")
    if out_dir.suffix == ".zarr":
        raise StoreError(f"--out {out_dir}: name the output folder; results.zarr goes inside it")
    path = out_dir / STORE_NAME
    layout = chunk_layout(evaluator, int(plan.num_runs))
    if not path.exists():
        return StorePlan(path, "new", layout)
    if not path.is_dir():
        raise StoreError(f"{path} is a file, not a results store; move it away")
    root = path / "zarr.json"
    attrs = json.loads(root.read_text()).get("attributes", {}) if root.is_file() else {}
    if attrs.get("format") != FORMAT:
        raise StoreError(f"{path} exists and is not a nonholo sweep store; move it away")
    if fresh:
        return StorePlan(path, "replace", layout)
    if not (path / MANIFEST / "zarr.json").is_file():
        if attrs.get("config_sha256") != plan.config_sha256:
            raise StoreError(f"{path} holds an unfinished store of another config; use --fresh")
        return StorePlan(path, "remake", layout)
    store = SweepStore.open(path, mode="r")
    problem = store.resume_problem(plan, layout)
    if problem is not None:
        raise StoreError(f"{problem}; rerun with --fresh to start over")
    return StorePlan(path, "resume", layout, int(store.done().sum()), store.num_chunks)


def prepare_store(out_dir: str | FsPath, plan, evaluator, *, fresh: bool = False):
    """The store under ``out_dir`` for this sweep: created, or reopened to resume
    (`inspect_store` decides; its refusals are raised here). Returns ``(store, resumed)``
    with ``resumed`` the number of chunks already finished."""
    decision = inspect_store(out_dir, plan, evaluator, fresh=fresh)
    if decision.action == "resume":
        store = SweepStore.open(decision.path)
        history = store.attrs.get("history")
        what = f"sweep (resumed, {decision.done} of {decision.total} chunks on disk)"
        # (a store of an earlier nonholo gains the CF globals and its consolidated metadata)
        attrs = {"Conventions": CONVENTIONS, "history": append_history(history, what)}
        store.update_attrs(attrs)  # and consolidates
        return store, decision.done
    if decision.action in ("replace", "remake"):
        shutil.rmtree(decision.path)
    FsPath(out_dir).mkdir(parents=True, exist_ok=True)
    store = SweepStore.create(decision.path, plan, evaluator, layout_sha256=decision.layout_sha256)
    return store, 0


def decode_flags(da):
    """A CF flag variable (``flag_values``, ``flag_meanings``) as its labels: ``-1`` reads
    ``not_computed``, codes outside the flags ``unknown``. Other variables unchanged."""
    import xarray as xr

    attrs = dict(da.attrs)
    if "flag_values" not in attrs or "flag_meanings" not in attrs:
        return da
    codes = np.atleast_1d(np.asarray(attrs.pop("flag_values"))).astype(np.int64)
    meanings = str(attrs.pop("flag_meanings")).split()
    if len(codes) != len(meanings):
        raise StoreError(f"{da.name}: {len(codes)} flag_values, {len(meanings)} flag_meanings")
    values = np.asarray(da.values).astype(np.int64)
    width = max(len(s) for s in [*meanings, NOT_COMPUTED_LABEL, UNKNOWN_LABEL])
    labels = np.full(values.shape, UNKNOWN_LABEL, dtype=f"<U{width}")
    labels[values == NOT_COMPUTED] = NOT_COMPUTED_LABEL
    for code, meaning in zip(codes, meanings, strict=True):
        labels[values == code] = meaning
    attrs["categories"] = " ".join(meanings)
    return xr.DataArray(labels, dims=da.dims, coords=da.coords, attrs=attrs, name=da.name)


def open_results(out: str | FsPath, *, decode: bool = True):
    """The results of a sweep as an `xarray.Dataset` (lazily read, no dask).

    ``out`` is the sweep folder (or its ``results.zarr``). With ``decode``, flag variables
    (``status``, ``binding_wheel``, ...) hold their labels (``"ok"``, ``"2"``, ...) instead of
    their codes. attrs ``chunks_done`` / ``chunks_total`` say how much was computed; a partial
    store warns, and its runs not yet computed read NaN / ``not_computed``."""
    import xarray as xr

    path = store_path(out)
    if not path.is_dir():
        raise StoreError(f"no results store at {path}")
    check_store_safe(path)
    ds = xr.open_zarr(
        path,
        consolidated=False,
        zarr_format=3,
        chunks=None,
        decode_times=False,
        decode_timedelta=False,
    )
    store = SweepStore.open(path, mode="r")
    done_total = store.done()
    ds.attrs["chunks_done"] = int(done_total.sum())
    ds.attrs["chunks_total"] = int(done_total.size)
    if done_total.sum() < done_total.size:
        warnings.warn(
            f"{path}: {int(done_total.sum())} of {done_total.size} chunks computed; "
            "rerun the sweep to finish it",
            stacklevel=2,
        )
    order = [v for v in (*store.variables, *store.post_variables) if v in ds.data_vars]
    ds = ds[order]  # the evaluator's order (zarr lists arrays in no particular order)
    if decode:
        for name in list(ds.data_vars):
            if "flag_values" in ds[name].attrs:
                ds[name] = decode_flags(ds[name])
    return ds


def export_netcdf(out: str | FsPath, to: str | FsPath, *, allow_partial: bool = False):
    """Write the sweep's results as one netCDF file (h5netcdf; flags as CF codes)."""
    from .datasets import write_dataset

    to = FsPath(to)
    if to.is_dir():
        raise StoreError(f"--to {to} is a folder; name a .nc file")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ds = open_results(out, decode=False)
    if ds.attrs["chunks_done"] < ds.attrs["chunks_total"] and not allow_partial:
        raise StoreError(
            f"{store_path(out)}: only {ds.attrs['chunks_done']} of {ds.attrs['chunks_total']} "
            "chunks computed; finish the sweep or pass --allow-partial"
        )
    ds = ds.load().drop_encoding()
    ds.attrs = derived_attrs(ds.attrs, "export")  # the store's title, versions and history
    write_dataset(ds, to)
    return to
