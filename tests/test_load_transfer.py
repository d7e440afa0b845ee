"""Load transfer and tip-over (docs/models.md, load transfer): h_z = 0 is the static model;
the loads add up to the weight; straight-line acceleration and a steady circle against closed
forms written out here from Table 1 and the `pioneer_2dx` preset (never through the code under
test); gradients with respect to the height of the centre of gravity against central finite
differences; a tall variant that tips before it slips; h_z as a sweep axis."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import nonholo as nh
from conftest import assert_close
from nonholo import params as P
from nonholo._evaluation.runs import run, run_on_geometry
from nonholo._model.geometry import solve_path_geometry
from nonholo._model.loads import loads
from nonholo._model.robots.base import AbstractRobot
from nonholo._runners.compute import _summary_outputs

loads_jit = eqx.filter_jit(loads)
run_jit = eqx.filter_jit(run)

G = 9.81
# Table 1: frame 980 kg at h = 0.35 m ahead of A, wheels 16 kg each at A (half track 0.35 m),
# wheel 4 24 kg at l = 0.7 m, k = 0.3 m; total 1036 kg.
C80 = dict(m1=980.0, m2=16.0, m4=24.0, h=0.35, l=0.70, l2=0.35, k=0.30, W=1036.0 * G)
# pioneer_2dx: body 7.4 kg at h = -0.03 m, wheels 0.6 kg each (half track 0.165 m), caster
# 0.4 kg at l = 0.2 m behind A, l1 = 0.2 m; total 9.0 kg.
P2DX = dict(m1=7.4, m2=0.6, m4=0.4, h=-0.03, l=0.20, l2=0.165, l1=0.20, W=9.0 * G)
# Static loads by hand (test_loads_static.py derives them): C80 N_2 = N_3 = 522 g / 2,
# N_4 = 514 g; Pioneer N_2 = N_3 = 3.745 g, N_4 = 1.51 g.
STATIC = {"three_wheel": np.array([261.0, 261.0, 514.0]) * G,
          "two_wheel": np.array([3.745, 3.745, 1.51]) * G}  # fmt: skip


def _with(robot, **values):
    return eqx.tree_at(lambda r: [getattr(r, k) for k in values], robot,
                       [jnp.asarray(v, dtype=float) for v in values.values()])  # fmt: skip


def _lumped_2z_friction(m, lam):
    """C80: the ground force on 2z (lambda_1, lambda_2) in the wheel's axes, by hand."""
    gamma = np.asarray(m.coord("gamma"))
    c, s = np.cos(gamma), np.sin(gamma)
    lam = np.asarray(lam)
    return np.stack([lam[:, 0] * c + lam[:, 1] * s, -lam[:, 0] * s + lam[:, 1] * c], -1)


# -- h_z = 0: the static model ---------------------------------------------------------------
def test_zero_height_is_the_static_model(paper_run):
    robot, m = paper_run
    L = loads_jit(robot, m)
    static = STATIC[robot.kind]
    # Measured: 0.0 (C80) and 1.9e-16 (Pioneer) relative for loads and limits; slip ratios
    # 5e-16 relative.
    assert_close(L.normal_load, np.broadcast_to(static, L.normal_load.shape), rtol=1e-12,
                 name=f"{robot.kind}: normal loads with h_z = 0", unit="N")  # fmt: skip
    mu = float(robot.mu)
    assert_close(L.friction_limit, mu * np.broadcast_to(static, L.normal_load.shape), rtol=1e-12,
                 name=f"{robot.kind}: friction limits with h_z = 0", unit="N")  # fmt: skip
    lam = np.asarray(L.lam)
    if robot.kind == "three_wheel":  # 2z's force by the differential, in halves across
        f2z = _lumped_2z_friction(m, lam)
        # each wheel's spin inertia: F_2,3 = F_c / 2 +- I_z2 l2 gamma'' / r^2 (C80 values)
        d = 2.8 * 0.35 * np.asarray(m.qdd[:, 2]) / 0.15**2
        expected = np.stack([np.hypot(0.5 * f2z[:, 0] + d, 0.5 * f2z[:, 1]),
                             np.hypot(0.5 * f2z[:, 0] - d, 0.5 * f2z[:, 1])], -1) / (
            mu * 261.0 * G)  # fmt: skip
    else:  # each wheel's own drive force, the axle's lateral force halved
        half = 0.5 * lam[:, 0]
        expected = np.stack([np.hypot(lam[:, 1], half), np.hypot(lam[:, 2], half)], -1) / (
            mu * 3.745 * G)  # fmt: skip
    assert_close(L.slip_ratio[:, :2], expected, rtol=1e-12, atol=1e-15,
                 name=f"{robot.kind}: slip ratios (2, 3) with h_z = 0", unit="1")  # fmt: skip
    # The base class's default hook (contact forces and static loads) gives the same.
    q, qd, qdd = m.q[100], m.qd[100], m.qdd[100]
    f_ref, n_ref = AbstractRobot.wheel_loads(robot, q, qd, qdd, L.lam[100])
    f, n = robot.wheel_loads(q, qd, qdd, L.lam[100])
    assert_close(f, f_ref, rtol=1e-12, atol=1e-12, name="friction vs the static hook", unit="N")
    assert_close(n, n_ref, rtol=1e-12, name="loads vs the static hook", unit="N")


