#!/usr/bin/env python
"""Timing benchmark: kinematics + inverse dynamics (loads) for a batch of distinct robots and
scenarios, the workload of a slip-safety sweep.

N runs of the three-wheeled robot (or ``--robot two_wheel``) along the paper path with
R1 ~ U[1.5, 4] m, R2 ~ U[2, 5] m, speed factor ~ U[0.5, 1.5] and frame mass m1 ~ U[600, 1400]
kg (three_wheel; body mass ~ U[5, 10] kg for two_wheel), fixed seed, 401 samples on 0 .. 40 s.
Each run returns its peak slip ratio per wheel and its peak drive motor torque. Compile time
(trace + lower + XLA compile, AOT API) is reported apart from the run time (median of
``--repeats`` calls, each ended with block_until_ready), in fixed-size chunks (``--chunk``;
the last chunk padded so that nothing recompiles).

Run: ``python benchmarks/bench_loads.py [--n 4096] [--chunk 512] [--robot three_wheel]
[--max-steps K]`` (``--max-steps 16384``: the budget nonholo's defaults had before they were
sized from the path).
"""

from __future__ import annotations

import argparse
import platform
import statistics
import time

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=4096)
    ap.add_argument("--chunk", type=int, default=512)
    ap.add_argument("--robot", choices=["three_wheel", "two_wheel"], default="three_wheel")
    ap.add_argument("--rtol", type=float, default=1e-8)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--max-steps", type=int, default=None,
                    help="each geometry solve's step budget (default: nonholo's, sized from "
                         "the path)")  # fmt: skip
    args = ap.parse_args()

    import equinox as eqx
    import jax
    import jax.numpy as jnp

    import nonholo as nh
    from nonholo._model.loads import loads

    rng = np.random.default_rng(0)
    n, chunk = args.n, min(args.chunk, args.n)
    R1 = rng.uniform(1.5, 4.0, n)
    R2 = rng.uniform(2.0, 5.0, n)
    fac = rng.uniform(0.5, 1.5, n)
    m1 = rng.uniform(600.0, 1400.0, n) if args.robot == "three_wheel" else rng.uniform(5, 10, n)
    preset = nh.robocar_c80 if args.robot == "three_wheel" else nh.pioneer_2dx
    knots = nh.paper_profile()
    t_k, v_k = jnp.asarray(knots.t), jnp.asarray(knots.v)
    ts = jnp.linspace(0.0, 40.0, 401)
    settings = nh.SolverSettings(rtol=args.rtol, atol=args.rtol, max_steps=args.max_steps)

    def one(r1, r2, f, mass):
        robot = preset(m1=mass)
        sc = nh.Scenario(nh.paper_path(R1=r1, R2=r2), nh.KnotProfile(t_k, v_k * f))
        m = nh.simulate(robot, sc, ts, settings)
        L = loads(robot, m)
        return jnp.max(L.slip_ratio, axis=0), jnp.max(L.drive_motor), m.ok

    batched = eqx.filter_jit(jax.vmap(one))
    pad = (-n) % chunk
    cols = [np.concatenate([c, np.repeat(c[-1:], pad)]) for c in (R1, R2, fac, m1)]
    chunks = [[jnp.asarray(c[i : i + chunk]) for c in cols] for i in range(0, n + pad, chunk)]

    t0 = time.perf_counter()
    lowered = batched.lower(*chunks[0])
    t1 = time.perf_counter()
    compiled = lowered.compile()
    t2 = time.perf_counter()

    def run_all():
        outs = [compiled(*c) for c in chunks]
        jax.block_until_ready(outs)
        return outs

    run_all()  # first execution
    times = []
    for _ in range(args.repeats):
        s = time.perf_counter()
        outs = run_all()
        times.append(time.perf_counter() - s)
    slip = np.concatenate([np.asarray(o[0]) for o in outs])[:n]
    ok = np.concatenate([np.asarray(o[2]) for o in outs])[:n]
    run = statistics.median(times)

    cpu = next((ln.split(":", 1)[1].strip() for ln in open("/proc/cpuinfo")
                if ln.startswith("model name")), platform.processor())  # fmt: skip
    print(f"== bench_loads: kinematics + inverse dynamics, paper path, {args.robot}")
    print(f"machine : {cpu}, {jax.device_count()} device(s) {jax.default_backend()}, "
          f"{len(__import__('os').sched_getaffinity(0))} cores; jax {jax.__version__}")  # fmt: skip
    budget = settings.steps_for(nh.paper_path().num_pieces)
    print(
        f"workload: N={n}, chunks of {chunk}, 401 samples, rtol=atol={args.rtol:g}, "
        f"step budget {budget}" + (" (the default)" if args.max_steps is None else "")
    )
    print(f"compile : trace+lower {t1 - t0:.2f} s, XLA {t2 - t1:.2f} s")
    print(f"run     : {run:.3f} s for N (median of {args.repeats}: "
          f"{' '.join(f'{x:.3f}' for x in times)})")  # fmt: skip
    print(f"rate    : {n / run:.1f} runs/s ({1e3 * run / n:.3f} ms per run)")
    print(f"check   : all ok {bool(ok.all())}; peak slip ratio over the batch "
          f"{np.array2string(slip.max(axis=0), precision=3)} (per wheel)")  # fmt: skip


if __name__ == "__main__":
    main()
