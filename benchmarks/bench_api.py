#!/usr/bin/env python
"""The public API at its defaults against the sweep program, on the same runs: `jax.vmap`
of ``nh.run(robot, scenario, [0, T], settings).summary`` (the summary rule, peaks polished
for their derivatives; a grid of two instants, so no series to speak of) over N distinct
geometries of sweeps/two_wheel_design.toml (the first N runs of its l1 x l2 x R1 grid,
each a geometry of its own), all at once, against that config's compiled chunks that hold
the same runs (`Evaluator.evaluate`), one chunk at a time and two at a time (as `nonholo
sweep` computes them on a CPU), each after its compile, median of ``--repeats``; the energy
of the two compared.

Run: ``python benchmarks/bench_api.py [--n 512] [--repeats 3]``.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time
from pathlib import Path

os.environ.setdefault("EQX_ON_ERROR", "nan")  # as `nonholo sweep` (before equinox loads)
import numpy as np  # noqa: E402

import nonholo  # noqa: E402, F401

REPO = Path(__file__).resolve().parents[1]
FIELDS = ("peak_slip_ratio", "peak_torque", "rms_motor_torque", "energy", "tip_margin")
SWEEP_NAMES = {"peak_slip_ratio": "peak_slip_ratio", "energy": "energy"}


def _median_time(fn, repeats):
    fn()  # first execution (allocation) apart
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times), times


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=512)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()

    import equinox as eqx
    import jax
    import jax.numpy as jnp

    import nonholo as nh
    from nonholo._files.sweep_file import load_sweep
    from nonholo._runners.compute import Evaluator

    plan = load_sweep(REPO / "sweeps" / "two_wheel_design.toml")
    ev = Evaluator(plan)
    runs = np.arange(min(args.n, plan.num_runs))
    # the chunks that hold those runs (the sweep's work for them: whole chunks)
    per_chunk = len(ev.chunk_runs(0))
    chunks = sorted({int(r) // per_chunk for r in runs})

    start = time.perf_counter()
    ev.compile()
    sweep_compile = time.perf_counter() - start

    from nonholo._runners.executors import evaluate_chunks

    def sweep_all(threads):
        return list(evaluate_chunks(ev, chunks, threads=threads))

    sweep_t, sweep_times = _median_time(lambda: sweep_all(1), args.repeats)
    sweep2_t, sweep2_times = _median_time(lambda: sweep_all(2), args.repeats)
    sweep_runs = len(chunks) * per_chunk

    # the same runs through the public API
    shape = [len(a.values) for a in plan.axes]
    idx = np.unravel_index(runs, shape)
    values = {a.param: jnp.asarray(a.values[i]) for a, i in zip(plan.axes, idx, strict=True)}
    robot0, scenario0, settings = plan.robot, plan.scenario, plan.settings
    T = float(scenario0.profile.duration)

    def one(p):
        robot, scenario = nh.params.apply(robot0, scenario0, p)
        s = nh.run(robot, scenario, jnp.array([0.0, T]), settings).summary
        return {f: getattr(s, f) for f in FIELDS}

    batched = eqx.filter_jit(jax.vmap(one))
    start = time.perf_counter()
    out = jax.block_until_ready(batched(values))
    api_compile = time.perf_counter() - start
    api_t, api_times = _median_time(lambda: jax.block_until_ready(batched(values)),
                                    args.repeats)  # fmt: skip

    # the same numbers? (the sweep skips the peaks' polish: ~1e-10)
    res = {}
    for i in chunks:
        r = ev.evaluate(i)
        for k, v in r.items():
            res.setdefault(k, []).append(np.asarray(v).reshape(per_chunk, -1))
    res = {k: np.concatenate(v)[:, 0] if v[0].shape[1] == 1 else np.concatenate(v)
           for k, v in res.items()}  # fmt: skip
    where = np.searchsorted(np.concatenate([ev.chunk_runs(i) for i in chunks]), runs)
    energy_dev = np.max(np.abs(res["energy"][where] - np.asarray(out["energy"]))
                        / np.abs(np.asarray(out["energy"])))  # fmt: skip

    cpu = next((ln.split(":", 1)[1].strip() for ln in open("/proc/cpuinfo")
                if ln.startswith("model name")), platform.processor())  # fmt: skip
    budget = settings.steps_for(scenario0.path.num_pieces)
    print("== bench_api: jax.vmap of nh.run (defaults) against the sweep program")
    print(f"machine : {cpu}, {len(os.sched_getaffinity(0))} cores; jax {jax.__version__}")
    print(f"workload: {len(runs)} distinct two-wheeled geometries of two_wheel_design.toml, "
          f"rtol {float(settings.rtol):g}, step budget {budget} (API) / "
          f"{ev.steps_per_solve} (sweep table)")  # fmt: skip
    print(f"sweep   : compile {sweep_compile:.1f} s; {len(chunks)} chunks of {per_chunk} "
          f"({sweep_runs} runs), one at a time {sweep_t:.3f} s: {sweep_runs / sweep_t:,.0f} "
          f"runs/s ({' '.join(f'{x:.3f}' for x in sweep_times)}); two at a time "
          f"{sweep2_t:.3f} s: {sweep_runs / sweep2_t:,.0f} runs/s")  # fmt: skip
    print(
        f"api     : compile {api_compile:.1f} s; {len(runs)} runs in {api_t:.3f} s: "
        f"{len(runs) / api_t:,.0f} runs/s ({' '.join(f'{x:.3f}' for x in api_times)})"
    )
    api_rate = len(runs) / api_t
    print(f"ratio   : the API at {api_rate / (sweep_runs / sweep_t):.2f} of the sweep's rate "
          f"one chunk at a time, {api_rate / (sweep_runs / sweep2_t):.2f} of two at a time; "
          f"energy agrees to {energy_dev:.1e} relative")  # fmt: skip


if __name__ == "__main__":
    main()