def test_weight_balance_at_every_sample(paper_run):
    robot, m = paper_run
    L = loads_jit(_with(robot, h_z=0.8), m)
    W = (C80 if robot.kind == "three_wheel" else P2DX)["W"]
    total = np.sum(np.asarray(L.normal_load), axis=1)
    # Measured: 1.8e-16 (C80) and 1.6e-16 (Pioneer) relative.
    assert_close(total, W, rtol=1e-12, name=f"{robot.kind}: N_2 + N_3 + N_4 = M g", unit="N")
    moving = np.ptp(np.asarray(L.normal_load), axis=0)
    assert np.all(moving > 1e-3), f"{robot.kind}: loads should move with h_z = 0.8 m: {moving}"


def test_straight_line_acceleration_closed_form(paper_run):
    """0 < t < 5 s of the paper run: A accelerates at a = 0.5 / 5 = 0.1 m/s^2 along the first
    straight, E (and so the whole robot) still on it. Longitudinal transfer m1 a h_z / l:
    C80 from wheel 4 to the axle, Pioneer from the axle to the caster; N_2 = N_3."""
    robot, m = paper_run
    h_z, a = 0.6, 0.1
    L = loads_jit(_with(robot, h_z=h_z), m)
    sel = (np.asarray(m.t) > 0.05) & (np.asarray(m.t) < 4.95)
    N = np.asarray(L.normal_load)[sel]
    p = C80 if robot.kind == "three_wheel" else P2DX
    s = STATIC[robot.kind]
    sign = -1.0 if robot.kind == "three_wheel" else 1.0
    N_4 = s[2] + sign * p["m1"] * a * h_z / p["l"]
    axle = p["W"] - N_4
    # Measured: at most 2.0e-16 relative (both robots).
    assert_close(N[:, 2], N_4, rtol=1e-9, name=f"{robot.kind}: N_4 accelerating", unit="N")
    assert_close(N[:, 0] + N[:, 1], axle, rtol=1e-9, name=f"{robot.kind}: N_2 + N_3", unit="N")
    assert_close(N[:, 0], N[:, 1], rtol=1e-9, name=f"{robot.kind}: N_2 = N_3 on a straight",
                 unit="N")  # fmt: skip


R_CIRCLE, V_CIRCLE, HZ_CIRCLE = 2.0, 1.0, 0.5
TIGHT = nh.SolverSettings(rtol=1e-13, atol=1e-13)


@pytest.fixture(scope="module", params=["three_wheel", "two_wheel"])
def circle_loads(request):
    """Three full left circles of R = 2 m, 1 m/s after 1 s of acceleration; sampled where the
    transient has died out (measured: below 1e-15 of the loads from t = 24 s for the C80 and
    t = 4 s for the Pioneer; E leaves the circles at t = 38 s). Tight tolerances: at the
    preset 1e-10 the Pioneer's loads carry the solve's 1e-9."""
    robot = _with(nh.robot_preset(request.param), h_z=HZ_CIRCLE)
    sc = nh.Scenario(nh.Path([nh.Arc(R_CIRCLE, 2 * np.pi, "left")] * 3),
                     nh.KnotProfile([0.0, 1.0, 60.0], [0.0, V_CIRCLE, V_CIRCLE]))  # fmt: skip
    t = jnp.linspace(24.0, 32.0, 9)
    m = eqx.filter_jit(nh.simulate)(robot, sc, t, TIGHT)
    return robot, loads_jit(robot, m)


