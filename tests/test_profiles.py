import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.flatten_util import ravel_pytree
from scipy.integrate import quad

import nonholo as nh
from conftest import assert_close, one_sided_derivatives
from nonholo._files.scenario_file import ConfigError, scenario_from_dict

# Finite-difference steps, relative to each parameter's magnitude (at least 1). Errors measured
# on x86-64 (jax 0.10.2) as |autodiff - fd| / max(|fd|, 1), second-order stencils:
# - d(v, a, sigma) at knots, one-sided, step 1e-5: worst 5.2e-9 (trapezoid, left of a knot);
# - d t* at knot distances, one-sided, step 2e-6: worst 3.8e-9 (8.4e-9 at 3e-6, truncation;
#   7.1e-9 at 1e-6, rounding; t* bends like 1 / v^3 where v is small);
# - d t* inside the pieces, central, step 1e-6: worst 1.3e-9 (2.8e-8 at 1e-5).
FD_STEP = 1e-5
T_STEP = 2e-6
CENTRAL_STEP = 1e-6
# Tolerance of autodiff against finite differences: 20-80x the worst errors measured.
FD_RTOL = 1e-7


def assert_derivatives(auto, fd, *, name, rtol=FD_RTOL):
    """``|auto - fd| <= rtol max(|fd|, 1)``: relative, with a floor of 1 (in SI units) for
    derivatives that vanish."""
    scale = np.maximum(np.abs(np.asarray(fd)), 1.0)
    assert_close(np.asarray(auto) / scale, np.asarray(fd) / scale, atol=rtol, name=name, unit="-")


TRAPEZOID = nh.TrapezoidProfile(1.2, 0.4, 0.6, 10.0, t_start=0.5, dwell=1.0)
TRIANGULAR = nh.TrapezoidProfile(5.0, 0.5, 1.0, 2.0)  # peak 1.155 m/s < 5: t1 == t2, t3 == t4
LATE = nh.KnotProfile([1.0, 3.0, 6.0], [0.5, 1.0, 0.2])  # starts after t = 0
STOP_AND_GO = nh.KnotProfile([0.0, 2.0, 3.0, 5.0, 6.0], [1.0, 0.0, 0.0, 1.0, 1.0])
PROFILES = {
    "paper": nh.paper_profile(),
    "trapezoid": TRAPEZOID,
    "triangular": TRIANGULAR,
    "late start": LATE,
    "time-scaled": nh.TimeScaledProfile(TRAPEZOID, 0.5),
}


def test_paper_profile_values():
    p = nh.paper_profile()
    assert_close(p.speed(2.5), 0.25, rtol=1e-14, name="v(2.5 s)", unit="m/s")
    assert_close(p.acceleration(2.5), 0.1, rtol=1e-14, name="a(2.5 s)", unit="m/s^2")
    assert_close(p.distance(5.0), 1.25, rtol=1e-14, name="sigma(5 s)", unit="m")
    assert_close(p.distance(6.0), 1.75, rtol=1e-14, name="sigma(6 s)", unit="m")
    assert_close(p.distance(40.0), 22.5, rtol=1e-14, name="sigma(40 s)", unit="m")
    assert_close(p.speed(45.0), 0.0, atol=0, name="v after the last knot", unit="m/s")
    # a on a knot: the slope of the piece that starts there, or with left=True that ends there
    assert float(p.acceleration(5.0)) == 0.0 and float(p.acceleration(5.0, left=True)) == 0.1
    assert float(p.acceleration(40.0, left=True)) == 0.0  # the rest from 37.5 to 40 s


