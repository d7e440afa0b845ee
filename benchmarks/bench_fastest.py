#!/usr/bin/env python
"""Fastest slip-safe profiles in a batch: `nonholo.fastest.fastest_solution` under one
`jax.vmap` over B (R1, mu, m1) combinations of the three-wheeled robot on the paper path
(``--n`` grid knots each, the joins added), in chunks of ``--chunk`` after its compile,
against the host driver `nonholo.fastest.fastest_profile` called once per combination
(its program compiled once, then a cache hit per call), on the same combinations; the
travel times of the two compared. Median of ``--repeats``.

With ``--breakdown``, also where the batch's time goes, each part compiled on its own for
the first chunk: the problem (geometry and the affine coefficients at every knot), one
search pass (maximum-velocity curve, backward and forward pass) and the curve alone; the
whole search runs `FastestSolution.passes` such passes.

Run: ``python benchmarks/bench_fastest.py [--b 64] [--chunk 64] [--n 1001] [--calls 8]
[--breakdown]``.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time

os.environ.setdefault("EQX_ON_ERROR", "nan")  # as the nonholo command (before equinox loads)
import numpy as np  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--b", type=int, default=64, help="combinations in the batch")
    ap.add_argument("--chunk", type=int, default=64, help="combinations per compiled call")
    ap.add_argument("--n", type=int, default=1001, help="uniform grid knots per profile")
    ap.add_argument("--calls", type=int, default=8, help="host-driver calls to time")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--breakdown", action="store_true",
                    help="also time the problem, one search pass and the curve alone")
    args = ap.parse_args()

    import equinox as eqx
    import jax
    import jax.numpy as jnp

    import nonholo as nh
    from nonholo.fastest import fastest_profile, fastest_solution

    settings = nh.SolverSettings(rtol=1e-10, atol=1e-10)
    robot = nh.robocar_c80()
    rng = np.random.default_rng(0)
    R1 = rng.uniform(1.5, 3.0, args.b)
    mu = rng.uniform(0.2, 0.6, args.b)
    m1 = rng.uniform(0.8, 1.2, args.b) * float(robot.m1)
    base = nh.paper_scenario()
    tables = jax.tree.map(lambda *x: jnp.stack(x),
                          *[nh.paper_scenario(R1=r).path.table(8) for r in R1])  # fmt: skip

    def one(table, mu, m1):
        r = eqx.tree_at(lambda r: (r.mu, r.m1), robot, (mu, m1))
        sol = fastest_solution(r, nh.Scenario(table, base.profile), settings, args.n)
        return sol.travel_time, sol.status, sol.passes

    batched = jax.jit(jax.vmap(one))
    c = args.chunk
    chunks = [(jax.tree.map(lambda x, i=i: x[i : i + c], tables), jnp.asarray(mu[i : i + c]),
               jnp.asarray(m1[i : i + c])) for i in range(0, args.b, c)]  # fmt: skip
    start = time.perf_counter()
    batched.lower(*chunks[0]).compile()
    compile_s = time.perf_counter() - start
    jax.block_until_ready(batched(*chunks[0]))

    def run_all():
        return [jax.block_until_ready(batched(*ch)) for ch in chunks]

    times = []
    for _ in range(args.repeats):
        start = time.perf_counter()
        out = run_all()
        times.append(time.perf_counter() - start)
    T = np.concatenate([np.asarray(o[0]) for o in out])
    status = np.concatenate([np.asarray(o[1]) for o in out])
    batch_s = statistics.median(times)

    # the host driver, one combination per call
    k = min(args.calls, args.b)
    rob = lambda i: eqx.tree_at(lambda r: (r.mu, r.m1), robot,  # noqa: E731
                                (jnp.asarray(mu[i]), jnp.asarray(m1[i])))  # fmt: skip
    start = time.perf_counter()
    try:
        fastest_profile(rob(0), nh.paper_scenario(R1=R1[0]), settings, n=args.n)
    except ValueError:
        pass  # compiled all the same
    first_s = time.perf_counter() - start
    start = time.perf_counter()
    T_host = []
    for i in range(k):
        try:
            fp = fastest_profile(rob(i), nh.paper_scenario(R1=R1[i]), settings, n=args.n)
            T_host.append(float(fp.travel_time))
        except ValueError:  # no profile: the batch's status says so too (NaN time)
            T_host.append(np.nan)
    host_s = (time.perf_counter() - start) / k
    T_host = np.asarray(T_host)
    same = bool(np.array_equal(np.isnan(T[:k]), np.isnan(T_host)))
    found = ~np.isnan(T_host)
    diff = np.max(np.abs(T[:k][found] - T_host[found]) / T_host[found]) if found.any() else 0.0

    print(f"machine: {platform.machine()}, {os.cpu_count()} CPUs; jax {jax.__version__}")
    print(
        f"{args.b} profiles (R1 x mu x m1, paper path, {args.n} knots + joins), chunks of "
        f"{c}: compile {compile_s:.1f} s; compute {batch_s:.2f} s = "
        f"{1e3 * batch_s / args.b:.2f} ms per profile ({int(np.sum(status == 0))} found; "
        f"statuses {dict(zip(*np.unique(status, return_counts=True), strict=True))})"
    )
    print(
        f"host driver: first call {first_s:.1f} s (compile), then {1e3 * host_s:.1f} ms per "
        f"call; travel times agree to {diff:.1e} relative; the same runs "
        f"without a profile: {same}"
    )
    if args.breakdown:
        passes = np.concatenate([np.asarray(o[2]) for o in out])
        parts = breakdown(robot, base, settings, args.n, chunks[0], args.repeats)
        per = {k: 1e3 * v / len(chunks[0][1]) for k, v in parts.items()}
        print(f"breakdown (ms per profile, first chunk): problem {per['problem']:.2f}, one "
              f"search pass {per['pass']:.2f} (of it the maximum-velocity curve "
              f"{per['curve']:.2f}); passes per profile {np.mean(passes):.2f} "
              f"(max {int(np.max(passes))})")  # fmt: skip


def breakdown(robot, base, settings, n, chunk, repeats) -> dict[str, float]:
    """Median seconds of the problem, one search pass and the maximum-velocity curve alone
    for one chunk (each its own compiled program, compile excluded)."""
    import equinox as eqx
    import jax

    import nonholo as nh
    from nonholo._analyses import fastest as F

    def problem(table, mu, m1):
        r = eqx.tree_at(lambda r: (r.mu, r.m1), robot, (mu, m1))
        return F._problem(r, nh.Scenario(table, base.profile), settings, n, 1e-3, None, 5.0,
                          None)  # fmt: skip

    def search(pb):
        return F._search(pb.coef, F._vertices(pb.low, pb.verts), pb.mu, pb.limits, pb.sigma,
                         pb.u_cap, limited=False)  # fmt: skip

    def timed(fn, *a):
        compiled = jax.jit(jax.vmap(fn)).lower(*a).compile()
        out = jax.block_until_ready(compiled(*a))
        times = []
        for _ in range(repeats):
            start = time.perf_counter()
            jax.block_until_ready(compiled(*a))
            times.append(time.perf_counter() - start)
        return out, statistics.median(times)

    pb, problem_s = timed(problem, *chunk)
    _, pass_s = timed(lambda p: search(p)[0], pb)  # the speeds: every part of the pass
    _, curve_s = timed(lambda p: search(p)[2], pb)  # u_max alone (the rest is not computed)
    return {"problem": problem_s, "pass": pass_s, "curve": curve_s}


if __name__ == "__main__":
    main()
