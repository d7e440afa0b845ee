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


# Table 1 (docs/models.md) worked out by hand, so that the closed-form reference does
# not go through `mass_constants` / `normal_loads` of the code under test.
R, L, I_Z2, I_X4, M_O, F_ROLL, W_SIGN = 0.15, 0.70, 2.8, 10.2, 40.36, 0.02, 1e-3
M_TOTAL = 1036.0  # m1 + 2 m2 + m4 = 980 + 32 + 24 kg
K_TOTAL = 359.8  # m1 h + m4 l = 980 * 0.35 + 24 * 0.7 = 343 + 16.8 kg m
# J = I_z1 + 2 I_x2 + 2 I_z2 (l2 / r)^2 + m1 h^2 + 2 m2 l2^2 + m4 l^2
#   = 108 + 12 + 5.6 * (7/3)^2 + 980 * 0.1225 + 32 * 0.1225 + 24 * 0.49
#   = 120 + 274.4 / 9 + 120.05 + 3.92 + 11.76 = 2575.97 / 9 = 286.2188... kg m^2
J_TOTAL = 2575.97 / 9.0
# h = l / 2: N_2z = (2 * 16 + 980 / 2) 9.81 = 522 * 9.81, N_4 = (24 + 980 / 2) 9.81 = 514 * 9.81
N_2Z, N_4 = 5120.82, 5042.34  # N


def test_mass_constants_and_loads_match_table1():
    robot = nh.robocar_c80()
    # Measured: M, K exact, J 2e-16 relative; N_2z 2e-16 relative.
    assert_close(robot.mass_constants(), [M_TOTAL, K_TOTAL, J_TOTAL], rtol=1e-14,
                 name="M, K, J of the kinetic energy", unit="kg, kg m, kg m^2")  # fmt: skip
    assert_close(robot.normal_loads(), [N_2Z / 2, N_2Z / 2, N_4], rtol=1e-14,
                 name="N_2 = N_3 = N_2z / 2, N_4", unit="N")  # fmt: skip


def _closed_form(m):
    """docs/models.md, closed (reduced) form of M_n and M_s, with Table 1's numbers."""
    phi, phid, phidd = m.coord("phi"), m.rate("phi"), m.accel("phi")
    psid, psidd = m.rate("psi"), m.accel("psi")
    c2 = jnp.cos(phi) ** 2
    tan = jnp.tan(phi)
    sgn = lambda x: jnp.tanh(x / W_SIGN)
    Jx = J_TOTAL + I_X4
    M_n = ((M_TOTAL * R**2 + I_Z2 * (2 + 1 / c2) + Jx * R**2 * tan**2 / L**2) * psidd
           + (Jx * R**2 / L**2 + I_Z2) * psid * phid * tan / c2
           + I_X4 * (R / L) * tan * phidd
           + (N_2Z * sgn(psid) + N_4 * sgn(m.rate("alpha_4")) / jnp.cos(phi)) * F_ROLL)  # fmt: skip
    M_s = I_X4 * (m.accel("gamma") + phidd) + M_O * sgn(phid)
    return M_n, M_s


def test_engine_matches_closed_form(paper_three, paper_loads):
    M_n, M_s = _closed_form(paper_three)
    scale_n = float(jnp.max(jnp.abs(M_n)))
    scale_s = float(jnp.max(jnp.abs(M_s)))
    # Measured: 4.8e-16 (M_n) and 5.5e-16 (M_s) of the peak.
    assert_close(paper_loads.u[:, 0], M_n, atol=2e-14 * scale_n, name="M_n", unit="N m")
    assert_close(paper_loads.u[:, 1], M_s, atol=2e-14 * scale_s, name="M_s", unit="N m")


def test_energy_balance(run_and_loads):
    """Actuator power - dissipation = dT/dt (constraint forces do no work)."""
    robot, m, L = run_and_loads
    dTdt = jax.vmap(lambda q, qd, qdd: jax.jvp(robot.kinetic_energy, (q, qd), (qd, qdd))[1])(
        m.q, m.qd, m.qdd
    )
    passive = jax.vmap(robot.passive_forces)(m.q, m.qd)
    dissipation = -jnp.sum(passive * m.qd, axis=1)
    scale = float(jnp.max(jnp.abs(L.power)))
    # Measured: 3.8e-16 (three-wheeled) and 3.7e-16 (two-wheeled) of the peak power.
    assert_close(L.power - dissipation, dTdt, atol=2e-14 * scale,
                 name=f"{robot.kind}: power balance", unit="W")  # fmt: skip


