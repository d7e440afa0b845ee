"""Traced programs kept on disk: a function traced once is exported (`jax.export`) into the
persistent compilation cache folder and read back by the next process that needs it, which
then neither traces it (seconds of Python for a run's model) nor compiles it (the XLA
executable is a hit of JAX's own persistent cache).

A program is keyed by everything its trace depends on (`program_key`): nonholo's source, the
versions of the libraries that trace and lower it, the backend and precision, and what the
caller names (the structure of its inputs, their shapes, static settings). Array values are
inputs of the program, never part of the key. Inputs and outputs are arrays in builtin
containers (tuples, lists, dicts), which `jax.export` serializes.
"""

from __future__ import annotations

import hashlib
import os
import sys
from collections.abc import Callable
from pathlib import Path

import equinox as eqx
import jax
from jax import export

_LIBRARIES = ("jax", "jaxlib", "diffrax", "equinox", "lineax", "optimistix", "numpy")


#: The path table's row counts: a program takes the smallest that holds its path's segments
#: (padded with zero-length lines, `nonholo.Path.table`), so paths of other segment kinds and
#: numbers of segments run the same program.
PATH_ROWS = (8, 16, 32, 64)


def path_rows(num_segments: int) -> int:
    """The rows of the table for a path of ``num_segments`` segments (`PATH_ROWS`; beyond
    the last, one per segment)."""
    return next((r for r in PATH_ROWS if num_segments <= r), num_segments)


def source_digest() -> bytes:
    """SHA-256 of nonholo's Python source (every module of the package, by relative path)."""
    root = Path(__file__).resolve().parents[1]
    h = hashlib.sha256()
    for f in sorted(root.rglob("*.py")):
        h.update(str(f.relative_to(root)).encode() + b"\0" + f.read_bytes())
    return h.digest()


def program_key(*parts: str) -> str:
    """SHA-256 of nonholo's source, the libraries' versions, the backend, device kind, x64
    and equinox's error mode, and ``parts`` (what the caller's trace depends on)."""
    h = hashlib.sha256()
    h.update(source_digest())
    for mod in _LIBRARIES:
        h.update(f"{mod}={getattr(sys.modules.get(mod), '__version__', '?')};".encode())
    device = jax.devices()[0]
    h.update(
        f"{jax.default_backend()};{device.device_kind};x64="
        f"{jax.config.jax_enable_x64};eqx={os.environ.get('EQX_ON_ERROR')};".encode()
    )
    for part in parts:
        h.update(part.encode() + b"\0")
    return h.hexdigest()


def structure_key(tree) -> str:
    """What a pytree of inputs contributes to a key: its structure, each array leaf's dtype
    and shape, and the repr of every other leaf (static fields: segment kinds, solver types,
    step budgets). Not the arrays' values."""
    leaves, treedef = jax.tree.flatten(tree)
    out = [str(treedef)]
    for leaf in leaves:
        if eqx.is_array(leaf):  # what `eqx.partition(..., eqx.is_array)` makes an input
            out.append(f"{leaf.dtype}{tuple(leaf.shape)}")
        else:
            out.append(repr(leaf))
    return ";".join(out)


def cached_program(fn: Callable, args: tuple, key: str) -> tuple[Callable, str]:
    """``fn`` (a function of ``args``, arrays in builtin containers) as a compiled callable,
    and where it came from: "read from the cache", "traced, exported to the cache",
    "traced (the cache folder is not writable)", or "traced" where JAX's persistent cache is
    off (then it is ``jax.jit(fn)`` itself). ``key`` (`program_key`) names the file; a file
    that does not load is traced and written again."""
    cache = jax.config.jax_compilation_cache_dir
    if not cache:
        return jax.jit(fn), "traced"
    path = Path(cache) / "nonholo-programs" / f"{key}.jaxexport"
    exported = None
    if path.is_file():
        try:
            exported = export.deserialize(bytearray(path.read_bytes()))
            source = "read from the cache"
        except Exception:  # a truncated or foreign file: trace again
            exported = None
    if exported is None:
        exported = export.export(jax.jit(fn))(*args)
        tmp = path.with_suffix(f".{os.getpid()}.tmp")
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp.write_bytes(exported.serialize())
            os.replace(tmp, path)  # atomic: a concurrent reader sees all of it or nothing
            source = "traced, exported to the cache"
        except OSError:  # a read-only or full cache folder: go on without keeping it
            source = "traced (the cache folder is not writable)"
    return jax.jit(exported.call), source


#: Points of the guide path that `recorded_run` returns for the path figure.
GUIDE_POINTS = 800


def recorded_run(robot, scenario, t, settings) -> tuple[dict, str]:
    """`nonholo.run` of ``robot`` on ``scenario`` at the instants ``t`` with ``settings``, as
    its `run_record` (host arrays) with the guide path's points (``guide_path``, (n, 2), m),
    from a program kept on disk (`cached_program`), and where the program came from. The
    robot's, scenario's and settings' arrays and ``t`` are the program's inputs, the path as
    its table (`path_rows` rows): a run that differs from a kept one in values alone
    (``--set``, other tolerances, another scenario file with a path of up to as many table
    rows and a profile of the same kind and knot count) reads it."""
    import numpy as np

    from .._evaluation.runs import run, run_record
    from .._model.scenario import Scenario

    path = scenario.path
    if hasattr(path, "table"):  # a structured path: as its table (`path_rows` rows)
        scenario = Scenario(path.table(path_rows(len(path.segments))), scenario.profile)
    arrays, static = eqx.partition((robot, scenario, settings), eqx.is_array)
    leaves, treedef = jax.tree.flatten(arrays)

    def program(leaves, t):
        r, sc, st = eqx.combine(jax.tree.unflatten(treedef, leaves), static)
        out = run_record(run(r, sc, t, st))
        # The guide path for the path figure, GUIDE_POINTS points along it (x, y in m).
        s = jax.numpy.linspace(0.0, sc.path.length, GUIDE_POINTS)
        out["guide_path"] = jax.vmap(sc.path.position)(s)
        return out

    t = jax.numpy.asarray(t)
    key = program_key("run record", structure_key((robot, scenario, settings)), structure_key(t))
    cache = jax.config.jax_compilation_cache_dir
    if (key, cache) not in _RECORDED:  # a second run of this structure in this process
        _RECORDED[key, cache] = cached_program(program, (leaves, t), key)
    fn, source = _RECORDED[key, cache]
    return {k: np.asarray(v) for k, v in jax.device_get(fn(leaves, t)).items()}, source


#: The run programs this process has built or read, by key and cache folder (the key holds
#: everything the trace depends on).
_RECORDED: dict[tuple, tuple[Callable, str]] = {}