@pytest.mark.parametrize(
    "profile",
    [*PROFILES.values(), STOP_AND_GO],
    ids=[*PROFILES, "stop and go"],
)
def test_distance_is_integral_of_speed_and_speed_of_acceleration(profile):
    T = float(profile.duration)
    knots = np.asarray(profile.jump_times)
    assert float(profile.distance(0.0)) == 0.0
    speed = jax.jit(lambda u: profile.speed(u))
    ts = np.linspace(0.0, T + 1.0, 10)[1:]
    sigma = jax.jit(jax.vmap(lambda u: profile.distance(u)))(jnp.asarray(ts))
    for t, d in zip(ts, np.asarray(sigma), strict=True):
        ref = quad(lambda u: float(speed(u)), 0.0, t, limit=200, points=list(knots))[0]
        # quad is exact to rounding on a piecewise-linear integrand: measured 8.9e-16 m
        assert_close(d, ref, atol=1e-13, name=f"sigma({t:.3f} s)", unit="m")
    # a = dv/dt away from knots (forward-mode autodiff of the closed form)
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


def test_derivatives_at_the_end_of_the_acceleration():
    """At t = 2 s, the end of the acceleration of TrapezoidProfile(1, 0.5, 0.5, 6), plain
    autodiff of a `where` gives d sigma / d accel = 0; both one-sided derivatives are 2 s^2
    (sigma = a t^2 / 2 before, v t - v^2 / (2 a) after)."""

    def at(left):
        return jax.jacfwd(lambda a: nh.TrapezoidProfile(1.0, a, 0.5, 6.0).evaluate(2.0, left))(0.5)

    dv, da, dsigma = at(False)  # cruise: v = 1, a = 0, sigma = t - 1 / (2 a)
    assert (float(dv), float(da)) == (0.0, 0.0)
    assert_close(dsigma, 2.0, rtol=1e-15, name="d sigma / d accel, right of t = 2 s", unit="s^2")
    dv, da, dsigma = at(True)  # acceleration: v = a t, a = a, sigma = a t^2 / 2
    assert_close(dv, 2.0, rtol=1e-15, name="d v / d accel, left of t = 2 s", unit="s")
    assert_close(da, 1.0, rtol=1e-15, name="d a / d accel, left of t = 2 s", unit="-")
    assert_close(dsigma, 2.0, rtol=1e-15, name="d sigma / d accel, left of t = 2 s", unit="s^2")


@pytest.mark.parametrize("name", list(PROFILES))
def test_one_sided_derivatives_at_every_knot(name):
    """At every knot, both sides: d(v, a, sigma)/d(t and every parameter) by autodiff equal
    the one-sided finite differences of the side the sample belongs to."""
    profile = PROFILES[name]
    x, unravel = ravel_pytree(profile)
    f = lambda x, t, left: jnp.stack(unravel(x).evaluate(t, left))

    @eqx.filter_jit
    def check(x, t, left, k):
        return one_sided_derivatives(f, x, t, left, lambda x: unravel(x).knots()[0][k], FD_STEP)

    knots = np.asarray(profile.knots()[0])
    for t in np.unique(knots):
        for left in (False, True):
            same = np.flatnonzero(knots == t)  # several knots at one time: outermost one
            k = same[0] if left else same[-1]
            auto, fd, b = check(x, jnp.asarray(t), jnp.asarray(left), jnp.asarray(k))
            assert float(b) == t, "the sample must sit exactly on the knot"
            side = "left" if left else "right"
            assert_derivatives(auto, fd, name=f"{name}: d(v, a, sigma) at t = {t:.4f} s, {side}")


def test_profile_that_starts_after_zero():
    """Knots from t = 1 s; time runs from 0 with v held at v[0], sigma(0) = 0."""
    p = nh.KnotProfile([1.0, 5.0], [0.5, 0.5])
    ts = jnp.array([0.0, 0.5, 1.0, 3.0, 5.0, 6.0])
    assert_close(jax.vmap(p.distance)(ts), 0.5 * ts, rtol=1e-15, name="sigma", unit="m")
    assert_close(jax.vmap(p.speed)(ts), 0.5, rtol=0.0, name="v", unit="m/s")
    motion = nh.simulate(
        nh.robocar_c80(), nh.Scenario(nh.paper_path(), p), jnp.linspace(0, 6, 61), nh.PRECISE
    )
    assert bool(motion.ok)
    assert float(motion.sigma[0]) == 0.0
    assert_close(motion.sigma, 0.5 * motion.t, rtol=1e-15, name="Motion.sigma", unit="m")