def test_forward_dynamics_returns_kinematic_accelerations(run_and_loads):
    robot, m, L = run_and_loads
    B = robot.actuation()
    qdd = jax.vmap(
        lambda q, qd, u: forward_dynamics(robot.kinetic_energy, robot.load_constraints,
                                          robot.passive_forces, B, q, qd, u)[0]
    )(m.q, m.qd, L.u)  # fmt: skip
    # Measured: 2.4e-14 (three-wheeled, on alpha4'' ~ 1.1 rad/s^2) and 4.4e-15 (two-wheeled).
    assert_close(qdd, m.qdd, atol=5e-13,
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
    if "S1" in what or "accelerating 0 ->" in what:  # measured spread: 0.0 N m
        assert spread < 1e-13, f"M_NS should be constant on a straight ({what}), spread {spread}"


def test_friction_limits(paper_loads):
    # The paper's 1024.2 N is the axle's (substitute wheel 2z): wheels 2 and 3 half each.
    assert_close(paper_loads.friction_limit, [512.1, 512.1, 1008.5], atol=0.05,
                 name="friction limits mu N (2, 3, 4)", unit="N")  # fmt: skip


def test_straight_line_friction_is_longitudinal(paper_loads):
    L = paper_loads
    sel = (L.t > 5.2) & (L.t < 5.9)
    # Measured: 0.0 N; the tolerance is ~50 ulp of the 866 N peak friction.
    assert_close(L.friction[sel, :, 1], 0.0, atol=1e-11, name="transverse friction on S1",
                 unit="N")  # fmt: skip


# -- the smooth sign of the resistances (sign_width w) -------------------------------------
@pytest.fixture(scope="module")
def paper_loads_narrow_sign(paper_three):
    """The paper run's loads with w = 1e-4 rad/s instead of the preset's 1e-3 (the motion
    does not depend on w: the kinematics are driftless)."""
    return loads_jit(nh.robocar_c80(sign_width=1e-4), paper_three)


def test_drive_and_friction_do_not_depend_on_sign_width(
    paper_three, paper_loads, paper_loads_narrow_sign
):
    """While the robot moves, M_n and every friction component are independent of w: the
    spins psi' = v / r and alpha4' >= v / r exceed 0.33 rad/s at v_A > 0.05 m/s, where
    tanh(psi' / w) = 1 to the last bit for both widths, and the steering resistance
    M_o sgn(phi') acts on phi alone (no constraint involves phi'), so it moves M_s only.
    Measured (w = 1e-3 -> 1e-4, 3,662 samples): both changes 0.0 (bitwise equal). Below
    v_A ~ 20 w r = 3 mm/s the rolling-resistance sign is not saturated (all v_A > 0:
    6.6e-4 N m on M_n, 2.2e-3 N on friction), so this fails if the threshold is dropped."""
    a, b = paper_loads, paper_loads_narrow_sign
    moving = np.asarray(paper_three.v_A) > 0.05
    scale_n = float(jnp.max(jnp.abs(a.u[:, 0])))  # 238.5 N m
    scale_f = float(jnp.max(jnp.abs(a.friction)))  # 865.7 N
    # Nothing to measure against (0.0): 1e-13 of the peak (~450 ulp) admits a reordering of
    # the linear solve; the smallest real w-dependence seen (6.6e-4 N m at v_A < 3 mm/s) is
    # 7 decades above it.
    assert_close(b.u[moving, 0], a.u[moving, 0], atol=1e-13 * scale_n,
                 name="M_n with w = 1e-4 vs 1e-3 rad/s while moving", unit="N m")  # fmt: skip
    assert_close(b.friction[moving], a.friction[moving], atol=1e-13 * scale_f,
                 name="friction with w = 1e-4 vs 1e-3 rad/s while moving", unit="N")  # fmt: skip


def test_steering_moment_depends_on_sign_width_only_where_phi_rate_is_small(
    paper_three, paper_loads, paper_loads_narrow_sign
):
    """Documents where M_s is regularisation-dependent. It changes by exactly
    M_o (tanh(phi' / w') - tanh(phi' / w)), so only where |phi'| < 3 w = 3e-3 rad/s by more
    than M_o (1 - tanh 3) = 0.1996 N m (measured outside: 0.1974 N m). Inside that set
    (after each arc phi' decays slowly: t = 19.1-22.4 s, 30.7-37.5 s) it changes by up to
    31.0 N m of the 52.1 N m peak (measured). On the paper run 1,617 of 3,662 moving
    samples have |phi'| < 3 w; 549 of them (on S1) have phi' = 0 exactly, where the
    regularised M_s is 0 for every w."""
    w, w_narrow = 1e-3, 1e-4
    phid = np.asarray(paper_three.rate("phi"))
    change = np.asarray(paper_loads_narrow_sign.u[:, 1] - paper_loads.u[:, 1])
    # Measured: 3.6e-14 N m.
    assert_close(change, M_O * (np.tanh(phid / w_narrow) - np.tanh(phid / w)), atol=1e-12,
                 name="change of M_s = M_o (tanh(phi'/w') - tanh(phi'/w))", unit="N m")  # fmt: skip
    slow = np.abs(phid) < 3 * w
    bound = M_O * (1.0 - np.tanh(3.0))
    worst_outside = float(np.max(np.abs(change[~slow])))
    assert worst_outside <= bound, (
        f"M_s [N m] changes by {worst_outside:.4g} where |phi'| >= 3 w; bound {bound:.4g}"
    )
    moving = np.asarray(paper_three.v_A) > 0.05
    worst_inside = float(np.max(np.abs(change[slow & moving])))
    assert worst_inside > 20.0, (
        f"M_s [N m] should depend on w where |phi'| < 3 w (measured 31.0), got {worst_inside}"
    )


# Central differences with step 1e-4 x0 against autodiff, measured relative differences:
# m1 3.1e-13 (peak M_n is linear in m1), h 8.2e-8 (roundoff: dM_n/dh is only 3.2e-3 N m/m),
# r 5.6e-9, l 5.6e-8 (truncation, ~ step^2). Tolerances ~30-60x those.
@pytest.mark.parametrize(
    "field, rtol",
    [("m1", 1e-11), pytest.param("h", 5e-6, marks=pytest.mark.heavy),
     pytest.param("r", 2e-7, marks=pytest.mark.heavy),
     pytest.param("l", 2e-6, marks=pytest.mark.heavy)],
)  # fmt: skip
def test_gradient_of_peak_drive_torque(field, rtol):
    ts = jnp.linspace(0.0, 18.5, 371)

    def peak(value):
        robot = eqx.tree_at(lambda rb: getattr(rb, field), nh.robocar_c80(), value)
        m = nh.simulate(robot, nh.paper_scenario(), ts, nh.PRECISE)
        return jnp.max(loads(robot, m).u[:, 0])

    x0 = float(getattr(nh.robocar_c80(), field))
    f = jax.jit(peak)
    g = jax.jit(jax.grad(peak))(x0)
    h = 1e-4 * x0
    fd = (f(x0 + h) - f(x0 - h)) / (2 * h)
    assert_close(g, fd, rtol=rtol, name=f"d peak(M_n) / d {field}", unit="N m per unit")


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
    assert a.shape == b.shape == (2, 3)  # runs x wheels 2, 3, 4
    assert bool(jnp.all(a[1] < a[0])), "higher friction coefficient, lower slip ratio"


# -- two-wheeled robot ------------------------------------------------------------------------
def test_two_wheel_straight_constant_speed_torques_equal_rolling_resistance(paper_loads_two):
    L = paper_loads_two
    # Each wheel overcomes its own rolling moment f N_2 and half the caster's rolling force
    # f N_4 / r2 at its radius r (r / r2 = 3): f (N_2 + 1.5 N_4) with pioneer_2dx's loads
    # N_2 = 36.73845 N, N_4 = 14.8131 N (tests/test_loads_static.py), f = 0.001 m:
    # 0.001 (36.73845 + 22.21965) = 0.0589581 N m.
    expected = 0.0589581
    sel = (L.t > 5.2) & (L.t < 5.9)
    for i, w in enumerate(("2", "3")):
        # Measured: 1.2e-16 relative (half an ulp); 1e-14 is ~45 ulp.
        assert_close(L.u[sel, i], expected, rtol=1e-14, name=f"wheel {w} torque on S1",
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
    # Measured: 1.8e-10 (lateral force) and 1.0e-9 (frame rate) relative, the distance from
    # the steady state after 3.6 pi R of travel.
    assert_close(lateral, centripetal, rtol=1e-8, name="sum of transverse forces on a circle",
                 unit="N")  # fmt: skip
    assert_close(m.rate("gamma")[i], v * robot.steady_circle(R)["gamma_s"], rtol=5e-8,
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