def test_steady_circle_closed_form(circle_loads):
    """a_x = -h gamma'^2, a_y = v gamma' at G; N_4 = static -+ m1 h gamma'^2 h_z / l
    (pitch; C80 +, Pioneer -, as a_x enters with the opposite sign), inner wheel 2 loses and
    outer wheel 3 gains m1 v gamma' h_z / (2 l2)."""
    robot, L = circle_loads
    R, v, h_z = R_CIRCLE, V_CIRCLE, HZ_CIRCLE
    if robot.kind == "three_wheel":
        p = C80
        phi = np.arcsin(p["l"] / np.sqrt(R**2 - p["k"] ** 2))
        gd = v * np.tan(phi) / p["l"]
        N_4 = STATIC["three_wheel"][2] + p["m1"] * p["h"] * gd**2 * h_z / p["l"]
    else:
        p = P2DX
        gd = v / np.sqrt(R**2 - p["l1"] ** 2)
        N_4 = STATIC["two_wheel"][2] - p["m1"] * p["h"] * gd**2 * h_z / p["l"]
    roll = p["m1"] * v * gd * h_z / (2 * p["l2"])
    expected = np.array([(p["W"] - N_4) / 2 - roll, (p["W"] - N_4) / 2 + roll, N_4])
    N = np.asarray(L.normal_load)
    # Measured: loads 1.5e-15 (C80) and 1.2e-14 (Pioneer) relative; the transfer itself
    # (757 N, 11.3 N) 8e-15 and 6e-14.
    assert_close(N, np.broadcast_to(expected, N.shape), rtol=1e-9,
                 name=f"{robot.kind}: loads on a steady circle", unit="N")  # fmt: skip
    assert_close(N[:, 1] - N[:, 0], 2 * roll, rtol=1e-9,
                 name=f"{robot.kind}: lateral transfer N_3 - N_2", unit="N")  # fmt: skip
    assert np.all(N[:, 0] < N[:, 1]), "the inner wheel 2 of a left turn carries less"


# -- gradients --------------------------------------------------------------------------------
def test_gradient_of_a_normal_load_matches_finite_differences(paper_run):
    """dN_i/dh_z and dN_i/dh at one sample on the arc A1 (t = 12 s), forward-mode autodiff
    against central differences."""
    robot, m = paper_run
    i = 1200
    q, qd, qdd = m.q[i], m.qd[i], m.qdd[i]
    lam = jnp.zeros(jax.eval_shape(robot.load_constraints, q).shape[0])

    def N(p):
        return _with(robot, h_z=p[0], h=p[1]).wheel_loads(q, qd, qdd, lam)[1]

    p0 = jnp.array([0.4, float(robot.h)])
    jac = jax.jacfwd(N)(p0)
    steps = 1e-4 * jnp.maximum(jnp.abs(p0), 0.1)
    fd = jnp.stack([(N(p0 + e * d) - N(p0 - e * d)) / (2 * d)
                    for e, d in zip(jnp.eye(2), steps, strict=True)], 1)  # fmt: skip
    # Measured: 7.5e-11 (C80) and 2.1e-10 (Pioneer) relative (N is affine in h_z, quadratic
    # in h).
    assert_close(jac, fd, rtol=1e-4, atol=1e-6 * float(jnp.max(jnp.abs(fd))),
                 name=f"{robot.kind}: d(N_2, N_3, N_4)/d(h_z, h)", unit="N/m")  # fmt: skip


@pytest.fixture(scope="module")
def tall_pioneer_run():
    """Summary of the Pioneer (mu = 0.8) on the paper path, speed scale c, on a fixed
    geometry (h_z needs no new solve), as a function of (h_z, c)."""
    robot = nh.pioneer_2dx(mu=0.8)
    sc0 = nh.paper_scenario()
    geometry = solve_path_geometry(robot, sc0.path, sc0.profile.distance(40.0), nh.PRECISE)

    @eqx.filter_jit
    def summary(h_z, c):
        sc = eqx.tree_at(lambda s: s.profile, sc0, nh.TimeScaledProfile(sc0.profile, c))
        t = jnp.linspace(0.0, sc.profile.duration, 201)
        return run_on_geometry(_with(robot, h_z=h_z), sc, geometry, t).summary

    return robot, summary


