#!/usr/bin/env python
"""Where a run's time goes: the stages of a sweep's summary, each timed as a program of its own.

N distinct geometries of the paper path (R1 evenly over 1 .. 4 m, and the sensor distance l1
of the two-wheeled robot over 0.13 .. 0.22 m, or the wheelbase l of the three-wheeled one over
0.45 .. 0.65 m), rtol = atol = 1e-8, the summary over 0 .. 40 s as sweeps compute it
(``polish=False``). Five programs, each one stage longer than the one before:

1. the geometry solve (`solve_path_geometry`);
2. + the summary rule's points (`sampling.summary_points`: events, splits, layer search);
3. + the motion at the points (`motion_at`: the dense solution, kinematics to second order);
4. + the reaction systems at the points (inverse dynamics, one linear solve per point);
5. + the summary (integrals, the peaks' searches, status).

Each program returns a sum of its last stage's outputs (so none is dropped by the compiler);
the difference between consecutive rows is that stage's cost. Timed interleaved (every
program once per round, ``--rounds`` rounds, the median), so that the machine's drift hits
each row alike. Compile times are not reported.

Run: ``python benchmarks/bench_stages.py [--robot two_wheel|three_wheel] [--n 64]``
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robot", choices=("two_wheel", "three_wheel"), default="two_wheel")
    ap.add_argument("--n", type=int, default=64, help="runs per program call (a sweep's chunk)")
    ap.add_argument("--rounds", type=int, default=15)
    args = ap.parse_args()

    import equinox as eqx
    import jax
    import jax.numpy as jnp

    import nonholo as nh
    from nonholo._evaluation import runs, sampling
    from nonholo._model.geometry import SolverSettings, solve_path_geometry
    from nonholo._model.motion import motion_at

    nh.keep_freed_memory()  # as the `nonholo` command does
    settings = SolverSettings(1e-8, 1e-8)
    T = 40.0
    two = args.robot == "two_wheel"
    kin = jnp.linspace(0.13, 0.22, args.n) if two else jnp.linspace(0.45, 0.65, args.n)
    R1 = jnp.linspace(1.0, 4.0, args.n)

    def setup(k, r1):
        robot = nh.pioneer_2dx(l1=k) if two else nh.robocar_c80(l=k)
        scenario = eqx.tree_at(lambda s: s.path.segments[1].radius, nh.paper_scenario(), r1)
        return robot, scenario

    def program(stage: int):
        def one(k, r1):
            robot, sc = setup(k, r1)
            geo = solve_path_geometry(robot, sc.path, sc.profile.distance(T), settings)
            if stage == 1:
                return jnp.sum(geo.joins) + geo.num_steps
            points = sampling.summary_points(robot, sc, geo, 0.0, T)
            s = points.samples
            if stage == 2:
                return jnp.sum(s.t) + jnp.sum(points.weights)
            motion = motion_at(robot, sc, geo, s.t, s.left, s.piece)
            if stage == 3:
                return jnp.sum(motion.q) + jnp.sum(motion.qd) + jnp.sum(motion.qdd)
            at = runs._solve_at(robot, motion)
            if stage == 4:
                return jnp.sum(at[0])
            summary = runs._summarise(robot, sc, geo, 0.0, T, points, motion, at, False).summary
            return (jnp.sum(summary.peak_slip_ratio) + summary.energy
                    + jnp.sum(summary.rms_motor_torque) + summary.tip_margin)  # fmt: skip

        fn = jax.jit(jax.vmap(one))
        jax.block_until_ready(fn(kin, R1))
        return fn

    names = ["geometry solve", "+ summary points", "+ motion at the points",
             "+ reaction systems", "+ summary (peaks, integrals)"]  # fmt: skip
    programs = [program(k) for k in range(1, 6)]
    times = [[] for _ in programs]
    for _ in range(args.rounds):
        for fn, t in zip(programs, times, strict=True):
            start = time.perf_counter()
            jax.block_until_ready(fn(kin, R1))
            t.append(time.perf_counter() - start)
    robot, sc = setup(kin[0], R1[0])
    print(f"== bench_stages: {args.robot}, {args.n} distinct paper-path geometries per call, "
          f"{sampling.num_points(robot, sc)} summary points per run")  # fmt: skip
    cpu = next((ln.split(":", 1)[1].strip() for ln in open("/proc/cpuinfo")
                if ln.startswith("model name")), platform.processor())  # fmt: skip
    print(f"machine: {cpu}, {os.cpu_count()} cores, jax {jax.__version__} "
          f"{jax.default_backend()}")  # fmt: skip
    medians = [statistics.median(t) for t in times]
    total = medians[-1]
    previous = 0.0
    for name, m in zip(names, medians, strict=True):
        print(f"{name:30s} {1e3 * m:7.1f} ms  (stage {1e3 * (m - previous):6.1f} ms, "
              f"{100 * (m - previous) / total:4.1f}%)")  # fmt: skip
        previous = m
    print(f"{args.n / total:,.0f} runs/s in one program on this machine")


if __name__ == "__main__":
    main()
