"""Slip-safe speed envelopes (`nonholo.envelope`): the bracketed Newton search against a
plain bisection on the same model, the implicit derivatives against central finite
differences, the statuses, the tip-over cause, and the command line's config checks."""

import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import nonholo as nh
from nonholo.envelope import (
    FOUND,
    NO_SLIP,
    SLIPS_AT_LOWER,
    limit_margin,
    speed_envelope,
)
from nonholo.evaluate import run_scaled, speed_family
from nonholo.geometry import SolverSettings, solve_path_geometry
from nonholo.sweep.params import apply

ROOT = Path(__file__).resolve().parents[1]
SETTINGS = SolverSettings(1e-10, 1e-10)
N = 201  # 0.2 s steps over the paper's 40 s at scale 1


def _robot(kind):
    return nh.robocar_c80() if kind == "three_wheel" else nh.pioneer_2dx()


def _case(kind, values):
    robot, sc = apply(_robot(kind), nh.paper_scenario(), values)
    return robot, sc, jnp.linspace(0.0, sc.profile.duration, N)


def _envelope(kind, values, lower=0.05, upper=5.0, rtol=1e-12):
    robot, sc, t = _case(kind, values)
    return speed_envelope(robot, sc, SETTINGS, t, lower, upper, rtol)


def _bisection(kind, values, lo, hi, steps=60):
    """60 halvings of [lo, hi] on the same margin (geometry and family built here)."""
    robot, sc, t = _case(kind, values)
    end = sc.profile.distance(sc.profile.duration) * (1 + 1e-12)
    geometry = solve_path_geometry(robot, sc.path, end, SETTINGS)
    family = speed_family(robot, sc, geometry, t)
    margin = lambda c: limit_margin(run_scaled(robot, sc, geometry, family, c))

    def body(_, b):
        lo, hi = b
        mid = 0.5 * (lo + hi)
        safe = margin(mid) >= 0
        return jnp.where(safe, mid, lo), jnp.where(safe, hi, mid)

    return jax.lax.fori_loop(0, steps, body, (jnp.asarray(lo), jnp.asarray(hi)))[0]


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["three_wheel", "two_wheel"])
def test_search_agrees_with_bisection_over_a_grid(kind):
    radii = jnp.array([1.5, 3.0, 5.0])
    mus = jnp.array([0.1, 0.3, 0.6])
    R, M = jnp.meshgrid(radii, mus, indexing="ij")
    R, M = R.reshape(-1), M.reshape(-1)
    vals = lambda r, m: {"path.segments.1.radius": r, "robot.mu": m}
    env = jax.jit(jax.vmap(lambda r, m: _envelope(kind, vals(r, m))))(R, M)
    assert np.all(np.asarray(env.status) == FOUND), env.status
    # bisection from a bracket that holds the root but is not the search's own
    ref = jax.jit(jax.vmap(lambda r, m, v: _bisection(kind, vals(r, m), 0.05, 2.0 * v)))(
        R, M, env.v_star)
    rel = np.abs(np.asarray(env.v_star) - np.asarray(ref)) / np.asarray(ref)
    print(kind, "v*", np.asarray(env.v_star), "worst rel", rel.max(), "iterations",
          np.asarray(env.iterations))  # fmt: skip
    assert rel.max() < 1e-6


@pytest.mark.slow
@pytest.mark.parametrize("name,rel_step", [("robot.mu", 1e-3), ("robot.m1", 1e-3),
                                           ("path.segments.1.radius", 1e-2),
                                           ("robot.h_z", 1e-2)])  # fmt: skip
def test_derivatives_match_central_differences(name, rel_step):
    # R1 = 1.2 m, mu = 0.3: the binding peak sits in the first arc, so R1 matters
    # (h_z = 0.5 m: load transfer on, the slip limit still binding)
    base = {"path.segments.1.radius": 1.2, "robot.mu": 0.3, "robot.h_z": 0.5}
    robot, sc, _ = _case("three_wheel", base)
    x0 = {"robot.mu": 0.3, "path.segments.1.radius": 1.2, "robot.m1": float(robot.m1),
          "robot.h_z": 0.5}[name]  # fmt: skip
    f = lambda x: _envelope("three_wheel", {**base, name: x}).v_star
    grad = float(jax.jit(jax.grad(f))(x0))
    h = rel_step * x0
    fj = jax.jit(f)
    fd = float((fj(x0 + h) - fj(x0 - h)) / (2 * h))
    rel = abs(grad - fd) / abs(fd)
    print(name, "grad", grad, "fd", fd, "rel", rel)
    assert rel < 1e-4


@pytest.mark.slow
def test_statuses_and_tip_cause():
    slips = _envelope("three_wheel", {"robot.mu": 0.05}, lower=3.0, upper=5.0)
    assert int(slips.status) == SLIPS_AT_LOWER and np.isnan(float(slips.v_star))
    safe = _envelope("three_wheel", {"robot.mu": 0.5}, lower=0.05, upper=0.2)
    assert int(safe.status) == NO_SLIP and float(safe.v_star) == pytest.approx(0.2)
    # a tall C80 (centre of gravity 1.5 m up) on a grippy floor lifts its inner wheel first
    tall = _envelope("three_wheel", {"robot.mu": 0.6, "robot.h_z": 1.5})
    assert int(tall.status) == FOUND and int(tall.binding_cause) == 1
    assert 1.8 < float(tall.v_star) < 2.0  # tip margin 0.03 at 1.8, -0.2 at 2.0
    assert abs(float(tall.run.summary.tip_margin)) < 1e-6


def _cli(*args, cwd):
    return subprocess.run([sys.executable, "-m", "nonholo.cli", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=300)  # fmt: skip


@pytest.mark.parametrize("table,key", [
    ("", "envelope"),
    ('[envelope]\nspeed = "profile.cruise_speed"\n', "envelope.speed"),
    ("[envelope]\nfastest = 1\n", "envelope.fastest"),
    ("[envelope]\nlower = 2.0\nupper = 1.0\n", "envelope.lower"),
    ('[envelope]\nderivatives = ["robot.nope"]\n', "envelope.derivatives"),
])  # fmt: skip
def test_bad_envelope_tables_exit_2_naming_the_key(tmp_path, table, key):
    text = (ROOT / "sweeps" / "envelope.toml").read_text()
    text = text[: text.index("[envelope]")] + table
    (tmp_path / "c.toml").write_text(text)
    r = _cli("envelope", str(tmp_path / "c.toml"), "--out", str(tmp_path / "o"), cwd=tmp_path)
    assert r.returncode == 2, r.stderr
    assert key in r.stderr and "Traceback" not in r.stderr
