#!/usr/bin/env python
"""Timing benchmark of a (R1, mu) slip-safe envelope of the three-wheeled robot on the paper
path (time-scaled paper profile, scale c in [0.05, 5]).

- closed form (`nonholo.envelope.closed_form_envelope`): per radius one geometry solve (the
  only ODE solves), its `SpeedFamily` and `AffineLoads`; then, per friction coefficient, the
  first root of each sample's quadratic in c^2 (mu only moves the limit). One compiled
  program over the whole grid; median of ``--repeats`` calls after the compile.
- search (``--search K``): the bracketed Newton search (`envelope_on_family`, refined peaks)
  on a K x K sub-grid, for the cost per point and the largest difference from the closed
  form there.

Run: ``python benchmarks/bench_envelope.py [--n 50] [--samples 201] [--search 5]``.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

import nonholo as nh
from nonholo._analyses.envelope import FOUND, affine_loads, closed_form_envelope, envelope_on_family
from nonholo._evaluation.runs import speed_family
from nonholo._model.geometry import SolverSettings, solve_path_geometry
from nonholo._model.params import apply

LOWER, UPPER = 0.05, 5.0


def _family(radius, t, settings):
    robot, sc = apply(nh.robocar_c80(), nh.paper_scenario(), {"path.segments.1.radius": radius})
    end = sc.profile.distance(sc.profile.duration) * (1 + 1e-12)
    geometry = solve_path_geometry(robot, sc.path, end, settings)
    return robot, sc, geometry, speed_family(robot, sc, geometry, t)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=50, help="grid points per axis (default 50)")
    ap.add_argument("--samples", type=int, default=201, help="time grid at scale 1")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--search", type=int, default=0, help="also the search on a K x K grid")
    args = ap.parse_args()

    settings = SolverSettings(1e-10, 1e-10)
    radii = jnp.linspace(1.2, 6.0, args.n)
    mus = jnp.linspace(0.1, 0.6, args.n)
    t = jnp.linspace(0.0, nh.paper_scenario().profile.duration, args.samples)

    @jax.jit
    def closed(radii, mus):
        def per_radius(radius):
            robot, sc, geometry, family = _family(radius, t, settings)
            affine = affine_loads(robot, family)
            cf = jax.vmap(lambda mu: closed_form_envelope(affine, mu, LOWER, UPPER))(mus)
            return cf, geometry.num_steps, affine.residual

        return jax.vmap(per_radius)(radii)

    start = time.perf_counter()
    jax.block_until_ready(closed(radii, mus))
    compile_s = time.perf_counter() - start
    times = []
    for _ in range(args.repeats):
        start = time.perf_counter()
        cf, steps, residual = jax.block_until_ready(closed(radii, mus))
        times.append(time.perf_counter() - start)
    status = np.asarray(cf.status)
    print(
        f"machine: {platform.machine()} {platform.processor() or ''} "
        f"{os.cpu_count()} cpus, jax {jax.__version__} {jax.default_backend()}"
    )
    print(
        f"grid {args.n} x {args.n} (R1 in [1.2, 6] m, mu in [0.1, 0.6]), "
        f"{args.samples} grid samples at scale 1"
    )
    print(
        f"closed form: compile {compile_s:.1f} s, compute {statistics.median(times):.3f} s "
        f"(median of {args.repeats}), ODE solves {args.n} (one geometry per radius, "
        f"{int(np.sum(np.asarray(steps)))} solver steps in all), "
        f"affinity residual {float(np.max(np.asarray(residual))):.1e}"
    )
    print(f"  statuses: found {np.sum(status == FOUND)}, others {np.sum(status != FOUND)}")

    if args.search:
        k = args.search
        idx = np.linspace(0, args.n - 1, k).round().astype(int)

        @jax.jit
        def search(radii, mus):
            def per_radius(radius):
                robot, sc, geometry, family = _family(radius, t, settings)

                def per_mu(mu):
                    r = eqx.tree_at(lambda x: x.mu, robot, mu)
                    return envelope_on_family(r, sc, geometry, family, LOWER, UPPER, 1e-8).v_star

                return jax.vmap(per_mu)(mus)

            return jax.vmap(per_radius)(radii)

        sub_r, sub_m = radii[idx], mus[idx]
        start = time.perf_counter()
        jax.block_until_ready(search(sub_r, sub_m))
        compile_s = time.perf_counter() - start
        start = time.perf_counter()
        vs = np.asarray(jax.block_until_ready(search(sub_r, sub_m)))
        compute = time.perf_counter() - start
        ref = np.asarray(cf.v_star)[np.ix_(idx, idx)]
        ok = np.isfinite(vs) & np.isfinite(ref)
        diff = np.max(np.abs(vs[ok] - ref[ok]) / ref[ok]) if np.any(ok) else float("nan")
        print(
            f"search (refined peaks, rtol 1e-8) on {k} x {k}: compile {compile_s:.1f} s, "
            f"compute {compute:.3f} s = {1e3 * compute / k**2:.1f} ms per point; "
            f"largest relative difference from the closed form {diff:.1e}"
        )


if __name__ == "__main__":
    main()
