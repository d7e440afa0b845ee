"""Peaks and energies that do not depend on the sampling (events at joins and knots, peaks
refined inside smooth pieces, Gauss-Lobatto quadrature per interval), and their gradients.

The references are the same quantities at a fine grid (dt = 2.5 ms) plus events; the maxima
of a uniform grid alone, which miss spikes by up to 7 %, are checked to differ, so the tests
can tell the two apart."""

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import nonholo as nh
from conftest import assert_close
from nonholo._evaluation.runs import run
from nonholo._model.loads import loads

SETTINGS = nh.SolverSettings(rtol=1e-10, atol=1e-10)


def two_wheel_case():
    """Line 2 m / left arc R = 1 m, 120 deg / line 3 m / right arc R = 2.5 m, 60 deg / line
    6 m, trapezoid to 1.5 m/s (accel 0.4, decel 0.5) over 12 m."""
    path = nh.Path([nh.Line(2.0), nh.Arc(1.0, np.radians(120.0), "left"), nh.Line(3.0),
                    nh.Arc(2.5, np.radians(60.0), "right"), nh.Line(6.0)])  # fmt: skip
    return nh.Scenario(path, nh.TrapezoidProfile(1.5, 0.4, 0.5, 12.0))


CASES = {
    "three_wheel-paper": (nh.robocar_c80, nh.paper_scenario, 40.0),
    "two_wheel-arcs": (nh.pioneer_2dx, two_wheel_case, 11.375),  # the trapezoid's duration
    "two_wheel-paper": (nh.pioneer_2dx, nh.paper_scenario, 40.0),
}
# The two-wheeled references are heavy: test_a_uniform_grid_alone_misses_the_spikes checks the
# two-wheeled peaks on every default run.
HEAVY_CASES = ("two_wheel-arcs", "two_wheel-paper")

run_jit = eqx.filter_jit(run)


def _summary(case, dt):
    make_robot, make_scenario, T = CASES[case]
    t = jnp.linspace(0.0, T, int(round(T / dt)) + 1)
    return run_jit(make_robot(), make_scenario(), t, SETTINGS).summary


def _figures(s):
    return {
        "peak slip ratio": (np.asarray(s.peak_slip_ratio), "1"),
        "peak |moment|": (np.asarray(s.peak_torque), "N m"),
        "peak |drive moment|": (np.asarray(s.peak_drive_torque), "N m"),
        "energy": (np.asarray(s.energy), "J"),
    }


@pytest.fixture(
    scope="module",
    params=[pytest.param(c, marks=pytest.mark.heavy) if c in HEAVY_CASES else c for c in CASES],
)
def reference(request):
    return request.param, _summary(request.param, 0.0025)


def test_coarse_grid_gives_the_fine_answer(reference):
    """At dt = 100 ms peaks and energy agree with the dt = 2.5 ms reference to 1e-6 relative
    (measured: peaks to 1e-12, energy to 4.4e-7 (two-wheeled) and 4.3e-8 (three-wheeled))."""
    case, ref = reference
    coarse = _summary(case, 0.1)
    assert int(coarse.status) == 0 and int(ref.status) == 0
    for name, (value, unit) in _figures(coarse).items():
        expected = _figures(ref)[name][0]
        assert_close(value, expected, rtol=1e-6, name=f"{case}: {name} at dt = 100 ms", unit=unit)


def test_a_uniform_grid_alone_misses_the_spikes():
    """A uniform grid's maximum of the two-wheeled robot's slip ratio at dt = 10 ms
    (0.869) was 7 % below the converged 0.938: check the events reproduce the converged value
    and the uniform grid alone does not."""
    case = "two_wheel-arcs"
    make_robot, make_scenario, T = CASES[case]
    robot, sc = make_robot(), make_scenario()
    t = jnp.linspace(0.0, T, int(round(T / 0.01)) + 1)
    m = eqx.filter_jit(nh.simulate)(robot, sc, t, SETTINGS)
    grid_peak = float(jnp.max(eqx.filter_jit(loads)(robot, m).slip_ratio))
    s = _summary(case, 0.1)
    assert_close(s.peak_slip_ratio[0], 0.9386, rtol=2e-4, name="two-wheel peak slip (events)",
                 unit="1")  # fmt: skip
    assert grid_peak < 0.95 * float(s.peak_slip_ratio[0]), grid_peak