@pytest.mark.parametrize(
    "make, match",
    [
        (lambda: nh.KnotProfile([-1.0, 5.0], [0.5, 0.5]), r"KnotProfile\.t must lie in \[0"),
        (lambda: nh.TrapezoidProfile(1.0, 1.0, 1.0, 1.0, t_start=-1.0), r"\.t_start must lie"),
        (lambda: nh.TimeScaledProfile(TRAPEZOID, 0.0), r"TimeScaledProfile\.scale must lie"),
        (lambda: nh.TimeScaledProfile(TRAPEZOID, -2.0), r"TimeScaledProfile\.scale must lie"),
        (lambda: nh.TimeScaledProfile(nh.paper_path(), 2.0), r"TimeScaledProfile\.base"),
        (lambda: nh.paper_profile().speed(jnp.ones(3)), r"t must be a scalar"),
        (lambda: nh.paper_profile().time_at_distance(jnp.ones(3)), r"sigma must be a scalar"),
    ],
)
def test_bad_profile_input_raises_on_new_checks(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def test_knot_spec_refuses_negative_times_with_the_key_named():
    data = {
        "path": {"segments": [{"kind": "line", "length": 1.0}]},
        "profile": {"kind": "knots", "t": [-1.0, 5.0], "v": [0.5, 0.5]},
    }
    with pytest.raises(ConfigError, match=r"profile\.knots\.t\.0: .*greater than or equal to 0"):
        scenario_from_dict(data)
    data["profile"]["t"] = [1.0, 5.0]
    assert float(scenario_from_dict(data).scenario.profile.distance(0.0)) == 0.0


# -- time at distance ---------------------------------------------------------------------
def _bisect_time(profile, sigma, hi, iters=200):
    """Reference: the earliest t in [0, hi] with distance(t) >= sigma, by bisection."""
    dist = jax.jit(jax.vmap(lambda u: profile.distance(u)))
    lo_t, hi_t = np.zeros_like(sigma), np.full_like(sigma, hi)
    for _ in range(iters):
        mid = 0.5 * (lo_t + hi_t)
        above = np.asarray(dist(jnp.asarray(mid))) >= sigma
        hi_t, lo_t = np.where(above, mid, hi_t), np.where(above, lo_t, mid)
    return hi_t


@pytest.mark.parametrize(
    "profile", [*PROFILES.values(), STOP_AND_GO], ids=[*PROFILES, "stop and go"]
)
def test_time_at_distance_is_the_earliest_time(profile):
    T = float(profile.duration)
    t_knots = np.asarray(profile.knots()[0])
    sigma_knots = np.asarray(jax.vmap(profile.distance)(jnp.asarray(t_knots)))
    end = float(profile.distance(T + 2.0))
    sigma = np.concatenate([np.linspace(0.0, end, 41), sigma_knots])
    t_of = jax.jit(jax.vmap(lambda s, left: profile.time_at_distance(s, left), (0, None)))
    t_star = np.asarray(t_of(jnp.asarray(sigma), False))
    t_left = np.asarray(t_of(jnp.asarray(sigma), True))
    # the side of a knot changes derivatives, not values (up to rounding)
    assert_close(t_left, t_star, rtol=1e-14, name="t*(sigma), left", unit="s")
    ref = _bisect_time(profile, sigma, T + 3.0)
    speed = np.asarray(jax.vmap(profile.speed)(jnp.asarray(t_star)))
    moving = speed > 1e-3
    # Where A moves the bisection is exact to rounding, eps sigma / v: measured 7.1e-15 s.
    assert_close(t_star[moving], ref[moving], atol=1e-13, name="t*(sigma) moving", unit="s")
    # Where A arrives at rest, distance(t) - sigma ~ (t - t*)^2: the bisection is only
    # sqrt(eps)-accurate there (measured 1.6e-7 s). The distance round trip (measured 3.6e-15
    # m) and the exact knot times in test_time_at_distance_special_values pin those down.
    assert_close(t_star, ref, atol=2e-6, name="t*(sigma) at rest", unit="s")
    assert_close(
        jax.vmap(profile.distance)(jnp.asarray(t_star)), sigma, atol=1e-13, name="sigma(t*)",
        unit="m",
    )  # fmt: skip


def test_time_at_distance_special_values():
    p = nh.paper_profile()
    assert float(p.time_at_distance(0.0)) == 0.0
    assert float(p.time_at_distance(22.5)) == 37.5  # the end of the move, not of the rest
    assert float(p.time_at_distance(22.5 + 1e-9)) == np.inf  # never reached: it stops
    assert np.isnan(float(p.time_at_distance(-1.0)))
    # stop and go: at sigma = 1 m A stands from 2 s to 3 s; the earliest time is 2 s
    assert float(STOP_AND_GO.time_at_distance(1.0)) == 2.0
    assert_close(
        STOP_AND_GO.time_at_distance(1.0 + 1e-6), 3.0 + np.sqrt(2e-6 / 0.5), rtol=1e-12,
        name="t* just after the stop", unit="s",
    )  # fmt: skip
    # standing until the first knot: sigma = 0 is reached at t = 0
    assert float(nh.KnotProfile([2.0, 4.0], [0.0, 1.0]).time_at_distance(0.0)) == 0.0
    assert float(LATE.time_at_distance(0.25)) == 0.5  # held v[0] = 0.5 m/s before t = 1 s
    # zero acceleration: sigma / v exactly
    assert float(nh.KnotProfile([0.0, 4.0], [0.5, 0.5]).time_at_distance(1.5)) == 3.0


@pytest.mark.parametrize("name", list(PROFILES))
def test_time_at_distance_gradients(name):
    """d t* / d sigma = 1 / v(t*), and d t* / d (sigma and every parameter) against finite
    differences: central inside the pieces, one-sided (chosen side) at knot distances."""
    profile = PROFILES[name]
    x, unravel = ravel_pytree(profile)
    f = lambda x, s, left: unravel(x).time_at_distance(s, left)[None]
    t_knots, v_knots = (np.asarray(a) for a in profile.knots())
    # inside the pieces (midpoints of those of positive length), where A moves
    ts = 0.5 * (t_knots[1:] + t_knots[:-1])[np.diff(t_knots) > 0]
    ts = np.concatenate([[0.5 * t_knots[0]] if t_knots[0] > 0 else [], ts, [t_knots[-1] + 1]])
    hx = CENTRAL_STEP * jnp.maximum(jnp.abs(x), 1.0)

    @jax.jit
    @jax.vmap
    def inside(t):
        v, _, s = unravel(x).evaluate(t)
        g = jax.grad(lambda s: f(x, s, False)[0])(s)
        J = jax.jacfwd(lambda x: f(x, s, False)[0])(x)
        fd = jax.vmap(lambda e: f(x + e, s, False)[0] - f(x - e, s, False)[0])(jnp.diag(hx))
        return v, s, g, J, fd / (2 * hx)

    v, sig, g, J, fd = inside(jnp.asarray(ts))
    moving = np.asarray(v) > 0
    assert_close(g[moving], 1.0 / v[moving], rtol=1e-13, name=f"{name}: d t*/d sigma", unit="s/m")
    assert_derivatives(J[moving], fd[moving], name=f"{name}: d t* / d params inside the pieces")

    @eqx.filter_jit
    def check(x, s, left, k):
        knot_distance = lambda x: unravel(x).distance(unravel(x).knots()[0][k])
        return one_sided_derivatives(f, x, s, left, knot_distance, T_STEP)

    sigma_knots = np.asarray(jax.jit(jax.vmap(lambda t: profile.distance(t)))(t_knots))
    for k, s in enumerate(sigma_knots):
        if v_knots[k] <= 0.0:  # A at rest there: d t* / d sigma is infinite
            continue
        for left in (False, True):
            auto, fd, b = check(x, jnp.asarray(s), jnp.asarray(left), jnp.asarray(k))
            assert float(b) == s
            side = "left" if left else "right"
            assert_derivatives(auto, fd, name=f"{name}: d t* at knot {k} (sigma = {s:.4f}), {side}")


def test_time_at_distance_vmaps_over_samples_sides_and_parameters():
    p = nh.paper_profile()
    sig = jnp.linspace(0.0, 22.5, 7)
    left = jnp.arange(7) % 2 == 0
    one = jax.jit(lambda s, lf: p.time_at_distance(s, lf))
    a = jax.jit(jax.vmap(one))(sig, left)
    b = jnp.stack([one(s, lf) for s, lf in zip(sig, left, strict=True)])
    assert_close(a, b, rtol=0.0, name="vmap over (sigma, left)", unit="s")
    vcs = jnp.array([0.8, 1.0, 1.3])
    f = lambda vc: nh.TrapezoidProfile(vc, 0.5, 0.5, 6.0).time_at_distance(6.0)
    # the arrival time D / vc + vc / a (6.0 m may come out 1 ulp past the total distance)
    arrival = jax.jit(jax.vmap(f))(vcs)
    assert_close(arrival, 6.0 / vcs + vcs / 0.5, rtol=1e-14, name="arrival", unit="s")


# -- time-scaled profiles -----------------------------------------------------------------
@pytest.mark.parametrize("c", [0.5, 1.3, 2.0])
def test_time_scaled_profile_covers_the_same_distances_faster(c):
    base = nh.paper_profile()
    p = nh.TimeScaledProfile(base, c)
    t_b, v_b = base.knots()
    t_c, v_c = p.knots()
    assert_close(t_c, t_b / c, rtol=1e-15, name="scaled knot times", unit="s")
    assert_close(v_c, v_b * c, rtol=1e-15, name="scaled knot speeds", unit="m/s")
    assert_close(p.duration, 40.0 / c, rtol=1e-15, name="scaled duration", unit="s")
    ts = jnp.linspace(0.0, 45.0, 46)
    v, a, sigma = jax.vmap(base.evaluate)(ts)
    # t * (1 / c), as the knots are scaled: a t on a base knot lands exactly on a scaled one
    vc, ac, sigma_c = jax.vmap(p.evaluate)(ts * (1.0 / c))
    assert_close(sigma_c, sigma, rtol=1e-14, atol=1e-14, name="sigma_c(t / c)", unit="m")
    assert_close(vc, c * v, rtol=2e-14, atol=1e-14, name="v_c(t / c)", unit="m/s")
    assert_close(ac, c**2 * a, rtol=1e-14, atol=1e-15, name="a_c(t / c)", unit="m/s^2")
    for t in (3.0, 12.0, 25.0):
        ref = quad(lambda u: float(p.speed(u)), 0.0, t, points=list(np.asarray(t_c)), limit=200)
        assert_close(p.distance(t), ref[0], atol=1e-13, name=f"sigma_c({t} s)", unit="m")
    s = jnp.array([1.0, 10.0, 22.0])
    assert_close(
        jax.vmap(p.time_at_distance)(s), jax.vmap(base.time_at_distance)(s) / c, rtol=1e-14,
        name="t*_c(sigma)", unit="s",
    )  # fmt: skip


def test_time_scaled_profile_is_differentiable_and_vmaps_in_the_scale():
    base = nh.paper_profile()
    # sigma_c(t) = sigma(c t): d / dc = t v(c t)
    g = jax.grad(lambda c: nh.TimeScaledProfile(base, c).distance(10.0))(1.3)
    assert_close(g, 10.0 * base.speed(13.0), rtol=1e-14, name="d sigma_c / d c", unit="m")
    cs = jnp.array([0.5, 1.0, 2.0])
    d = jax.vmap(lambda c: nh.TimeScaledProfile(base, c).distance(10.0))(cs)
    assert_close(d, jax.vmap(base.distance)(10.0 * cs), rtol=1e-14, name="vmap over c", unit="m")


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
