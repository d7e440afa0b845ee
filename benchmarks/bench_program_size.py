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
        [--by-function N]

``--by-function N``: instead of compiling, the N nonholo functions whose calls hold the most
StableHLO operations of each lowered program (inclusive: an operation counts for every
nonholo function on its call stack, from the locations JAX records), and for each of the
largest the call sites they are reached from: where a program repeats work.
"""

from __future__ import annotations

import argparse
import ast
import collections
import functools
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


def _function_of(path: str, line: int) -> str:
    """``file:Qualified.name`` of the innermost function or class of ``path`` holding ``line``."""
    best = None
    for first, last, name in _functions(path):
        if first <= line <= last and (best is None or first >= best[0]):
            best = (first, name)
    return f"{os.path.basename(path)}:{best[1] if best else '?'}"


@functools.lru_cache(None)
def _functions(path: str) -> tuple:
    try:
        tree = ast.parse(open(path).read())
    except (OSError, SyntaxError):
        return ()
    found = []

    def walk(node, prefix):
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.FunctionDef, ast.ClassDef)):
                name = prefix + child.name
                found.append((child.lineno, child.end_lineno, name))
                walk(child, name + ".")
            else:
                walk(child, prefix)

    walk(tree, "")
    return tuple(found)


def by_function(fn, args, top: int) -> None:
    """Print the ``top`` nonholo functions by the StableHLO operations under their calls, and
    the call sites of the five largest (see the module docstring)."""
    import jax

    text = jax.jit(fn).trace(*args).lower().as_text(debug_info=True)
    locs = dict(re.findall(r"^#(loc\d*) = loc\((.*)\)$", text, re.M))

    @functools.lru_cache(None)
    def stack(loc: str) -> tuple:  # (file, line) frames, outermost first
        return _parse(locs.get(loc, ""))

    @functools.lru_cache(None)
    def _parse(s: str) -> tuple:
        s = s.strip()
        if m := re.match(r'^"([^"]+\.py)":(\d+)', s):
            return ((m.group(1), int(m.group(2))),)
        if m := re.match(r"^callsite\(#(loc\d*) at #(loc\d*)\)$", s):
            return stack(m.group(2)) + stack(m.group(1))
        if m := re.match(r'^"[^"]*"\((.*)\)$', s):
            return _parse(m.group(1))
        if m := re.match(r"^#(loc\d*)$", s):
            return stack(m.group(1))
        if m := re.match(r"^fused\[(.*)\]$", s):
            return next((r for p in m.group(1).split(",") if (r := _parse(p))), ())
        return ()

    inclusive, callers, total = collections.Counter(), collections.defaultdict(
        collections.Counter), 0  # fmt: skip
    for line in text.splitlines():
        if line.startswith("#") or not re.search(r"\bstablehlo\.", line):
            continue
        total += 1
        m = re.search(r"loc\(#(loc\d*)\)\s*$", line)
        frames = [(p, n) for p, n in (stack(m.group(1)) if m else ()) if "/nonholo/" in p]
        seen = []
        for k, (p, n) in enumerate(frames):
            name = _function_of(p, n)
            if name in seen:
                continue
            seen.append(name)
            if k:
                callers[name][f"{_function_of(*frames[k - 1])} line {frames[k - 1][1]}"] += 1
        inclusive.update(seen)
    print(f"  {total} StableHLO operations; by nonholo function (inclusive):")
    for name, count in inclusive.most_common(top):
        print(f"  {count:7d}  {name}")
    for name, _ in inclusive.most_common(top)[:5]:
        if callers[name]:
            sites = ", ".join(f"{site} ({c})" for site, c in callers[name].most_common(4))
            print(f"  {name} from: {sites}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--verbs", default="sweep,simulate")
    ap.add_argument("--config", default="sweeps/radius_speed_friction.toml",
                    help="the sweep config of the sweep program")  # fmt: skip
    ap.add_argument("--by-function", type=int, default=0, metavar="N",
                    help="the N functions holding the most operations")  # fmt: skip
    args = ap.parse_args()
    import jax

    jax.config.update("jax_compilation_cache_dir", None)  # every compile a real one
    print(f"machine: {platform.machine()}, {os.cpu_count()} CPUs; jax {jax.__version__}")
    for verb in args.verbs.split(","):
        fn, inputs = _sweep_program(args.config) if verb == "sweep" else PROGRAMS[verb]()
        if args.by_function:
            print(verb)
            by_function(fn, inputs, args.by_function)
            continue
        m = measure(fn, inputs)
        print(f"{verb:9s} trace {m['trace']:5.1f} s  lower {m['lower']:5.1f} s  compile "
              f"{m['compile']:5.1f} s  StableHLO ops {m['stablehlo_ops']:7d}  HLO instructions "
              f"{m['hlo_instructions']:7d}")  # fmt: skip


if __name__ == "__main__":
    main()
