"""Kinematics of both robots: invariants, closed forms, the paper's values, an independent
time-domain integration, vmap and gradients."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import nonholo as nh
from conftest import assert_close


def test_runs_succeed(paper_run):
    robot, m = paper_run
    assert bool(m.ok), f"{robot.kind}: solver result {m.result}"
    assert int(m.num_steps) < 2000


def test_E_stays_on_guide_path(paper_run):
    """Measured: 2.9e-10 m (three-wheeled), 2.2e-10 m (two-wheeled)."""
    robot, m = paper_run
    on_path = jax.vmap(nh.paper_path().position)(m.s_E)
    err = jnp.linalg.norm(m.p_E - on_path, axis=1)
    assert_close(err, 0.0, atol=5e-9, name=f"{robot.kind}: distance of E from the path", unit="m")


def test_E_velocity_is_tangent_to_path(paper_run):
    """The velocity of E (from the coordinates' rates) is along the path with speed ds_E/dt.
    A pointwise identity of the model (no integration error): measured 4.4e-16 m/s."""
    robot, m = paper_run
    path = nh.paper_path()
    vel_E = jax.vmap(lambda q, qd: jax.jvp(lambda q: robot.points(q)["E"], (q,), (qd,))[1])(
        m.q, m.qd
    )
    tangent = jax.vmap(lambda s: jnp.stack([jnp.cos(path.heading(s)), jnp.sin(path.heading(s))]))(
        m.s_E
    )
    expected = tangent * m.s_E_d[:, None]
    assert_close(vel_E, expected, atol=1e-14, name=f"{robot.kind}: velocity of E", unit="m/s")


def test_no_slip_constraints_hold(paper_run):
    """A(q) qd = 0 with A written independently of the kinematic ODE (the dynamics uses it).
    Pointwise, so at round-off: measured 3.3e-16 m/s."""
    robot, m = paper_run
    res = jax.vmap(lambda q, qd: robot.constraints(q) @ qd)(m.q, m.qd)
    assert_close(res, 0.0, atol=1e-14, name=f"{robot.kind}: no-slip residual A(q) qd", unit="m/s")


# No "starts and ends at rest" test: qd = z'(sigma) v and the wheel speeds are linear in qd,
# so where v = 0 they are exactly 0 whenever the run is ok (finite), by construction.


def _long_arc_run(robot, R, v=0.8, turn="left"):
    """Constant speed around 1.9 turns of a circle; returns the motion at the sample where E
    has gone 1.85 turns (settled) as a 0-d slice, the speed and the path."""
    path = nh.Path(
        [nh.Line(1.0), nh.Arc(R, 1.9 * np.pi, turn), nh.Arc(R, 1.9 * np.pi, turn), nh.Line(5.0)]
    )
    profile = nh.KnotProfile([0.0, 1000.0], [v, v])  # the geometry does not depend on it
    s_probe = 1.0 + 3.7 * np.pi * R
    t = jnp.linspace(0.0, s_probe / v, 2001)  # A travels less than E on the circle
    m = eqx.filter_jit(nh.simulate)(robot, nh.Scenario(path, profile), t, nh.PRECISE)
    i = int(jnp.argmin(jnp.abs(m.s_E - s_probe)))
    assert abs(float(m.s_E[i]) - s_probe) < 0.1 * R, "probe sample is not near the arc's end"
    return jax.tree.map(lambda x: x[i] if eqx.is_array(x) and x.ndim >= 1 else x, m), v, path


@pytest.mark.parametrize("R", [1.5, 3.0, 8.0])
@pytest.mark.parametrize("turn", ["left", "right"])
def test_steady_state_on_circle_three_wheel(R, turn):
    """Settled after 1.85 turns: measured relative errors 7e-10 (phi), 8.3e-10 (frame rate) and
    a steering rate of 4e-10 rad/s, all at R = 1.5 m."""
    robot = nh.robocar_c80()
    m, v, _ = _long_arc_run(robot, R, turn=turn)
    sign = 1.0 if turn == "left" else -1.0
    ref = robot.steady_circle(R)
    assert_close(m.coord("phi"), sign * ref["phi"], rtol=3e-8, name=f"phi on R={R}", unit="rad")
    assert_close(
        m.rate("gamma"),
        sign * ref["gamma_s"] * v,
        rtol=3e-8,
        name=f"frame rate on R={R}",
        unit="rad/s",
    )
    assert_close(m.rate("phi"), 0.0, atol=1e-9, name="steering rate", unit="rad/s")


@pytest.mark.parametrize("R", [1.0, 3.0, 8.0])
def test_steady_state_on_circle_two_wheel(R):
    """Measured relative errors of frame rate and theta: 2.2e-9 at R = 8 m (settles slowest)."""
    robot = nh.pioneer_2dx()
    m, v, path = _long_arc_run(robot, R)
    ref = robot.steady_circle(R)
    assert_close(
        m.rate("gamma"), ref["gamma_s"] * v, rtol=3e-8, name=f"frame rate on R={R}", unit="rad/s"
    )
    theta = path.heading(m.s_E) - m.coord("gamma")
    assert_close(theta, ref["theta"], rtol=3e-8, name=f"theta on R={R}", unit="rad")


# -- the paper's reported values, docs/models.md -----------------------------------------
def _at(m, t):
    return float(m.t.__array__().searchsorted(t))


def test_paper_wheel_speeds_on_straights(paper_three):
    m = paper_three
    i_slow, i_fast = int(_at(m, 5.5)), int(_at(m, 21.8))  # on S1 at 0.5 m/s, on S2 at 1.0 m/s
    assert_close(m.omega[i_slow, :2], 3.33, rtol=0.01, name="wheel speed at 0.5 m/s", unit="rad/s")
    assert_close(m.omega[i_fast, :2], 6.66, rtol=0.01, name="wheel speed at 1.0 m/s", unit="rad/s")


def test_paper_peak_frame_rate_and_steering_on_A1(paper_three):
    m = paper_three
    on_A1 = (m.t > 6.0) & (m.t < 18.5)
    i = int(jnp.argmax(jnp.where(on_A1, m.rate("gamma"), -jnp.inf)))
    assert_close(m.rate("gamma")[i], 0.263, rtol=0.01, name="peak frame rate on A1", unit="rad/s")
    assert 11.0 < float(m.t[i]) < 13.0, f"peak frame rate at t={float(m.t[i])} s, paper ~12 s"
    j = int(jnp.argmax(jnp.where(on_A1, m.coord("phi"), -jnp.inf)))
    assert_close(m.coord("phi")[j], 0.353, rtol=0.01, name="peak steering angle on A1", unit="rad")
    assert 11.0 < float(m.t[j]) < 13.0, f"peak steering angle at t={float(m.t[j])} s, paper ~12 s"


def test_paper_frame_rate_on_A2(paper_three):
    """docs/models.md (agreement with the paper): on the right arc A2 (R = 3 m,
    1.0 m/s) the frame rate reaches 0.344 rad/s, the paper's text says 0.324. A2 is the run's
    only right turn, so its peak is the run's most negative frame rate. Measured: 0.343730
    rad/s at t = 27.0 s (not settled: the steady state is 0.3446); the tolerance is the
    printed digits'."""
    m = paper_three
    i = int(jnp.argmin(m.rate("gamma")))
    assert 22.4 < float(m.t[i]) < 30.0, f"peak right-turn rate at t={float(m.t[i])} s, not on A2"
    assert_close(-m.rate("gamma")[i], 0.344, atol=5e-4, name="peak frame rate on A2",
                 unit="rad/s")  # fmt: skip


def test_paper_E_enters_A2_at_22_4_s(paper_three):
    m = paper_three
    s_A2 = 1.75 + np.pi + 6.439
    t_enter = float(m.t[int(jnp.argmax(m.s_E >= s_A2))])
    assert abs(t_enter - 22.4) <= 0.011, f"E enters A2 at {t_enter} s, paper 22.4 s"


def test_paper_two_wheel_frame_rate_plateau(paper_two):
    m = paper_two
    plateau = m.rate("gamma")[int(_at(m, 12.0))]
    assert_close(plateau, 0.251, rtol=0.01, name="two-wheel frame-rate plateau on A1", unit="rad/s")


@pytest.mark.parametrize("l1, plateau", [(0.13, 0.2505), (0.22, 0.2515)])
def test_paper_two_wheel_plateau_pins_l1_only_loosely(simulate_jit, ts, l1, plateau):
    """docs/models.md (fitted values): the plateau at t = 12 s moves by 1e-3 rad/s from l1 = 0.13 m
    to 0.22 m (0.20 m, the fit: 0.25126). Measured: 0.250530 and 0.251526 rad/s; the tolerance
    is the printed digits'. (l1 is an array leaf: the paper run's program, no new compile.)"""
    m = simulate_jit(nh.pioneer_2dx(l1=l1), nh.paper_scenario(), ts, nh.PRECISE)
    assert_close(m.rate("gamma")[int(_at(m, 12.0))], plateau, atol=5e-5,
                 name=f"two-wheel frame rate at t = 12 s, l1 = {l1} m", unit="rad/s")  # fmt: skip


# -- independent integration in time ----------------------------------------------------------
@pytest.mark.parametrize(
    "robot",
    [nh.robocar_c80(), pytest.param(nh.pioneer_2dx(), marks=pytest.mark.heavy)],
    ids=lambda r: r.kind,
)
def test_time_domain_integration_agrees(robot, ts):
    """Both solves at PRECISE over the paper run. Measured worst state errors: 8.6e-9 rad (phi,
    three-wheeled), 2.6e-8 rad (the wheel spins alpha_2, alpha_3, two-wheeled)."""
    sc = nh.paper_scenario()
    geo_t = eqx.filter_jit(nh.solve_time_domain)(robot, sc, ts, nh.PRECISE)
    sigma = jax.vmap(sc.profile.distance)(ts)
    geo_s = eqx.filter_jit(nh.solve_geometry)(robot, sc, sigma, nh.PRECISE)
    assert bool(geo_t.result == geo_s.result)
    for i, name in enumerate(robot.state_names):
        assert_close(
            geo_t.y[:, i],
            geo_s.y[:, i],
            atol=3e-7,
            name=f"{robot.kind}: {name}, time vs distance domain",
            unit="SI",
        )


# -- batching and gradients -------------------------------------------------------------------
def _peak_phi(R1, ts):
    m = nh.simulate(nh.robocar_c80(), nh.paper_scenario(R1=R1), ts, nh.PRECISE)
    return jnp.max(m.coord("phi"))


def test_vmap_over_radii_equals_loop(simulate_jit):
    ts = jnp.linspace(0.0, 40.0, 201)
    radii = jnp.linspace(1.5, 5.0, 8)
    robot = nh.robocar_c80()
    batched = eqx.filter_jit(
        jax.vmap(lambda R: nh.simulate(robot, nh.paper_scenario(R1=R), ts, nh.PRECISE))
    )(radii)
    for i, R in enumerate(radii):
        single = simulate_jit(robot, nh.paper_scenario(R1=R), ts, nh.PRECISE)
        # Batched and single solves round differently, so adaptive steps may differ: agreement
        # is to the solver tolerance, not to the last bit.
        assert_close(
            batched.q[i], single.q, rtol=1e-8, atol=1e-8, name=f"q at R1={float(R)}", unit="SI"
        )
        assert_close(
            batched.omega[i],
            single.omega,
            rtol=1e-8,
            atol=1e-8,
            name=f"wheel speeds at R1={float(R)}",
            unit="rad/s",
        )


@pytest.mark.heavy  # vmap over robot parameters: tests/test_dynamics.py checks it by default
def test_vmap_over_robot_parameters():
    ts = jnp.linspace(0.0, 40.0, 101)
    ls = jnp.array([0.6, 0.7, 0.8])
    out = jax.vmap(
        lambda l: nh.simulate(nh.robocar_c80(l=l), nh.paper_scenario(), ts, nh.PRECISE).coord("phi")
    )(ls)
    assert out.shape == (3, 101)
    assert bool(jnp.all(jnp.diff(jnp.max(out, axis=1)) > 0)), "longer wheelbase, larger steering"


@pytest.mark.slow  # tests/test_dynamics.py checks a peak's gradient on every default run
def test_grad_of_peak_steering_angle_matches_finite_differences():
    """The peak sits where E leaves A1, a kink of phi(t) that moves with R1 (by ~3 s per m);
    the sampled peak is smooth in R1 only while the kink does not cross a sample, so the
    finite difference uses a step that keeps the same peak sample on both sides."""
    ts = jnp.linspace(0.0, 18.5, 1851)  # through A1
    phis = jax.jit(
        lambda R: nh.simulate(nh.robocar_c80(), nh.paper_scenario(R1=R), ts, nh.PRECISE).coord(
            "phi"
        )
    )
    g = jax.grad(lambda R: _peak_phi(R, ts))(2.0)
    h = 1e-4
    up, down = phis(2.0 + h), phis(2.0 - h)
    assert int(jnp.argmax(up)) == int(jnp.argmax(down)), "peak sample moved: reduce h"
    fd = (jnp.max(up) - jnp.max(down)) / (2 * h)
    assert_close(g, fd, rtol=1e-5, name="d peak(phi) / d R1", unit="rad/m")
    assert float(g) < 0, "a larger radius needs less steering"


@pytest.mark.parametrize(
    "make, match",
    [
        (lambda: nh.robocar_c80(r=-0.1), r"ThreeWheelRobot\.r must lie in"),
        (lambda: nh.pioneer_2dx(l1=float("nan")), r"TwoWheelRobot\.l1 must be finite"),
        (lambda: nh.robocar_c80(wheelbase=1.0), r"unknown parameter\(s\) \['wheelbase'\]"),
        (lambda: nh.robot_preset("four_wheel"), r"unknown robot 'four_wheel'"),
        (
            lambda: nh.simulate(
                nh.robocar_c80(), nh.paper_scenario(), jnp.array([1.0, 0.5]), nh.PRECISE
            ),
            r"t must be strictly increasing",
        ),
        (lambda: nh.SolverSettings(rtol=0.0, atol=1e-9), r"SolverSettings\.rtol"),
        (lambda: nh.paper_scenario(R1=-2.0), r"Arc\.radius"),
    ],
)
def test_bad_input_raises(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def test_run_that_ends_before_the_last_joins():
    """Regression: pieces of the path that E never reaches must not be integrated (their
    heading formula is singular where the robot stands; one such run stalled a whole batch)."""
    ts = jnp.linspace(0.0, 40.0, 401)
    knots = [0.0, 5.0, 18.5, 21.5, 30.0, 37.5, 40.0]
    speeds = 0.517284342839558 * jnp.array([0, 0.5, 0.5, 1, 1, 0, 0.0])
    profile = nh.KnotProfile(knots, speeds)
    sc = nh.Scenario(nh.paper_path(R1=2.3100911152445938, R2=4.5923121734257695), profile)
    m = eqx.filter_jit(nh.simulate)(nh.robocar_c80(), sc, ts,
                                    nh.SolverSettings(rtol=1e-8, atol=1e-8))  # fmt: skip
    assert bool(m.ok), m.result
    assert int(m.num_steps) < 200, f"{int(m.num_steps)} steps"
    assert float(m.s_E[-1]) < 11.8177, "E should stop before the S2-A2 join"


def test_robot_that_never_moves():
    ts = jnp.linspace(0.0, 5.0, 11)
    sc = nh.Scenario(nh.paper_path(), nh.KnotProfile([0.0, 5.0], [0.0, 0.0]))
    robot = nh.robocar_c80()
    m = eqx.filter_jit(nh.simulate)(robot, sc, ts, nh.PRECISE)
    assert bool(m.ok), m.result
    # (qd = z' v = 0 holds by construction once the run is ok; the pose is what can go wrong.)
    y0 = robot.initial_state(sc.path, 0.0)
    q0 = robot.coordinates(y0, sc.path.heading(y0[0]))
    assert_close(m.q, jnp.broadcast_to(q0, m.q.shape), atol=0.0, name="pose at rest", unit="SI")
    # E = A + l e(gamma) + k e(gamma + phi) rounds to within 1 ulp of the path start.
    assert_close(m.p_E, sc.path.position(0.0), atol=1e-15, name="E at rest", unit="m")


def _trapezoid_time_at(sigma, cruise_speed, accel, distance):
    """Time (s) at which a symmetric trapezoidal move from rest at t = 0 (accel = decel) has
    travelled ``sigma`` (m), from the closed form of the trapezoid, not from the profile
    class: ramps of length v_p^2 / (2 a) at either end (they meet if the cruise speed is out
    of reach, v_p = sqrt(D a)), cruise at v_p between."""
    v_p = min(cruise_speed, np.sqrt(distance * accel))
    ramp = v_p**2 / (2 * accel)
    t_end = 2 * v_p / accel + (distance - 2 * ramp) / v_p
    if sigma <= ramp:
        return np.sqrt(2 * sigma / accel)
    if sigma <= distance - ramp:
        return v_p / accel + (sigma - ramp) / v_p
    return t_end - np.sqrt(2 * (distance - sigma) / accel)


def test_vmap_over_profile_parameters_pose_depends_on_distance_only():
    """Driftless kinematics: the pose is a function of the distance travelled, whatever the
    speed history. Each profile (vmap over cruise speed and acceleration, one triangular) is
    sampled at the times it reaches the same distances, on its ramps and its cruise, at very
    different times (14.95 m at 13.5 s or at 38.8 s); there the distance-domain `simulate`
    must agree with an integration in time (`solve_time_domain`), which a speed dependence
    would break (a relative one of 1e-6 v fails it by 1.8e-5 m).
    Measured: distance at those times 3.6e-15 m, s_E 8.3e-11 m, coordinates 1.6e-9 (phi)."""
    robot, path, D = nh.robocar_c80(), nh.paper_path(), 15.0
    vc = np.array([0.4, 0.8, 1.2, 2.0])  # the last does not reach its cruise speed
    acc = np.array([0.2, 0.5, 0.9, 0.2])
    sigma = np.array([0.0, 0.05, 1.0, 3.0, 6.0, 9.0, 12.0, 14.0, 14.95])
    ts = np.array(
        [[_trapezoid_time_at(x, v, a, D) for x in sigma] for v, a in zip(vc, acc, strict=True)]
    )
    assert np.all(np.diff(ts, axis=1) > 0) and np.ptp(ts[:, -1]) > 20.0

    def run(vc, acc, ts):
        sc = nh.Scenario(path, nh.TrapezoidProfile(cruise_speed=vc, accel=acc, decel=acc,
                                                   distance=D))  # fmt: skip
        m = nh.simulate(robot, sc, ts, nh.PRECISE)
        y = nh.solve_time_domain(robot, sc, ts, nh.PRECISE).y
        return m, y, jax.vmap(lambda y: robot.coordinates(y, path.heading(y[0])))(y)

    m, y_t, q_t = jax.jit(jax.vmap(run))(jnp.asarray(vc), jnp.asarray(acc), jnp.asarray(ts))
    assert bool(jnp.all(m.ok)), m.result
    assert_close(m.sigma, np.broadcast_to(sigma, ts.shape), atol=1e-13,
                 name="distance of A at the closed-form times", unit="m")  # fmt: skip
    assert_close(m.s_E, y_t[..., 0], atol=2e-9, name="s_E, distance vs time domain", unit="m")
    for i, name in enumerate(robot.coordinate_names):
        assert_close(m.q[..., i], q_t[..., i], atol=3e-8,
                     name=f"{name} at equal distance, distance vs time domain",
                     unit="SI")  # fmt: skip


def test_the_state_at_a_distance_inverts_any_solvers_dense_output():
    """`Geometry.state` inverts sigma(s) on Dopri8's polynomial by a fast path and on any
    other solver's through its own interpolation: Tsit5 at rtol 1e-10 against Dopri8 at
    1e-12 on 801 distances of the paper path (measured: 3.8e-9; held to 100x)."""
    import diffrax as dfx

    from nonholo._model.geometry import solve_path_geometry

    robot, path = nh.pioneer_2dx(), nh.paper_scenario().path
    q = jnp.linspace(0.0, 22.5, 801)
    solve = jax.jit(solve_path_geometry)
    tight = solve(robot, path, 22.5, nh.SolverSettings(rtol=1e-12, atol=1e-12))
    tsit = solve(robot, path, 22.5, nh.SolverSettings(rtol=1e-10, atol=1e-10, solver=dfx.Tsit5()))
    got, want = jax.vmap(tsit.state)(q), jax.vmap(tight.state)(q)
    assert float(jnp.max(jnp.abs(got - want))) < 4e-7
    # the arc length found gives back the distance asked for (measured: 3.6e-15 m)
    back = jax.vmap(lambda s: tsit.interpolation.evaluate(s)[0])(got[:, 0])
    assert float(jnp.max(jnp.abs(back - q))) < 1e-12