def test_peaks_sit_on_events_or_are_refined(reference):
    """The three-wheeled steering moment peaks 4.4 ms after E leaves A2 (a smooth maximum
    inside a piece): its location is found to well below a grid step."""
    case, ref = reference
    if not case.startswith("three"):
        pytest.skip("three-wheeled case only")
    coarse = _summary(case, 0.1)
    assert_close(coarse.peak_torque_time[1], ref.peak_torque_time[1], atol=1e-5,
                 name="time of the peak steering moment", unit="s")  # fmt: skip
    assert 27.0 < float(coarse.peak_torque_time[1]) < 27.01


def _two_wheel_summary(R, vc, dt=0.1):
    path = nh.Path([nh.Line(2.0), nh.Arc(R, np.radians(120.0), "left"), nh.Line(3.0),
                    nh.Arc(2.5, np.radians(60.0), "right"), nh.Line(6.0)])  # fmt: skip
    sc = nh.Scenario(path, nh.TrapezoidProfile(vc, 0.4, 0.5, 12.0))
    t = jnp.linspace(0.0, 11.5, int(round(11.5 / dt)) + 1)
    return run(nh.pioneer_2dx(), sc, t, nh.SolverSettings(rtol=1e-12, atol=1e-12)).summary


@pytest.mark.heavy
def test_gradients_of_peaks_and_energy_match_finite_differences():
    """d/d(arc radius) and d/d(cruise speed) of the peak slip ratio of wheel 2 (it sits on
    the event where E enters the arc), the peak swivel moment, the peak drive moment and
    the energy, against finite differences, to 1e-5 relative (grid 0 .. 11.5 s, past the
    end of every run here). The energy depends on the radius only weakly (dE/dR = -0.0168
    J/m of 17.2 J), so a central difference drowns in the solves' error (1e-12 relative);
    that one gets a 5-point stencil with a larger step (measured: 2e-6 from the gradient);
    everything else central differences, relative step 1e-4 (larger steps cross the points
    where an event passes a grid instant, where the quadrature's error has a kink). The
    energy's speed derivative is as weak (-1.06e-3 J s/m): the central difference's noise,
    1e-12 of 17.2 J over a step of 3e-4 m/s, is 6e-8, 5e-5 of it; that pair is held to 1e-4
    (measured: 1.5e-5)."""

    def figures(p):
        s = _two_wheel_summary(p[0], p[1])
        return jnp.stack([s.peak_slip_ratio[0], s.peak_torque[2], s.peak_drive_torque, s.energy])

    p0 = jnp.array([1.0, 1.5])
    jac = jax.jit(jax.jacrev(figures))(p0)
    f = jax.jit(figures)
    names = ["peak slip ratio of wheel 2", "peak swivel moment", "peak drive moment", "energy"]
    for j, what in enumerate(["arc radius", "cruise speed"]):
        e = jnp.zeros(2).at[j].set(1.0)
        h = 1e-4 * p0[j]
        central = (f(p0 + h * e) - f(p0 - h * e)) / (2 * h)
        H = 5e-3 * p0[j]
        five = (-f(p0 + 2 * H * e) + 8 * f(p0 + H * e) - 8 * f(p0 - H * e)
                + f(p0 - 2 * H * e)) / (12 * H)  # fmt: skip
        for i, name in enumerate(names):
            fd = five[i] if (name, what) == ("energy", "arc radius") else central[i]
            rtol = 1e-4 if (name, what) == ("energy", "cruise speed") else 1e-5
            assert_close(jac[i, j], fd, rtol=rtol, name=f"d {name} / d {what}", unit="per unit")


