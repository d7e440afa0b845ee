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

import builtins
import dataclasses
import hashlib
import inspect
import os
import sys
import types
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
    root = Path(__file__).resolve().parent
    h = hashlib.sha256()
    for f in sorted(root.rglob("*.py")):
        h.update(str(f.relative_to(root)).encode() + b"\0" + f.read_bytes())
    return h.digest()


def program_key(*parts: str) -> str | None:
    """SHA-256 of nonholo's source, the libraries' versions, the backend, device kind, x64
    and equinox's error mode, and ``parts`` (what the caller's trace depends on); None where a
    part holds `UNPINNED` (`structure_key`: code no source file pins)."""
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
        if UNPINNED in part:  # code the key cannot pin: such a program is not kept
            return None
        h.update(part.encode() + b"\0")
    return h.hexdigest()


#: What `structure_key` writes for a class whose source it cannot read (`program_key` then
#: returns None: the program is traced each time, never kept).
UNPINNED = "<unpinned code>"
#: Modules whose code the key pins by their versions (`_LIBRARIES`) or source (nonholo).
_PINNED = ("nonholo", *_LIBRARIES)
#: Python's own classes that the builtins module does not name.
_BUILTIN_TYPES = (type(None), type(Ellipsis), type(NotImplemented), types.FunctionType,
                  types.BuiltinFunctionType, types.MethodType)  # fmt: skip


def _classes(tree, found: dict) -> None:
    """Every class of the modules and containers inside ``tree``, and every plain function
    held there, by qualified name."""
    cls = type(tree)
    found.setdefault(f"{cls.__module__}.{cls.__qualname__}", cls)
    if isinstance(tree, types.FunctionType):  # a function held in a field: its code too
        found.setdefault(f"{tree.__module__}.{tree.__qualname__}", tree)
    elif isinstance(tree, eqx.Module):
        for field in dataclasses.fields(tree):
            _classes(getattr(tree, field.name, None), found)
    elif isinstance(tree, list | tuple):
        for x in tree:
            _classes(x, found)
    elif isinstance(tree, dict):
        for x in tree.values():
            _classes(x, found)


def _code_of(classes: dict) -> list[str]:
    """A digest of the source file of every class defined outside nonholo and the pinned
    libraries (a user's robot, say): its code is part of the program the key names. A class
    without a readable source file (defined in ``__main__`` interactively, or in a notebook)
    gives `UNPINNED`."""
    out = []
    for name, cls in sorted(classes.items()):
        module = cls.__module__ or ""
        if module.split(".")[0] in _PINNED or (module == "builtins" and (
            getattr(builtins, cls.__qualname__, None) is cls or cls in _BUILTIN_TYPES
        )):  # pinned by nonholo's source or the library versions; or Python's own
            continue
        try:
            digest = hashlib.sha256(Path(inspect.getfile(cls)).read_bytes()).hexdigest()
        except (TypeError, OSError):
            return [UNPINNED]
        out.append(f"{name}@{digest}")
    return out


def structure_key(tree) -> str:
    """What a pytree of inputs contributes to a key: its structure, each array leaf's dtype
    and shape, and the repr of every other leaf (static fields: segment kinds, solver types,
    step budgets), and the source file of every class in it that is defined outside nonholo
    (`_code_of`: a user's robot class, whose code the program holds). Not the arrays'
    values."""
    leaves, treedef = jax.tree.flatten(tree)
    out = [str(treedef)]
    for leaf in leaves:
        if eqx.is_array(leaf):  # what `eqx.partition(..., eqx.is_array)` makes an input
            out.append(f"{leaf.dtype}{tuple(leaf.shape)}")
        else:
            out.append(repr(leaf))
    classes: dict = {}
    _classes(tree, classes)
    for leaf in leaves:  # static leaves may be classes too (a robot type in a summary)
        if isinstance(leaf, type):
            classes.setdefault(f"{leaf.__module__}.{leaf.__qualname__}", leaf)
    return ";".join(out + _code_of(classes))


def cached_program(fn: Callable, args: tuple, key: str | None) -> tuple[Callable, str]:
    """``fn`` (a function of ``args``, arrays in builtin containers) as a compiled callable,
    and where it came from: "read from the cache", "traced, exported to the cache",
    "traced (the cache folder is not writable)", or "traced" where JAX's persistent cache is
    off (then it is ``jax.jit(fn)`` itself). ``key`` (`program_key`) names the file; a file
    that does not load is traced and written again."""
    cache = jax.config.jax_compilation_cache_dir
    if not cache:
        return jax.jit(fn), "traced"
    if key is None:  # `program_key`: code outside nonholo that no source file pins
        return jax.jit(fn), "traced (a class without a source file: not kept)"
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


def compile_together(calls: list[tuple[Callable, tuple]]) -> list[Callable]:
    """Each ``(fn, args)`` of ``calls`` (``fn`` a jitted function, `cached_program`'s) compiled
    for its ``args`` (ahead of time: the compiled callable takes arrays of the same shapes and
    dtypes only), all at once, one thread each: XLA's compile of a program is one thread's
    work and releases the GIL, so two programs compile in about the time of the longer one
    on two cores (an envelope's values and derivatives). JAX's persistent cache
    serves each as it would a call."""
    if len(calls) < 2:
        return [fn.lower(*args).compile() for fn, args in calls]
    from concurrent.futures import ThreadPoolExecutor

    # Lowering traces in Python (GIL-bound): done here, one after the other; the threads
    # only compile.
    lowered = [fn.lower(*args) for fn, args in calls]
    with ThreadPoolExecutor(len(lowered), thread_name_prefix="nonholo-compile") as pool:
        return list(pool.map(lambda low: low.compile(), lowered))