@pytest.mark.slow
def test_gradient_of_tip_margin_matches_finite_differences(tall_pioneer_run):
    """d(tip_margin)/d(h_z) of the run summary (forward mode through the whole evaluation)
    against central differences, at h_z = 1 m and speed scale 1.5."""
    _, summary = tall_pioneer_run
    f = lambda h_z: summary(h_z, jnp.asarray(1.5)).tip_margin
    h0 = jnp.asarray(1.0)
    value, grad = jax.jvp(f, (h0,), (jnp.ones(()),))
    d = 1e-4
    fd = (f(h0 + d) - f(h0 - d)) / (2 * d)
    # Measured: 6.3e-13 relative; d(tip margin)/d(h_z) = -0.7493 /m (tip margin 0.2507: the
    # caster, unloaded by braking; the margin is affine in h_z at its smallest sample).
    assert_close(grad, fd, rtol=1e-4, name="d(tip_margin)/d(h_z)", unit="1/m")
    assert float(grad) < 0.0 and 0.0 < float(value) < 1.0, (float(value), float(grad))


@pytest.fixture(scope="module")
def tall_c80_summary():
    """The C80 carrying a tall load (frame centre of gravity 1.5 m up) on a grippy floor
    (mu = 0.6), on the paper path at speed scale c: its summary as a function of the robot
    (its axle split) and c."""
    robot = nh.robocar_c80(h_z=1.5, mu=0.6)
    sc0 = nh.paper_scenario()
    geometry = solve_path_geometry(robot, sc0.path, sc0.profile.distance(40.0), nh.PRECISE)

    @eqx.filter_jit
    def summary(robot, c):
        sc = eqx.tree_at(lambda s: s.profile, sc0, nh.TimeScaledProfile(sc0.profile, c))
        t = jnp.linspace(0.0, sc.profile.duration, 201)
        return run_on_geometry(robot, sc, geometry, t).summary

    return robot, summary


@pytest.mark.slow
def test_tall_variant_slips_before_it_lifts_and_the_bound_tips_first(tall_c80_summary):
    """On the right arc A2 the inner wheel 3 unloads. Under the default split (the axle's
    lateral force in halves) the unloading wheel keeps half of it, so it slips before it
    lifts: at speed scale 1.8 (tip margin 0.030 > 0) wheel 3's slip ratio is above 1; at 2.0
    it has lifted (flagged, slip ratio inf). Under the optimistic bound (the split by the
    loads: wheels 2 and 3 share one slip ratio) tip is the nearer limit at 1.8 (peak slip
    ratio 0.346) and at 2.0 wheel 3 has lifted while no wheel has reached mu N (0.370)."""
    robot, summary = tall_c80_summary
    near, over = summary(robot, jnp.asarray(1.8)), summary(robot, jnp.asarray(2.0))
    for s in (near, over):
        assert int(s.status) == 0
    assert 0.0 < float(near.tip_margin) < 0.1
    assert float(near.peak_slip_ratio[1]) > 1.0, near.peak_slip_ratio
    out = _summary_outputs(robot, near, 1.0)
    assert int(out["first_limit"]) == 0 and int(out["lifted"]) == 0 and bool(out["slips"])
    assert float(over.tip_margin) < 0.0 and np.asarray(over.lifted).tolist() == [
        False, True, False]  # fmt: skip
    assert float(over.peak_slip_ratio[1]) == np.inf
    assert int(_summary_outputs(robot, over, 1.0)["lifted"]) == 1

    bound = nh.robocar_c80(h_z=1.5, mu=0.6, axle_share="optimistic_bound")
    near, over = summary(bound, jnp.asarray(1.8)), summary(bound, jnp.asarray(2.0))
    assert 0.0 < float(near.tip_margin) < 1.0 - float(jnp.max(near.peak_slip_ratio))
    out = _summary_outputs(bound, near, 1.0)
    assert int(out["first_limit"]) == 1 and int(out["lifted"]) == 0 and not bool(out["slips"])
    assert float(over.tip_margin) < 0.0, f"tip margin {float(over.tip_margin)} should be < 0"
    assert int(jnp.argmin(over.min_load_ratio)) == 1, "the inner wheel 3 of A2 lifts"
    out = _summary_outputs(bound, over, 1.0)
    assert int(out["first_limit"]) == 1 and int(out["lifted"]) == 1