@pytest.mark.parametrize("interior", [1, 2, 3])
def test_lobatto_rule_is_exact_up_to_its_degree(interior):
    """The Gauss-Lobatto rule with ``interior`` nodes besides the ends integrates x^k on
    [0, 1] to 1 / (k + 1) up to k = 2 interior + 1 (1: Simpson's rule), and not beyond."""
    from nonholo._evaluation.sampling import lobatto_rule

    x, w, w_end = lobatto_rule(interior)
    assert np.all((x > 0) & (x < 1)) and len(x) == interior
    rule = lambda k: w_end * (0.0**k + 1.0) + np.sum(w * x**k)
    for k in range(2 * interior + 2):
        assert_close(rule(k), 1.0 / (k + 1), rtol=1e-14, name=f"integral of x^{k}", unit="1")
    k = 2 * interior + 2
    assert abs(rule(k) - 1.0 / (k + 1)) > 1e-6


#: Smooth unimodal functions on a bracket, with their maximum's location: (name, f, lo, hi, t*).
REFINE_CASES = [
    ("parabola", lambda t: 2.0 - (t - 0.3) ** 2, 0.0, 1.0, 0.3),
    ("sine", jnp.sin, 0.0, 3.0, np.pi / 2),
    # a 4 ms spike near the start of a 100 ms bracket, as the C80's steering moment after a
    # join: t exp(-t / tau) peaks at tau
    ("spike", lambda t: t * jnp.exp(-t / 0.004), 0.0, 0.1, 0.004),
    ("narrow Gaussian", lambda t: jnp.exp(-(((t - 0.0731) / 0.002) ** 2)), 0.05, 0.1, 0.0731),
]


@pytest.mark.parametrize("name, f, lo, hi, t_star", REFINE_CASES)
def test_refine_max_finds_the_stationary_point(name, f, lo, hi, t_star):
    """Brent's search plus the secant polish puts the maximum of a smooth unimodal function
    on its analytic location to 1e-12 of the bracket (measured 0 to 6e-14), with the
    default step count; a vmapped batch gives the same as each alone."""
    from nonholo._evaluation.sampling import refine_max

    t = float(refine_max(f, jnp.asarray(lo), jnp.asarray(hi)))
    assert abs(t - t_star) <= 1e-12 * (hi - lo), (name, t - t_star)
    batch = jax.vmap(lambda a, b: refine_max(f, a, b))(jnp.array([lo, lo]), jnp.array([hi, hi]))
    assert np.all(np.asarray(batch) == t)


@pytest.mark.parametrize("name, f, lo, hi, t_star", REFINE_CASES)
def test_refine_max_without_polish_returns_the_value_found(name, f, lo, hi, t_star):
    """``polish=False`` (what sweeps use): Brent's best point, its value and the extra outputs
    computed beside it. The location within 1e-6 of the bracket (measured 5e-8 for the
    spike, the worst case), the value within 1e-11 of the maximum's (measured 7e-13, the
    spike: a maximum is flat), the extra outputs those of the point returned."""
    from nonholo._evaluation.sampling import refine_max

    value = lambda t: (f(t), (2.0 * t, jnp.stack([t, f(t)])))
    t, v, (double, pair) = refine_max(value, jnp.asarray(lo), jnp.asarray(hi), polish=False)
    assert abs(float(t) - t_star) <= 1e-6 * (hi - lo), (name, float(t) - t_star)
    assert abs(float(v) - float(f(t_star))) <= 1e-11 * abs(float(f(t_star))), name
    assert float(v) == float(f(t)) and float(double) == 2.0 * float(t)
    assert np.all(np.asarray(pair) == np.array([float(t), float(v)]))


