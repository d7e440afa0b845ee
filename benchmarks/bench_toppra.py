#!/usr/bin/env python
"""The fastest slip-safe profile against TOPP-RA on the same grid and the same loads.

nonholo's search (`nonholo.fastest.fastest_solution`, compiled once, then timed per call)
against TOPP-RA (Pham and Pham 2018, the `toppra` package: one LP per grid point in each of
a backward and a forward pass) on the three-wheeled robot and the paper path, with the same
affine coefficients at the same knots: each wheel's friction force and normal load affine in
(u = v^2, a) as `fastest_solution` extracts them (`_problem`), the resistances saturated, and
the cone |F| <= mu (1 - margin) N replaced by the inscribed regular polygon of ``--sides``
sides (TOPP-RA takes linear constraints only), plus every wheel's load >= 0 and v <= 5 m/s.

What differs besides the polygon: TOPP-RA's constraints are collocated (the acceleration of
interval i tested at knot i only, both sides of a join stacked), where nonholo tests each
interval's acceleration at both of its ends, and nonholo also keeps the low-speed vertices
(resistances on and off near rest), which TOPP-RA does not model: so nonholo's T* is the
more conservative. The travel times are reported side by side with their difference, and
both profiles are played by the simulator (`nonholo.run`, 2001 samples plus every knot) for
their largest slip ratio: TOPP-RA's brakes into rest on resistances that fade with the speed
(smooth signs), so its last instant slips.

Run: ``pip install toppra`` then ``python benchmarks/bench_toppra.py [--n 1001] [--sides 64]``.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time

os.environ.setdefault("EQX_ON_ERROR", "nan")
import numpy as np  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=1001, help="uniform grid knots (joins added)")
    ap.add_argument("--sides", type=int, default=64, help="sides of the friction polygon")
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    try:
        import toppra
        import toppra.algorithm as algo
        import toppra.constraint as constraint
    except ImportError:
        print("toppra is not installed (pip install toppra): nothing to compare")
        return
    import equinox as eqx
    import jax
    import jax.numpy as jnp

    import nonholo as nh
    from nonholo._analyses.fastest import _fastest_solution, _problem

    toppra.setup_logging("WARNING")
    robot, sc = nh.robocar_c80(), nh.paper_scenario()
    table = nh.Scenario(sc.path.table(8), sc.profile)
    settings = nh.SolverSettings(1e-10, 1e-10)
    margin = 1e-3
    call = (robot, table, settings, args.n, jnp.asarray(margin), None, jnp.asarray(5.0), None)
    print(f"machine: {platform.machine()}, {os.cpu_count()} CPUs; jax {jax.__version__}; "
          f"toppra {getattr(toppra, '__version__', '0.6')}")  # fmt: skip

    t0 = time.perf_counter()
    sol = _fastest_solution(*call)
    jax.block_until_ready(sol.travel_time)
    compile_s = time.perf_counter() - t0
    ours = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(_fastest_solution(*call).travel_time)
        ours.append(time.perf_counter() - t0)
    T_ours = float(sol.travel_time)

    # the same coefficients, host side
    pb = eqx.filter_jit(_problem)(*call)
    m = int(sol.count)
    sigma = np.asarray(pb.sigma)[:m]
    F = np.asarray(pb.coef.F)[:m] + 0.0  # (m, 2 sides, 3, nc, 2)
    F[:, :, 0] += np.asarray(pb.coef.Pj)[:m].sum(axis=2)  # every resistance saturated
    N = np.asarray(pb.coef.N)[:m]  # (m, 2, 3, nc)
    W = np.asarray(pb.coef.T)[:m]  # (m, 2, 3, nw)
    mu = float(pb.mu) * np.cos(np.pi / args.sides)  # the inscribed polygon
    angles = 2 * np.pi * np.arange(args.sides) / args.sides
    d = np.stack([np.cos(angles), np.sin(angles)], -1)  # (K, 2)
    # rows d_k . F - mu N <= 0 per side, cone and direction; then -N_w <= 0 per wheel
    rows = np.einsum("kj,msicj->msick", d, F) - mu * N[..., None]  # (m, 2, 3, nc, K)
    rows = rows.reshape(m, 2, 3, -1)
    tip = -W  # (m, 2, 3, nw)
    coef = np.concatenate([rows, tip], axis=-1).transpose(0, 2, 1, 3).reshape(m, 3, -1)

    class Cones(constraint.LinearConstraint):
        def __init__(self):
            super().__init__()
            self.identical = True  # F v <= g with one F and g for every knot

        def compute_constraint_params(self, path, gridpoints, *a, **k):
            # TOPP-RA's canonical form a_i u + b_i x + c_i names the path acceleration u
            # and the squared speed x: here per acceleration, per v^2, constant
            const, per_v2, per_a = (np.ascontiguousarray(coef[:, j]) for j in range(3))
            rows = const.shape[1]
            xbound = np.ascontiguousarray(np.stack([np.zeros(m), np.full(m, 25.0)], -1))
            return per_a, per_v2, const, np.eye(rows), np.zeros(rows), None, xbound

    path = toppra.SplineInterpolator(sigma, np.stack([sigma, sigma], -1))
    theirs, T_theirs = [], float("nan")
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        inst = algo.TOPPRA([Cones()], path, gridpoints=sigma)
        sdd, sd, v, K = inst.compute_parameterization(0.0, 0.0, return_data=True)
        theirs.append(time.perf_counter() - t0)
        if sd is not None:
            vs = sd[:-1] + sd[1:]
            T_theirs = float(np.sum(2 * np.diff(sigma) / np.where(vs > 0, vs, np.inf)))
    # both profiles played by the simulator: the largest slip ratio over the run
    from nonholo._evaluation.runs import run
    from nonholo._model.profiles import KnotProfile

    def peak_slip(v):
        vs = v[:-1] + v[1:]
        t = np.concatenate([[0.0], np.cumsum(2 * np.diff(sigma) / np.where(vs > 0, vs, np.inf))])
        played = nh.Scenario(sc.path, KnotProfile(t, v))
        s = eqx.filter_jit(run)(robot, played, jnp.linspace(0.0, t[-1], 2001), settings).summary
        w = int(jnp.argmax(s.peak_slip_ratio))
        where = (f"wheel {robot.wheel_contacts[w]} at t = {float(s.peak_slip_time[w]):.3f} of "
                 f"{t[-1]:.3f} s, s_E = {float(s.peak_slip_s_E[w]):.3f} m")  # fmt: skip
        return float(jnp.max(s.peak_slip_ratio)), where

    slip_ours = peak_slip(np.asarray(sol.v)[:m])
    slip_theirs = peak_slip(np.asarray(sd)) if sd is not None else (float("nan"), "")
    print(f"C80, paper path, {m} knots ({args.n} uniform + joins), mu = 0.2:")
    print(f"  nonholo fastest_solution: {statistics.median(ours) * 1e3:.1f} ms per call "
          f"(compile {compile_s:.1f} s), T* = {T_ours:.6f} s (second-order cones, "
          f"both ends of each interval, low-speed vertices); re-simulated peak slip ratio "
          f"{slip_ours[0]:.5f} ({slip_ours[1]})")  # fmt: skip
    print(f"  TOPP-RA: {statistics.median(theirs) * 1e3:.1f} ms per call, T* = {T_theirs:.6f} s "
          f"({args.sides}-gon cones, collocated); T*(nonholo) / T*(TOPP-RA) - 1 = "
          f"{T_ours / T_theirs - 1:.2e}; re-simulated peak slip ratio {slip_theirs[0]:.5f} "
          f"({slip_theirs[1]})")  # fmt: skip


if __name__ == "__main__":
    main()
