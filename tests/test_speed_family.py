"""The factored evaluation along the time-scaled family (`nonholo.run_scaled`): a
variant at speed scale c with other dynamic parameters, evaluated from the scale-1 motion
and the inverted reaction matrices, equals the same run evaluated from scratch
(`run_on_geometry` on the scaled profile, its own linear solves) for both robots."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import nonholo as nh
from nonholo._evaluation.runs import run_on_geometry, run_scaled, speed_family
from nonholo._model.geometry import SolverSettings, solve_path_geometry
from nonholo._model.params import apply
from nonholo._model.profiles import TimeScaledProfile

# Dynamic parameters changed in the variants (kinematic ones must stay those of the family).
DYNAMIC = {"three_wheel": ("robot.m1", "robot.M_o"), "two_wheel": ("robot.m1", "robot.i_N")}


def _robot(kind):
    # With load transfer (h_z > 0): the normal loads of a scaled run are formed from scale 1's.
    return nh.robocar_c80(h_z=0.4) if kind == "three_wheel" else nh.pioneer_2dx(h_z=0.15)


@pytest.mark.heavy  # ~90 s; the sweep tests check the same path on every default run
@pytest.mark.parametrize("kind", ["three_wheel", "two_wheel"])
def test_scaled_runs_equal_runs_from_scratch(kind):
    robot, scenario = _robot(kind), nh.paper_scenario()
    n = 101  # 0.4 s steps over the paper's 40 s
    t = jnp.linspace(0.0, scenario.profile.duration, n)
    scales = jnp.array([0.5, 1.0, 1.7])
    p1, p2 = DYNAMIC[kind]
    factors = jnp.array([1.0, 1.3, 0.8])

    def variant(c, f):
        r, _ = apply(robot, scenario, {p1: getattr(robot, p1[6:]) * f,
                                       p2: getattr(robot, p2[6:]) * (2.0 - f)})  # fmt: skip
        return r

    @jax.jit
    def both(scales, factors):
        sigma_end = scenario.profile.distance(scenario.profile.duration) * (1 + 1e-12)
        geometry = solve_path_geometry(robot, scenario.path, sigma_end, SolverSettings(1e-8, 1e-8))
        family = speed_family(robot, scenario, geometry, t)

        def one(c, f):
            r = variant(c, f)
            sc = eqx.tree_at(lambda x: x.profile, scenario,
                             TimeScaledProfile(scenario.profile, c))  # fmt: skip
            solo = run_on_geometry(r, sc, geometry, jnp.linspace(0.0, sc.profile.duration, n))
            return solo.summary, run_scaled(r, scenario, geometry, family, c).summary

        return jax.vmap(one)(scales, factors)

    solo, fast = both(scales, factors)
    assert np.all(np.asarray(solo.status) == 0) and np.all(np.asarray(fast.status) == 0)
    worst = 0.0
    for name in solo.__dataclass_fields__:
        a, b = getattr(solo, name), getattr(fast, name)
        if not (eqx.is_array(a) and jnp.issubdtype(a.dtype, jnp.floating)):
            continue
        if name in ("stop_s_E",):  # NaN for a feasible run
            continue
        a, b = np.asarray(a), np.asarray(b)
        if name == "regularised_fraction":  # a count: one sample may sit on the band's edge
            assert np.all(np.abs(a - b) <= 1.0 / n + 1e-12), name
            continue
        rel = np.max(np.abs(a - b) / np.maximum(np.abs(a), 1e-300))
        # measured: 2e-15 (three_wheel, rsf config), rounding of t / c against c t. A peak's
        # location (time, s_E) is looser: where the maximum is nearly flat (wheel 4 at scale
        # 1.7: the times differ by 9e-8 s, 6-7e-9 relative, s_E by 1.1e-8 relative, while the
        # peak values agree to 1e-12) it follows the values' rounding, which the XLA LU
        # (`nonholo._model.linalg`) does differently from LAPACK (2e-15 before it).
        if name.startswith("peak_") and name.endswith(("_time", "_s_E")):
            assert rel < 2e-7, f"{name}: relative difference {rel:.3e}"
            continue
        worst = max(worst, rel)
        assert rel < 1e-12, f"{name}: relative difference {rel:.3e}"
    assert np.array_equal(
        np.asarray(solo.peak_slip_component), np.asarray(fast.peak_slip_component)
    )
    print(f"{kind}: worst relative difference {worst:.2e}")
