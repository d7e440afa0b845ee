import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import quad

import nonholo as nh
from conftest import assert_close


def test_paper_profile_values():
    p = nh.paper_profile()
    assert_close(p.speed(2.5), 0.25, rtol=1e-14, name="v(2.5 s)", unit="m/s")
    assert_close(p.acceleration(2.5), 0.1, rtol=1e-14, name="a(2.5 s)", unit="m/s^2")
    assert_close(p.distance(5.0), 1.25, rtol=1e-14, name="sigma(5 s)", unit="m")
    assert_close(p.distance(6.0), 1.75, rtol=1e-14, name="sigma(6 s)", unit="m")
    assert_close(p.distance(40.0), 22.5, rtol=1e-14, name="sigma(40 s)", unit="m")
    assert_close(p.speed(45.0), 0.0, atol=0, name="v after the last knot", unit="m/s")


@pytest.mark.parametrize(
    "profile",
    [
        nh.paper_profile(),
        nh.TrapezoidProfile(cruise_speed=1.2, accel=0.4, decel=0.6, distance=10.0, dwell=1.0),
        nh.TrapezoidProfile(cruise_speed=5.0, accel=0.5, decel=1.0, distance=2.0),  # triangular
    ],
)
def test_distance_is_integral_of_speed_and_speed_of_acceleration(profile):
    T = float(profile.duration)
    for t in np.linspace(0.0, T, 9)[1:]:
        ref = quad(
            lambda u: float(profile.speed(u)),
            0.0,
            t,
            limit=200,
            points=list(np.asarray(profile.jump_times)),
        )[0]
        assert_close(profile.distance(t), ref, atol=1e-10, name=f"sigma({t:.3f} s)", unit="m")
    # a = dv/dt away from knots (forward-mode autodiff of the closed form)
    knots = np.asarray(profile.jump_times)
    ts = [t for t in np.linspace(0.01, T - 0.01, 23) if np.min(np.abs(knots - t)) > 1e-3]
    dv = jax.vmap(jax.grad(profile.speed))(jnp.asarray(ts))
    assert_close(
        jax.vmap(profile.acceleration)(jnp.asarray(ts)),
        dv,
        atol=1e-12,
        name="acceleration",
        unit="m/s^2",
    )


def test_trapezoid_covers_its_distance_and_is_differentiable():
    def total(vc):
        p = nh.TrapezoidProfile(cruise_speed=vc, accel=0.5, decel=0.5, distance=6.0)
        return p.distance(p.duration), p.duration

    d, T = total(1.0)
    assert_close(d, 6.0, rtol=1e-14, name="trapezoid distance", unit="m")
    # T = D / vc + vc / a (accel and decel each cost vc / (2a) of time lost): dT/dvc = -D/vc^2 + 1/a
    assert_close(T, 6.0 + 2.0, rtol=1e-14, name="trapezoid duration", unit="s")
    g = jax.grad(lambda vc: total(vc)[1])(1.0)
    assert_close(g, -6.0 + 2.0, rtol=1e-12, name="dT/dv_cruise", unit="s^2/m")


@pytest.mark.parametrize(
    "make, match",
    [
        (lambda: nh.KnotProfile([0.0, 1.0], [0.0, float("nan")]), r"KnotProfile\.v must be finite"),
        (lambda: nh.KnotProfile([0.0, 1.0], [0.0, -1.0]), r"KnotProfile\.v must lie in"),
        (lambda: nh.KnotProfile([0.0, 2.0, 1.0], [0.0, 1.0, 0.0]), r"strictly increasing"),
        (lambda: nh.KnotProfile([0.0], [0.0]), r"at least 2 knots"),
        (lambda: nh.TrapezoidProfile(1.0, 0.0, 1.0, 1.0), r"TrapezoidProfile\.accel"),
        (lambda: nh.TrapezoidProfile(1.0, 1.0, 1.0, -2.0), r"TrapezoidProfile\.distance"),
    ],
)
def test_bad_profile_input_raises(make, match):
    with pytest.raises(ValueError, match=match):
        make()
