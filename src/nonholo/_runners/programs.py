"""Runs kept on disk: `recorded_run`, the program behind ``nonholo simulate`` and a sweep's
``[outputs] series``. The mechanism (keys, the export into the cache folder, the path table's
row counts) is `nonholo._programs`'s, re-exported here for the runners."""

from __future__ import annotations

from collections.abc import Callable

import equinox as eqx
import jax

from .._programs import (
    PATH_ROWS as PATH_ROWS,
    cached_program as cached_program,
    compile_together as compile_together,
    path_rows as path_rows,
    program_key as program_key,
    source_digest as source_digest,
    structure_key as structure_key,
)

#: Points of the guide path that `recorded_run` returns for the path figure.
GUIDE_POINTS = 800


def recorded_run(robot, scenario, t, settings) -> tuple[dict, str]:
    """`nonholo.run` of ``robot`` on ``scenario`` at the instants ``t`` with ``settings``
    (without the polish of its peaks, which only their derivatives need: the values to about
    1e-10, the instants within 1e-7 of their brackets), as its `run_record` (host arrays)
    with the guide path's points (``guide_path``, (n, 2), m),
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
        out = run_record(run(r, sc, t, st, polish=False))  # nothing is differentiated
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