# -- parameter, sweep axis -------------------------------------------------------------------
@pytest.mark.parametrize("make", [nh.robocar_c80, nh.pioneer_2dx])
def test_height_is_a_checked_dynamics_axis(make):
    robot, sc = make(), nh.paper_scenario()
    assert float(robot.h_z) == 0.0
    assert P.classify("robot.h_z", robot) == "dynamics"
    assert P.units("robot.h_z", robot, sc) == "m"
    P.check_values(robot, sc, {"robot.h_z": 0.7})
    with pytest.raises(ValueError, match=r"\.h_z must lie in \[0, inf\)"):
        P.check_values(robot, sc, {"robot.h_z": -0.1})
    with pytest.raises(ValueError, match=r"\.h_z must lie in \[0, inf\)"):
        make(h_z=-0.1)


@pytest.mark.parametrize("kind", ["three_wheel", "two_wheel"])
def test_loads_scale_with_the_speed_as_the_speed_family_assumes(kind):
    """The contracts `nonholo.run_scaled` builds on, at random states of a tall
    variant: the normal loads at rates c qd and accelerations c^2 qdd are static + c^2 (their
    value at (qd, qdd) - static) (`dynamic_normal_loads`), and the friction is linear in the
    multipliers under given loads (`friction_forces`)."""
    robot = nh.robocar_c80(h_z=0.5) if kind == "three_wheel" else nh.pioneer_2dx(h_z=0.1)
    nq = len(robot.coordinate_names)
    rng = np.random.default_rng(3)
    q, qd, qdd = (jnp.asarray(rng.normal(size=nq)) for _ in range(3))
    static = robot.normal_loads()
    at_1 = robot.dynamic_normal_loads(q, qd, qdd)
    assert np.max(np.abs(np.asarray(at_1 - static))) > 1e-3 * np.max(np.asarray(static))
    for c in (0.3, 1.7):
        at_c = robot.dynamic_normal_loads(q, c * qd, c**2 * qdd)
        assert_close(at_c, static + c**2 * (at_1 - static), rtol=1e-13, atol=0.0)
    nc = robot.load_constraints(q).shape[0]
    lam1, lam2 = (jnp.asarray(rng.normal(size=nc) * 100.0) for _ in range(2))
    qdd2 = jnp.asarray(rng.normal(size=nq))
    F = lambda lam, qdd: robot.friction_forces(q, qdd, lam, at_1)
    assert_close(F(2.0 * lam1 - 0.5 * lam2, 2.0 * qdd - 0.5 * qdd2),
                 2.0 * F(lam1, qdd) - 0.5 * F(lam2, qdd2), rtol=1e-13, atol=1e-12)  # fmt: skip
    # wheel_loads is friction_forces under the dynamic loads
    friction, normal = robot.wheel_loads(q, qd, qdd, lam1)
    assert_close(friction, F(lam1, qdd), rtol=0.0, atol=0.0)
    assert_close(normal, at_1, rtol=0.0, atol=0.0)


def test_without_load_transfer_wheels_2_and_3_peak_alike():
    """Under the optimistic split with h_z = 0, wheels 2 and 3 carry equal loads and forces:
    each searched on its own, their peaks agree (value, instant, component)."""
    robot = nh.robocar_c80(axle_share="optimistic_bound")
    scenario = nh.paper_scenario()
    t = jnp.linspace(0.0, scenario.profile.duration, 101)
    geometry = jax.jit(solve_path_geometry)(robot, scenario.path, scenario.profile.distance(
        t[-1]), nh.SolverSettings(1e-8, 1e-8))  # fmt: skip
    s = jax.jit(lambda r: run_on_geometry(r, scenario, geometry, t, polish=False).summary)(robot)
    ratio, when = np.asarray(s.peak_slip_ratio), np.asarray(s.peak_slip_time)
    assert abs(ratio[0] - ratio[1]) <= 1e-12 * ratio[0], ratio
    assert abs(when[0] - when[1]) <= 1e-9, when
    assert s.peak_slip_component[0] == s.peak_slip_component[1]
