"""Three-wheeled inverse dynamics: the autodiff engine against the closed reduced form,
energy balance, forward dynamics, the paper's motor torques and limits, gradients, vmap."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import nonholo as nh
from conftest import assert_close
from nonholo.lagrange import forward_dynamics
from nonholo.loads import loads

loads_jit = eqx.filter_jit(loads)


@pytest.fixture(scope="module")
def paper_loads(paper_three):
    return loads_jit(nh.robocar_c80(), paper_three)


@pytest.fixture(scope="module")
def paper_loads_two(paper_two):
    return loads_jit(nh.pioneer_2dx(), paper_two)


@pytest.fixture(scope="module", params=["three_wheel", "two_wheel"])
def run_and_loads(request, paper_three, paper_two, paper_loads, paper_loads_two):
    if request.param == "three_wheel":
        return nh.robocar_c80(), paper_three, paper_loads
    return nh.pioneer_2dx(), paper_two, paper_loads_two


def _closed_form(robot, m):
    """MODELS.md section 4, closed (reduced) form of M_n and M_s."""
    r, l, Iz2, Ix4 = robot.r, robot.l, robot.I_z2, robot.I_x4
    M, _, J = robot.mass_constants()
    phi, phid, phidd = m.coord("phi"), m.rate("phi"), m.accel("phi")
    psid, psidd = m.rate("psi"), m.accel("psi")
    c2 = jnp.cos(phi) ** 2
    tan = jnp.tan(phi)
    N2, N4 = robot.normal_loads()
    sgn = robot.smooth_sign
    M_n = ((M * r**2 + Iz2 * (2 + 1 / c2) + (J + Ix4) * r**2 * tan**2 / l**2) * psidd
           + ((J + Ix4) * r**2 / l**2 + Iz2) * psid * phid * tan / c2
           + Ix4 * (r / l) * tan * phidd
           + (N2 * sgn(psid) + N4 * sgn(m.rate("alpha_4")) / jnp.cos(phi)) * robot.f)  # fmt: skip
    M_s = Ix4 * (m.accel("gamma") + phidd) + robot.M_o * sgn(phid)
    return M_n, M_s


def test_engine_matches_closed_form(paper_three, paper_loads):
    M_n, M_s = _closed_form(nh.robocar_c80(), paper_three)
    scale_n = float(jnp.max(jnp.abs(M_n)))
    scale_s = float(jnp.max(jnp.abs(M_s)))
    assert_close(paper_loads.u[:, 0], M_n, rtol=1e-9, atol=1e-9 * scale_n, name="M_n", unit="N m")
    assert_close(paper_loads.u[:, 1], M_s, rtol=1e-9, atol=1e-9 * scale_s, name="M_s", unit="N m")


def test_energy_balance(run_and_loads):
    """Actuator power - dissipation = dT/dt (constraint forces do no work)."""
    robot, m, L = run_and_loads
    dTdt = jax.vmap(lambda q, qd, qdd: jax.jvp(robot.kinetic_energy, (q, qd), (qd, qdd))[1])(
        m.q, m.qd, m.qdd
    )
    passive = jax.vmap(robot.passive_forces)(m.q, m.qd)
    dissipation = -jnp.sum(passive * m.qd, axis=1)
    scale = float(jnp.max(jnp.abs(L.power)))
    assert_close(L.power - dissipation, dTdt, rtol=1e-6, atol=1e-9 * scale,
                 name=f"{robot.kind}: power balance", unit="W")  # fmt: skip


def test_forward_dynamics_returns_kinematic_accelerations(run_and_loads):
    robot, m, L = run_and_loads
    B = robot.actuation()
    qdd = jax.vmap(
        lambda q, qd, u: forward_dynamics(robot.kinetic_energy, robot.load_constraints,
                                          robot.passive_forces, B, q, qd, u)[0]
    )(m.q, m.qd, L.u)  # fmt: skip
    assert_close(qdd, m.qdd, atol=1e-9, rtol=1e-9,
                 name=f"{robot.kind}: forward-dynamics accelerations", unit="SI/s^2")  # fmt: skip


def _mean_between(L, t0, t1, i):
    sel = (L.t > t0) & (L.t < t1)
    return float(jnp.mean(L.u_motor[sel, i]))


@pytest.mark.parametrize(
    "t0, t1, paper, what",
    [
        (0.5, 4.5, 3.74, "accelerating 0 -> 0.5 m/s"),
        (5.2, 5.9, 3.39, "constant speed on S1"),
        (18.7, 21.3, 3.97, "accelerating 0.5 -> 1.0 m/s on S2"),
        (30.5, 37.0, 2.92, "braking on S3"),
    ],
)
def test_paper_motor_torques(paper_loads, t0, t1, paper, what):
    L = paper_loads
    value = _mean_between(L, t0, t1, 0)
    assert_close(value, paper, rtol=0.005, name=f"M_NS {what}", unit="N m")
    sel = (L.t > t0) & (L.t < t1)
    spread = float(jnp.ptp(L.u_motor[sel, 0]))
    if "S1" in what or "accelerating 0 ->" in what:
        assert spread < 1e-6, f"M_NS should be constant on a straight ({what}), spread {spread}"


def test_friction_limits(paper_loads):
    assert_close(paper_loads.friction_limit, [1024.2, 1008.5], atol=0.1,
                 name="friction limits mu N (2z, 4)", unit="N")  # fmt: skip


def test_straight_line_friction_is_longitudinal(paper_loads):
    L = paper_loads
    sel = (L.t > 5.2) & (L.t < 5.9)
    assert_close(L.friction[sel, :, 1], 0.0, atol=1e-8, name="transverse friction on S1",
                 unit="N")  # fmt: skip


@pytest.mark.parametrize("field", ["m1", "h", "r", "l"])
def test_gradient_of_peak_drive_torque(field):
    ts = jnp.linspace(0.0, 18.5, 371)

    def peak(value):
        robot = eqx.tree_at(lambda rb: getattr(rb, field), nh.robocar_c80(), value)
        m = nh.simulate(robot, nh.paper_scenario(), ts, nh.PRECISE)
        return jnp.max(loads(robot, m).u[:, 0])

    x0 = float(getattr(nh.robocar_c80(), field))
    f = jax.jit(peak)
    g = jax.grad(peak)(x0)
    h = 1e-4 * x0
    fd = (f(x0 + h) - f(x0 - h)) / (2 * h)
    assert_close(g, fd, rtol=1e-5, name=f"d peak(M_n) / d {field}", unit="N m per unit")


def test_vmap_over_parameters_without_recompilation():
    ts = jnp.linspace(0.0, 40.0, 201)

    @eqx.filter_jit
    @eqx.debug.assert_max_traces(max_traces=1)
    def peak_slip(m1, mu, R1):
        robot = nh.robocar_c80(m1=m1, mu=mu)
        m = nh.simulate(robot, nh.paper_scenario(R1=R1), ts, nh.PRECISE)
        return jnp.max(loads(robot, m).slip_ratio, axis=0)

    batched = jax.vmap(peak_slip)
    a = batched(jnp.array([900.0, 980.0]), jnp.array([0.2, 0.3]), jnp.array([2.0, 2.5]))
    b = batched(jnp.array([700.0, 1100.0]), jnp.array([0.4, 0.2]), jnp.array([3.0, 1.8]))
    assert a.shape == b.shape == (2, 2)
    assert bool(jnp.all(a[1] < a[0])), "higher friction coefficient, lower slip ratio"


# -- two-wheeled robot ------------------------------------------------------------------------
def test_two_wheel_straight_constant_speed_torques_equal_rolling_resistance(paper_loads_two):
    robot, L = nh.pioneer_2dx(), paper_loads_two
    N2, N3, N4 = robot.normal_loads()
    # Each wheel overcomes its own rolling moment and half the caster's rolling force.
    expected = N2 * robot.f + 0.5 * N4 * robot.f * robot.r / robot.r2
    sel = (L.t > 5.2) & (L.t < 5.9)
    for i, w in enumerate(("2", "3")):
        assert_close(L.u[sel, i], expected, rtol=1e-9, name=f"wheel {w} torque on S1",
                     unit="N m")  # fmt: skip


def test_two_wheel_steady_circle_transverse_forces_are_centripetal():
    robot = nh.pioneer_2dx()
    R, v = 2.0, 0.6
    path = nh.Path([nh.Line(0.5), nh.Arc(R, 1.9 * np.pi, "left"), nh.Arc(R, 1.9 * np.pi, "left")])
    t = jnp.linspace(0.0, 3.6 * np.pi * R / v, 1201)
    m = eqx.filter_jit(nh.simulate)(robot, nh.Scenario(path, nh.KnotProfile([0.0, 1e3], [v, v])),
                                    t, nh.PRECISE)  # fmt: skip
    L = loads_jit(robot, m)
    i = int(jnp.argmin(jnp.abs(m.s_E - (0.5 + 3.6 * np.pi * R))))
    beta = m.coord("beta")[i]
    # Body-lateral ground force: transverse forces of wheels 2, 3 plus the caster's rolling
    # force, which points along the caster (angle beta to the body axis).
    lateral = L.friction[i, 0, 1] + L.friction[i, 1, 1] + L.friction[i, 2, 0] * jnp.sin(beta)
    M, _, _ = robot.mass_constants()
    centripetal = M * v * m.rate("gamma")[i]
    assert_close(lateral, centripetal, rtol=1e-6, name="sum of transverse forces on a circle",
                 unit="N")  # fmt: skip
    assert_close(m.rate("gamma")[i], v * robot.steady_circle(R)["gamma_s"], rtol=1e-6,
                 name="steady frame rate", unit="rad/s")  # fmt: skip


def test_two_wheel_loads_vmap_over_mass():
    ts = jnp.linspace(0.0, 40.0, 101)

    def peak(m1):
        robot = nh.pioneer_2dx(m1=m1)
        return jnp.max(loads(robot, nh.simulate(robot, nh.paper_scenario(), ts, nh.PRECISE)).drive)

    out = jax.jit(jax.vmap(peak))(jnp.array([5.0, 7.4, 10.0]))
    assert bool(jnp.all(jnp.diff(out) > 0)), f"heavier body, larger peak drive torque: {out}"


@pytest.mark.parametrize(
    "make, match",
    [
        (
            lambda: nh.pioneer_2dx(h=0.1),
            r"TwoWheelRobot\.h must lie in \(-l \(1 \+ 2 m2 / m1\), m4 l / m1\)",
        ),
        (lambda: nh.pioneer_2dx(m1=-1.0), r"TwoWheelRobot\.m1 must lie in"),
        (lambda: nh.robocar_c80(sign_width=0.0), r"ThreeWheelRobot\.sign_width"),
    ],
)
def test_bad_dynamics_parameters_raise(make, match):
    with pytest.raises(ValueError, match=match):
        make()
