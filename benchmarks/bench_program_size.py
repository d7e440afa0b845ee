#!/usr/bin/env python
"""Size and build time of the programs the verbs compile: for each, the seconds to trace,
to lower and to compile (XLA, without the persistent cache), the number of StableHLO
operations of the lowered module, and the number of HLO instructions XLA compiled (after its
optimisations).

- ``sweep``: the chunk function of ``sweeps/radius_speed_friction.toml`` (``--config``:
  another sweep config), for its first chunk;
- ``simulate``: the program of ``nonholo simulate --robot three_wheel --scenario paper`` (the
  paper run at 10 ms, rtol = atol = 1e-10).

    python benchmarks/bench_program_size.py [--verbs sweep,simulate] [--config CONFIG]
"""

from __future__ import annotations

import argparse
import os
import platform
import re
import time

os.environ.setdefault("EQX_ON_ERROR", "nan")  # as the nonholo command (before equinox loads)


def _sweep_program(config="sweeps/radius_speed_friction.toml"):
    from nonholo._files.sweep_file import load_sweep
    from nonholo._runners.compute import Evaluator

    ev = Evaluator(load_sweep(config))
    gv, evv, mu, _, _ = ev._inputs(0)
    return ev._build(), (gv, evv, mu, ev._base_leaves())


def _simulate_program():
    import equinox as eqx
    import jax
    import jax.numpy as jnp

    import nonholo as nh
    from nonholo._evaluation.runs import run, run_record

    robot, scenario = nh.robocar_c80(), nh.paper_scenario()
    settings = nh.SolverSettings(rtol=1e-10, atol=1e-10)
    t = jnp.linspace(0.0, 40.0, 4001)
    arrays, static = eqx.partition((robot, scenario, settings), eqx.is_array)
    leaves, treedef = jax.tree.flatten(arrays)

    def program(leaves, t):  # as `nonholo._runners.programs.recorded_run` builds it
        r, sc, st = eqx.combine(jax.tree.unflatten(treedef, leaves), static)
        return run_record(run(r, sc, t, st, polish=False))

    return program, (leaves, t)


PROGRAMS = {"sweep": _sweep_program, "simulate": _simulate_program}


def measure(fn, args) -> dict:
    import jax

    start = time.perf_counter()
    traced = jax.jit(fn).trace(*args)
    t_trace = time.perf_counter() - start
    lowered = traced.lower()
    t_lower = time.perf_counter() - start - t_trace
    text = lowered.as_text()
    ops = len(re.findall(r"\bstablehlo\.[a-z_]+", text))
    start = time.perf_counter()
    compiled = lowered.compile()
    t_compile = time.perf_counter() - start
    hlo = compiled.as_text()
    instructions = sum(1 for line in hlo.splitlines() if " = " in line and "ENTRY" not in line)
    return dict(trace=t_trace, lower=t_lower, compile=t_compile, stablehlo_ops=ops,
                hlo_instructions=instructions)  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--verbs", default="sweep,simulate")
    ap.add_argument("--config", default="sweeps/radius_speed_friction.toml",
                    help="the sweep config of the sweep program")  # fmt: skip
    args = ap.parse_args()
    import jax

    jax.config.update("jax_compilation_cache_dir", None)  # every compile a real one
    print(f"machine: {platform.machine()}, {os.cpu_count()} CPUs; jax {jax.__version__}")
    for verb in args.verbs.split(","):
        fn, inputs = _sweep_program(args.config) if verb == "sweep" else PROGRAMS[verb]()
        m = measure(fn, inputs)
        print(f"{verb:9s} trace {m['trace']:5.1f} s  lower {m['lower']:5.1f} s  compile "
              f"{m['compile']:5.1f} s  StableHLO ops {m['stablehlo_ops']:7d}  HLO instructions "
              f"{m['hlo_instructions']:7d}")  # fmt: skip


if __name__ == "__main__":
    main()