@pytest.mark.parametrize("name, f, lo, hi, t_star", REFINE_CASES)
def test_refine_max_started_from_samples(name, f, lo, hi, t_star):
    """Started from the best of 9 even samples and its two neighbours (what a run's peaks
    start from), `WARM_STEPS` steps place the maximum as the cold search does: the location
    to 1e-11 of the bracket with the polish, the value within 1e-12 without it (measured 4e-13
    and 5e-14 for the spike, six times narrower than its bracket; 0 to 2e-16 for the rest)."""
    from nonholo._evaluation.sampling import refine_max

    grid = np.linspace(lo, hi, 9)
    values = np.asarray(jax.vmap(f)(jnp.asarray(grid)))
    i = int(np.argmax(values))
    a, b = grid[max(i - 1, 0)], grid[min(i + 1, 8)]
    fa, fb = values[max(i - 1, 0)], values[min(i + 1, 8)]
    w, v = ((a, fa), (b, fb)) if fa >= fb else ((b, fb), (a, fa))
    start = tuple(jnp.asarray(x) for x in (grid[i], values[i], *w, *v))
    t = float(refine_max(f, jnp.asarray(a), jnp.asarray(b), start=start))
    assert abs(t - t_star) <= 1e-11 * (hi - lo), (name, t - t_star)
    _, value, _ = refine_max(lambda t: (f(t), None), jnp.asarray(a), jnp.asarray(b),
                             polish=False, start=start)  # fmt: skip
    assert abs(float(value) - float(f(t_star))) <= 1e-12 * abs(float(f(t_star))), name


def test_a_run_without_polish_refuses_derivatives():
    """A run evaluated with ``polish=False`` has peaks found on stopped copies: differentiating
    it raises instead of returning a zero derivative (traced only: nothing compiles)."""
    from nonholo._evaluation.runs import run_on_geometry
    from nonholo._model.geometry import SolverSettings, solve_path_geometry

    robot = nh.robocar_c80()
    t = jnp.linspace(0.0, 40.0, 21)

    def peak(m1, polish):
        r = eqx.tree_at(lambda x: x.m1, robot, m1)
        sc = nh.paper_scenario()
        g = solve_path_geometry(r, sc.path, sc.profile.distance(40.0), SolverSettings(1e-6, 1e-6))
        return run_on_geometry(r, sc, g, t, polish=polish).summary.peak_drive_torque

    m1 = jnp.asarray(980.0)
    assert jax.eval_shape(jax.grad(lambda m: peak(m, True)), m1).shape == ()
    with pytest.raises(TypeError, match="polish=False has no derivatives"):
        jax.eval_shape(jax.grad(lambda m: peak(m, False)), m1)
    assert jax.eval_shape(lambda m: peak(m, False), m1).shape == ()  # values are fine


def test_refine_max_on_a_monotone_bracket_stays_inside_it():
    """A value that rises through the whole bracket: the search ends near its upper end and
    never leaves it (the caller then keeps the end sample, which is larger)."""
    from nonholo._evaluation.sampling import refine_max

    t = float(refine_max(lambda t: t, jnp.asarray(0.0), jnp.asarray(1.0)))
    assert 0.99 < t < 1.0
    assert float(refine_max(lambda t: t, jnp.asarray(2.0), jnp.asarray(2.0))) == 2.0


@pytest.mark.heavy  # a robot of its own: ~2 min of compilation
def test_drive_moment_peak_equals_its_own_search():
    """The C80's drive moment is its drive actuator's moment (`drive_actuator` = 0), so its
    peak is taken from that actuator's search: the same value, to rounding, as a robot that
    declares no such actuator and searches the drive moment on its own (the paper run, and
    one 1.7x as fast)."""
    from nonholo._model.robots.three_wheel import ThreeWheelRobot

    class Searched(ThreeWheelRobot):
        drive_actuator = None

    base = nh.robocar_c80()
    other = Searched(**{f.name: getattr(base, f.name) for f in dataclasses.fields(base)})
    sc = nh.paper_scenario()
    for c in (1.0, 1.7):
        scaled = eqx.tree_at(lambda s: s.profile, sc, nh.TimeScaledProfile(sc.profile, c))
        t = jnp.linspace(0.0, 40.0 / c, 401)
        a = run_jit(base, scaled, t, SETTINGS).summary
        b = run_jit(other, scaled, t, SETTINGS).summary
        assert_close(a.peak_drive_torque, b.peak_drive_torque, rtol=1e-12,
                     name=f"peak drive moment at speed scale {c}", unit="N m")  # fmt: skip
        assert_close(a.peak_torque, b.peak_torque, rtol=1e-12, name="peak moments", unit="N m")
