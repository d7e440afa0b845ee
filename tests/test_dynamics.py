"""Inverse dynamics of both robots: the autodiff engine against the closed reduced form, a
Newton-Euler balance of the ground forces written out here, forward dynamics against closed
forms, the paper's motor torques, friction peaks and limits, gradients, vmap."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import nonholo as nh
from conftest import assert_close
from nonholo._model.dynamics import forward_dynamics
from nonholo._model.loads import loads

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


# -- Newton-Euler, written out here (not through the robot's kinetic energy) ---------------
# Static loads by hand (Table 1 above; pioneer_2dx's docstring): N_2z = N_2 + N_3 and N_4.
STATIC_LOADS = {"three_wheel": (N_2Z, N_4), "two_wheel": (2 * 36.73845, 14.8131)}


def _rigid_bodies(robot):
    """Point masses ``(m, a, b)`` at ``A + a e(gamma) + b n(gamma)`` (n: 90 deg left of e), and
    the yaw inertias ``(I, j)`` turning at gamma' (j None) or at gamma' + q_j' (a steered or
    swivelling assembly), of each robot as docs/models.md lays it out. Three-wheeled: frame m1
    at h, driving wheels m2 at +-l2, wheel 4 with wheel 5 m4 at S (l ahead), I_z1 + 2 I_x2
    with the frame, I_x4 at gamma' + phi'. The differential gives wheels 2 and 3 equal halves
    of M_n while they spin at psi -+ (l2 / r) gamma', so their circumferential forces differ by
    2 I_z2 l2 gamma'' / r^2: a yaw moment -2 I_z2 (l2 / r)^2 gamma'' that the substitute wheel's
    force at A does not carry, counted here as a yaw inertia. Two-wheeled: body m1 at h, wheels
    m2 at +-l2, caster m4 at C (l behind), I_z1 + 2 I_x2, I_x4 at gamma' + beta'."""
    if robot.kind == "three_wheel":
        masses = [(robot.m1, robot.h, 0.0), (robot.m2, 0.0, robot.l2),
                  (robot.m2, 0.0, -robot.l2), (robot.m4, robot.l, 0.0)]  # fmt: skip
        yaw = [(robot.I_z1 + 2 * robot.I_x2 + 2 * robot.I_z2 * (robot.l2 / robot.r) ** 2, None),
               (robot.I_x4, 5)]  # fmt: skip
    else:
        masses = [(robot.m1, robot.h, 0.0), (robot.m2, 0.0, robot.l2),
                  (robot.m2, 0.0, -robot.l2), (robot.m4, -robot.l, 0.0)]  # fmt: skip
        yaw = [(robot.I_z1 + 2 * robot.I_x2, None), (robot.I_x4, 5)]
    return masses, yaw


def _ground_forces(robot, q, lam):
    """Each ground force on the robot (world frame) with its point's offset (a, b) from A:
    three-wheeled, the substitute wheel 2z's (lambda1, lambda2) at A and wheel 4's
    (lambda3, lambda4) at S; two-wheeled, the axle's lateral lambda1 n at A, lambda2 e and
    lambda3 e at wheels 2 and 3 (+-l2), the caster's rolling force lambda4 e(gamma + beta)
    at C (the free caster carries no lateral force)."""
    gamma = q[:, 2]
    e = np.stack([np.cos(gamma), np.sin(gamma)], -1)
    n = np.stack([-np.sin(gamma), np.cos(gamma)], -1)
    if robot.kind == "three_wheel":
        return [(lam[:, 0:2], 0.0, 0.0), (lam[:, 2:4], float(robot.l), 0.0)]
    beta = q[:, 5]
    e_c = np.stack([np.cos(gamma + beta), np.sin(gamma + beta)], -1)
    l, l2 = float(robot.l), float(robot.l2)
    return [(lam[:, :1] * n, 0.0, 0.0), (lam[:, 1:2] * e, 0.0, l2), (lam[:, 2:3] * e, 0.0, -l2),
            (lam[:, 3:4] * e_c, -l, 0.0)]  # fmt: skip


def test_ground_forces_balance_the_bodies_accelerations(run_and_loads):
    """Newton-Euler for the whole robot along the paper run, from the kinematic motion
    (q, q', q'') and the multipliers, with the bodies laid out in `_rigid_bodies` (not through
    `kinetic_energy`): the ground forces sum to the masses times their accelerations, their
    moment about A (a fixed point where A is) equals the rate of the angular momentum about it
    (drive, steering and swivel moments act between the robot's own bodies and cancel;
    rolling resistance is a moment about a wheel's spin axis and has no yaw part), and
    wheel 4's spin: its ground force's circumferential part times its radius balances its
    spin inertia and its rolling resistance, r F = -I alpha4'' - f N_4 tanh(alpha4' / w)."""
    robot, m, L = run_and_loads
    q, qd, qdd = (np.asarray(x) for x in (m.q, m.qd, m.qdd))
    lam = np.asarray(L.lam)
    gamma, gd, gdd = q[:, 2], qd[:, 2], qdd[:, 2]
    e = np.stack([np.cos(gamma), np.sin(gamma)], -1)
    n = np.stack([-np.sin(gamma), np.cos(gamma)], -1)
    cross = lambda u, v: u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0]
    masses, yaw = _rigid_bodies(robot)
    momentum_rate, moment_rate = 0.0, 0.0
    for mass, a, b in masses:
        mass, a, b = float(mass), float(a), float(b)
        rho = a * e + b * n
        acc = (qdd[:, :2] + a * (gdd[:, None] * n - gd[:, None] ** 2 * e)
               - b * (gdd[:, None] * e + gd[:, None] ** 2 * n))  # fmt: skip
        momentum_rate = momentum_rate + mass * acc
        moment_rate = moment_rate + mass * cross(rho, acc)
    for inertia, j in yaw:
        moment_rate = moment_rate + float(inertia) * (gdd + (0.0 if j is None else qdd[:, j]))
    total, moment = 0.0, 0.0
    for force, a, b in _ground_forces(robot, q, lam):
        total = total + force
        moment = moment + cross(a * e + b * n, force)
    scale_f = float(np.max(np.linalg.norm(total, axis=1)))
    scale_m = float(np.max(np.abs(moment)))
    # Measured: 3.2e-16 (three-wheeled, of 359 N) and 3.8e-16 (two-wheeled, of 3.5 N) of the
    # peak force; 6.8e-16 and 3.1e-16 of the peak moment. Without the differential's term in
    # `_rigid_bodies` the C80's moment is off by 30.5 gamma'' N m.
    assert_close(total, momentum_rate, atol=2e-14 * scale_f,
                 name=f"{robot.kind}: sum of ground forces - sum of m a", unit="N")  # fmt: skip
    assert_close(moment, moment_rate, atol=2e-14 * scale_m,
                 name=f"{robot.kind}: yaw moment about A - rate of angular momentum",
                 unit="N m")  # fmt: skip
    # wheel 4's spin (coordinate alpha_4: index 3 of the C80's q, 6 of the Pioneer's)
    if robot.kind == "three_wheel":
        i4, radius, spin_inertia = 3, float(robot.r), float(robot.I_z2)
        heading = gamma + q[:, 5]
        long4 = lam[:, 2] * np.cos(heading) + lam[:, 3] * np.sin(heading)
    else:
        i4, radius, spin_inertia = 6, float(robot.r2), float(robot.I_z4)
        long4 = lam[:, 3]
    rolling = float(robot.f) * STATIC_LOADS[robot.kind][1] * np.tanh(qd[:, i4] / W_SIGN)
    spin = -spin_inertia * qdd[:, i4] - rolling
    # Measured: 4.1e-16 (three-wheeled) and 2.3e-16 (two-wheeled) of the peak r F.
    assert_close(radius * long4, spin, atol=2e-14 * float(np.max(np.abs(spin))),
                 name=f"{robot.kind}: spin balance of wheel 4", unit="N m")  # fmt: skip


def test_forward_dynamics_under_the_closed_form_moments_gives_the_kinematic_accelerations(
    paper_three,
):
    """The forward dynamics (`nonholo._model.dynamics.forward_dynamics`), driven by the moments of
    the closed reduced form (`_closed_form`, docs/models.md, written out in this file), gives
    back the accelerations of the kinematics along the whole paper run."""
    robot, m = nh.robocar_c80(), paper_three
    M_n, M_s = _closed_form(m)
    u = jnp.stack([M_n, M_s], axis=1)
    B = robot.actuation()
    qdd = jax.vmap(
        lambda q, qd, u: forward_dynamics(robot.kinetic_energy, robot.load_constraints,
                                          robot.passive_forces, B, q, qd, u)[0]
    )(m.q, m.qd, u)  # fmt: skip
    # Measured: 2.4e-14 (on alpha4'' ~ 1.2 rad/s^2).
    assert_close(qdd, m.qdd, atol=5e-13, name="forward-dynamics accelerations",
                 unit="SI/s^2")  # fmt: skip


@pytest.mark.parametrize("kind", ["three_wheel", "two_wheel"])
def test_forward_dynamics_on_a_straight_is_the_closed_form(kind):
    """Any drive moment, on a straight (phi = 0 or beta = 0, no turning, heading 0.4 rad,
    0.6 m/s): the robot accelerates as one body with its wheels' spin inertias,
    (M + sum I / r_i^2) a = (drive - rolling resistances) / r, and does not turn. C80 (M_n,
    M_s = 0): (M r^2 + 3 I_z2) psi'' = M_n - f (N_2z + N_4) (every spin psi' = alpha4' =
    v / r). Pioneer (tau on each wheel, tau_beta = 0): (M + 2 I_z2 / r^2 + I_z4 / r2^2) a =
    2 (tau - f N_2) / r - f N_4 / r2. Each ground force then has no transverse part and its
    circumferential part balances its wheel's spin."""
    robot = nh.robot_preset(kind)
    gamma, v = 0.4, 0.6
    c, s = np.cos(gamma), np.sin(gamma)
    M = M_TOTAL if kind == "three_wheel" else 9.0  # kg, Table 1 / pioneer_2dx
    f = float(robot.f)
    sat = lambda x: np.tanh(x / W_SIGN)
    if kind == "three_wheel":
        r, Iz, drive = R, I_Z2, 150.0  # M_n (N m)
        N2z, N4 = N_2Z, N_4
        spin = v / r
        psidd = (drive - f * (N2z * sat(spin) + N4 * sat(spin))) / (M * r**2 + 3 * Iz)
        q = jnp.array([1.0, 2.0, gamma, 0.3, 0.7, 0.0])
        qd = jnp.array([v * c, v * s, 0.0, spin, spin, 0.0])
        u = jnp.array([drive, 0.0])
        a = r * psidd
        want = np.array([a * c, a * s, 0.0, psidd, psidd, 0.0])
        # ground forces (world): 2z's r F = M_n - 2 I_z2 psi'' - f N_2z, wheel 4's
        # r F = -I_z2 psi'' - f N_4, both along e(gamma)
        F2z = (drive - 2 * Iz * psidd - f * N2z * sat(spin)) / r
        F4 = (-Iz * psidd - f * N4 * sat(spin)) / r
        want_lam = np.array([F2z * c, F2z * s, F4 * c, F4 * s])
    else:
        r, r2, Iz, Iz4 = (float(x) for x in (robot.r, robot.r2, robot.I_z2, robot.I_z4))
        drive = 0.05  # tau on each wheel (N m)
        N2, N4 = STATIC_LOADS[kind][0] / 2, STATIC_LOADS[kind][1]
        a = ((2 * (drive - f * N2 * sat(v / r)) / r - f * N4 * sat(v / r2) / r2)
             / (M + 2 * Iz / r**2 + Iz4 / r2**2))  # fmt: skip
        q = jnp.array([1.0, 2.0, gamma, 0.3, 0.5, 0.0, 0.7])
        qd = jnp.array([v * c, v * s, 0.0, v / r, v / r, 0.0, v / r2])
        u = jnp.array([drive, drive, 0.0])
        want = np.array([a * c, a * s, 0.0, a / r, a / r, 0.0, a / r2])
        # axle lateral 0; wheels 2, 3: r F = tau - I_z2 a / r - f N_2; caster r2 F = ...
        Fw = (drive - Iz * a / r - f * N2 * sat(v / r)) / r
        F4 = (-Iz4 * a / r2 - f * N4 * sat(v / r2)) / r2
        want_lam = np.array([0.0, Fw, Fw, F4])
    qdd, lam, _ = eqx.filter_jit(forward_dynamics)(
        robot.kinetic_energy, robot.load_constraints, robot.passive_forces, robot.actuation(),
        q, qd, u)  # fmt: skip
    # Measured, of the largest value: accelerations 1.6e-15 (C80) and 6.8e-16 (Pioneer),
    # ground forces 2.9e-16 and 2.1e-16.
    assert_close(qdd, want, atol=2e-14 * float(np.max(np.abs(want))),
                 name=f"{kind}: accelerations on a straight", unit="SI/s^2")  # fmt: skip
    assert_close(lam, want_lam, atol=2e-14 * float(np.max(np.abs(want_lam))),
                 name=f"{kind}: ground forces on a straight", unit="N")  # fmt: skip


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


def test_paper_motor_torque_at_rest(paper_loads):
    """docs/models.md (what differs): at rest the smooth sign turns the rolling resistance off,
    so the first sample's M_NS (t = 0, accelerating at 0.1 m/s^2 on S1) is the inertial part alone,
    (M r^2 + 3 I_z2) (a / r) / i_N = 31.71 * (0.1 / 0.15) / 60 = 0.352333 N m, and M_NS is 0
    after the stop (t > 37.5 s)."""
    L = paper_loads
    # Measured: 0.0 (bit for bit; 1e-14 admits a reordering), and exactly 0.0 after the stop.
    assert_close(L.u_motor[0, 0], (M_TOTAL * R**2 + 3 * I_Z2) * (0.1 / R) / 60.0, rtol=1e-14,
                 name="M_NS in the first sample", unit="N m")  # fmt: skip
    assert_close(L.u_motor[np.asarray(L.t) > 37.5 + 1e-9, 0], 0.0, atol=0.0,
                 name="M_NS after the stop", unit="N m")  # fmt: skip


def test_friction_limits(paper_loads):
    # The paper's 1024.2 N is the axle's (substitute wheel 2z): wheels 2 and 3 half each.
    assert_close(paper_loads.friction_limit, [512.1, 512.1, 1008.5], atol=0.05,
                 name="friction limits mu N (2, 3, 4)", unit="N")  # fmt: skip


def test_paper_peak_friction_of_2z_and_wheel_4(paper_loads):
    """docs/models.md (agreement with the paper): the peak ground force is 866 N on
    the substitute wheel 2z (wheels 2 and 3 together: |(lambda1, lambda2)|, whatever their
    split) and 755 N on wheel 4, against the paper's 971 N and 808 N. Measured: 865.727 N
    (at t = 18.5 s) and 755.242 N (t = 26.99 s); the tolerance is the printed digits'."""
    lam = np.asarray(paper_loads.lam)
    assert_close(np.max(np.hypot(lam[:, 0], lam[:, 1])), 866.0, atol=0.5,
                 name="peak |F_2z| on the paper run", unit="N")  # fmt: skip
    assert_close(np.max(np.hypot(lam[:, 2], lam[:, 3])), 755.0, atol=0.5,
                 name="peak |F_4| on the paper run", unit="N")  # fmt: skip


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


def test_paper_run_shares_of_regularised_samples(paper_three, paper_loads):
    """docs/models.md (the smooth sign): of the paper run's moving samples
    (v_A > 0, dt = 10 ms), about 29% have 0 < |phi'| < 3 w, and about 45% are flagged
    `sign_regularised`: those and the samples with phi' = 0 (on the first straight; every
    sample flagged for psi' or alpha4' has |phi'| < 3 w too). Measured: 1,105 and 1,704 of
    3,749 (29.47% and 45.45%); held to the printed percentage within one point."""
    moving = np.asarray(paper_three.v_A) > 0
    phid = np.abs(np.asarray(paper_three.rate("phi")))[moving]
    band = float(np.mean((phid > 0) & (phid < 3 * W_SIGN)))
    flagged = float(np.mean(np.asarray(paper_loads.regularised)[moving]))
    assert_close(band, 0.29, atol=0.01, name="share with 0 < |phi'| < 3 w", unit="1")
    assert_close(flagged, 0.45, atol=0.01, name="share flagged sign_regularised", unit="1")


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
