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
    diffs = {}
    for name in solo.__dataclass_fields__:
        a, b = getattr(solo, name), getattr(fast, name)
        if not (eqx.is_array(a) and jnp.issubdtype(a.dtype, jnp.floating)):
            continue
        if name in ("stop_s_E", "peak_slip_time", "peak_slip_s_E"):  # NaN; the slip's: below
            continue
        a, b = np.asarray(a), np.asarray(b)
        if name == "regularised_fraction":  # a count: one sample may sit on the band's edge
            assert np.all(np.abs(a - b) <= 1.0 / n + 1e-12), name
            continue
        diffs[name] = float(np.max(np.abs(a - b) / np.maximum(np.abs(a), 1e-300)))
    print(f"{kind}: " + ", ".join(f"{k} {v:.1e}" for k, v in diffs.items()))
    # Values: rounding (t / c against c t; measured <= 1.6e-15, three_wheel). The integrals:
    # the summary rule's accuracy, not rounding, since the scaled run integrates over the
    # family's points mapped to its time (chosen for scale 1: where the smoothed signs' layers
    # lie, for one) and
    # the solo run over its own (measured 4.3e-10, the C80's RMS steering motor torque).
    # Locations of a minimum or of a peak other than the slip's (below): where the extremum
    # is nearly flat they follow the values' last bits (measured 4.8e-8, the Pioneer's
    # min_load_time; 2.5e-11 the C80's peak_torque_time).
    integrals = ("energy", "rms_motor_torque", "rms_drive_motor_torque")
    locations = ("peak_torque_time", "min_load_time")
    tol = {k: 1e-8 if k in integrals else 1e-6 if k in locations else 1e-12 for k in diffs}
    bad = {k: f"{v:.2e} > {tol[k]:g}" for k, v in diffs.items() if not v <= tol[k]}
    assert not bad, f"{kind}: relative differences {bad}"
    assert np.array_equal(
        np.asarray(solo.peak_slip_component), np.asarray(fast.peak_slip_component)
    )

    # The peak slip's location: at a nearly flat maximum (the C80's wheel 4 at scale 1.7) it
    # follows the last bits of the values, at two maxima equal to rounding it may be either
    # one (the Pioneer's: 3e-3 relative apart, measured). What both evaluations must agree on
    # is that it is a maximiser: evaluated again at each one's instant (a grid point there;
    # on an event, both of its sides), each contact's slip ratio reaches the peak, and E's
    # path parameter there is the peak's s_E.
    @jax.jit
    def at(scales, factors, when):
        def one(c, f, tt):
            sc = eqx.tree_at(lambda x: x.profile, scenario,
                             TimeScaledProfile(scenario.profile, c))  # fmt: skip
            geometry = solve_path_geometry(
                robot, scenario.path,
                scenario.profile.distance(scenario.profile.duration) * (1 + 1e-12),
                SolverSettings(1e-8, 1e-8))  # fmt: skip
            r = run_on_geometry(variant(c, f), sc, geometry, tt)
            return r.samples.t, r.loads.slip_ratio, r.motion.s_E

        return jax.vmap(one)(scales, factors, when)

    nw = solo.peak_slip_ratio.shape[-1]
    # Grid of each run: both runs' instants of every contact's peak (sorted: a grid ascends).
    when = jnp.sort(jnp.concatenate([solo.peak_slip_time, fast.peak_slip_time], axis=1), axis=1)
    t_at, ratio, s_E = (np.asarray(x) for x in at(scales, factors, when))
    worst = [0.0, 0.0]
    for src, summary in (("solo", solo), ("scaled", fast)):
        for i in range(len(scales)):
            for w in range(nw):
                there = np.abs(t_at[i] - float(summary.peak_slip_time[i, w])) <= 1e-9
                peak = float(solo.peak_slip_ratio[i, w])
                got = float(np.max(ratio[i, there, w]))
                where = f"{src}, scale {float(scales[i])}, contact {w}"
                err = float(np.max(np.abs(s_E[i, there] - float(summary.peak_slip_s_E[i, w]))))
                worst = [max(worst[0], abs(got - peak) / peak), max(worst[1], err)]
                assert abs(got - peak) <= 1e-13 * peak, (  # measured 1.6e-15
                    f"{where}: slip ratio {got!r} at its peak instant, peak {peak!r}"
                )
                assert err <= 1e-10, f"{where}: s_E {err:.2e} m from E's there"  # 6.6e-12
    print(f"{kind}: slip ratio at the peak instants {worst[0]:.1e} relative, s_E {worst[1]:.1e} m")
