r"""Three-wheeled robot (Robocar C80): rear differential drive, front steered wheel.

Geometry (docs/models.md): A is the midpoint of the rear driving axle (wheels 2 left,
3 right), $\gamma$ the frame yaw; the steering axis and the centre of the steered ("torsion")
wheel 4 are at $S = A + l\,e(\gamma)$; the steering angle is $\varphi$; the sensor point
$E = S + k\,e(\gamma + \varphi)$ rides on the steering assembly and follows the guide path.

Generalised coordinates (docs/models.md), units m and rad:
$q = [x_A, y_A, \gamma, \alpha_4, \psi, \varphi]$, with $\psi$ the spin of the substitute
wheel 2z at A ($\alpha_{2,3} = \psi \mp (l_2/r)\gamma$) and $\alpha_4$ the spin of wheel 4.

No-slip (Pfaffian) constraints $A(q)\dot q = 0$:

    x' - r psi' cos(gamma) = 0,           y' - r psi' sin(gamma) = 0
    x' - l gamma' sin(gamma) - r alpha4' cos(gamma + phi) = 0
    y' + l gamma' cos(gamma) - r alpha4' sin(gamma + phi) = 0

Kinematics per metre travelled by A, with $\delta = \theta_p(s) - \gamma - \varphi$:

    dgamma/dsigma = tan(phi) / l
    ds/dsigma     = 1 / (cos(phi) cos(delta))
    dphi/dsigma   = tan(delta) / (k cos(phi)) - tan(phi) / l

Geometry state ``y = [s_E, x_A, y_A, gamma, alpha4, psi, phi]``.
"""

from __future__ import annotations

from typing import ClassVar

import equinox as eqx
import jax.numpy as jnp

from ..._checks import as_float, check_value, concrete
from ..._types import Array
from ..paths import Path
from .base import (
    SINGULAR_COS,
    AbstractRobot,
    Actuator,
    Coordinate,
    Part,
    axle_share_field,
    body_axes_acceleration,
    check_axle_share,
    e,
    make_preset,
)


def _f():
    return eqx.field(converter=as_float)


class ThreeWheelRobot(AbstractRobot):
    """Parameters of the three-wheeled robot (SI units; Table 1, docs/models.md, for
    ``robocar_c80``).

    - `l`: rear axle A -> steering axis / centre of wheel 4 (m)
    - `h`: A -> centre of gravity of the frame (m) (the paper's l1 in eq. 6)
    - `h_z`: height of the frame's centre of gravity above the ground (m); moves the normal
      loads with the accelerations (load transfer, `dynamic_normal_loads`); 0 in the preset,
      which keeps the static loads of the planar model
    - `l2`: A -> contact point of a driving wheel, half track (m) (the paper's b)
    - `k`: centre of wheel 4 -> sensor point E (m) (the paper's l3)
    - `r`: radius of all wheels (m)
    - `m1`, `m2`, `m4`: frame; each driving wheel; wheel 4 with steering wheel 5 (kg)
    - `I_x2`: driving wheel about the vertical axis (kg m^2)
    - `I_x4`: wheel 4 + steering wheel 5 about the steering axis (kg m^2)
    - `I_z1`: frame yaw inertia (kg m^2)
    - `I_z2`: spin inertia of wheels 2, 3 and 4 (kg m^2)
    - `M_o`: steering resistance moment, opposes dphi/dt (N m)
    - `f`: rolling-resistance lever arm, moment f N per wheel (m)
    - `mu`: sliding friction coefficient (-)
    - `i_N`, `i_s`: gear ratios of drive and steering motors (-)
    - `g`: gravitational acceleration (m/s^2)
    - `sign_width`: width of the smooth sign tanh(x / width) used for the resistances that
      oppose motion (steering resistance on phi', rolling resistance on the spins) (rad/s);
      keeps the loads differentiable; 1e-3 rad/s in the preset
    - `axle_share`: how the rear axle's force is shared between wheels 2 and 3
      (`robots.base.AXLE_SHARES`): ``"equal"`` (default: the differential's equal
      drive moments, the lateral force in halves; `friction_forces`) or
      ``"optimistic_bound"`` (in proportion to the loads: an upper bound on slip-safe speeds)
    """

    l: Array = _f()
    h: Array = _f()
    h_z: Array = _f()
    l2: Array = _f()
    k: Array = _f()
    r: Array = _f()
    m1: Array = _f()
    m2: Array = _f()
    m4: Array = _f()
    I_x2: Array = _f()
    I_x4: Array = _f()
    I_z1: Array = _f()
    I_z2: Array = _f()
    M_o: Array = _f()
    f: Array = _f()
    mu: Array = _f()
    i_N: Array = _f()
    i_s: Array = _f()
    g: Array = _f()
    sign_width: Array = _f()
    axle_share: str = axle_share_field()

    kind: ClassVar[str] = "three_wheel"
    state_names: ClassVar[tuple[str, ...]] = ("s_E", "x_A", "y_A", "gamma", "alpha_4", "psi", "phi")
    coordinate_parts: ClassVar[tuple[Coordinate, ...]] = (
        Coordinate("x_A", "m", "x of the axle midpoint A"),
        Coordinate("y_A", "m", "y of the axle midpoint A"),
        Coordinate("gamma", "rad", "frame yaw", report=True),
        Coordinate("alpha_4", "rad", "spin angle of wheel 4"),
        Coordinate("psi", "rad", "spin angle of the substitute wheel 2z at A"),
        Coordinate("phi", "rad", "steering angle of wheel 4", report=True),
    )
    wheels: ClassVar[tuple[Part, ...]] = (
        Part("2", "driven wheel 2 (left)"),
        Part("3", "driven wheel 3 (right)"),
        Part("4", "steered wheel 4"),
    )
    point_parts: ClassVar[tuple[Part, ...]] = (
        Part("A", "axle midpoint A"),
        Part("E", "sensor point E"),
        Part("4", "centre of the steered wheel 4"),
    )
    smooth_sign_coordinates: ClassVar[tuple[str, ...]] = ("alpha_4", "psi", "phi")
    kinematics_panels: ClassVar[tuple[tuple[tuple[str, ...], str], ...]] = (
        (("omega_2", "omega_3", "omega_4"), "wheel speed [rad/s]"),
        (("gamma_dot",), "frame rate [rad/s]"),
        (("phi",), "steering angle [rad]"),
        (("phi_dot",), "steering rate [rad/s]"),
        (("v_A",), "v_A [m/s]"),
    )
    kinematic_fields: ClassVar[tuple[str, ...]] = ("l", "k", "r")
    positive_fields: ClassVar[tuple[str, ...]] = (
        "l", "l2", "k", "r", "m1", "m2", "m4", "I_x2", "I_x4", "I_z1", "I_z2",
        "mu", "i_N", "i_s", "g", "sign_width",
    )  # fmt: skip

    def __check_init__(self):
        check_axle_share("ThreeWheelRobot", self.axle_share)
        check_value("ThreeWheelRobot", "M_o", self.M_o, low=0.0, low_open=False)
        check_value("ThreeWheelRobot", "f", self.f, low=0.0, low_open=False)
        check_value("ThreeWheelRobot", "h_z", self.h_z, low=0.0, low_open=False)
        check_value("ThreeWheelRobot", "h", self.h)  # finite; its range follows
        # h is not in `positive_fields`: h <= 0 (centre of gravity on or just behind the axle)
        # is a valid design as long as the robot's centre of gravity stays inside the support,
        # i.e. both static loads of `normal_loads` are positive:
        #   N_4 > 0  <=>  m4 l + m1 h > 0,   N_2z > 0  <=>  (m1 + 2 m2) l - m1 h > 0.
        vals = [concrete(x) for x in (self.h, self.l, self.m1, self.m2, self.m4)]
        if any(v is None or v.ndim for v in vals):  # traced or batched: no check
            return
        h, l, m1, m2, m4 = (float(v) for v in vals)
        if not (l > 0 and m1 > 0 and m2 > 0 and m4 > 0):
            return  # AbstractRobot.__check_init__ (runs after this one) names the bad value
        low, high = -m4 * l / m1, l * (1.0 + 2.0 * m2 / m1)
        if not low < h < high:
            raise ValueError(
                f"ThreeWheelRobot.h must lie in (-m4 l / m1, l (1 + 2 m2 / m1)) = "
                f"({low:g}, {high:g}) m (the centre of gravity between the rear axle and "
                f"wheel 4, or a static normal load is <= 0 and the robot tips), got {h:g}"
            )

    # -- kinematics --------------------------------------------------------------------------
    def initial_state(self, path: Path, s0) -> Array:
        s0 = as_float(s0)
        theta = path.heading(s0)
        p_A = path.position(s0) - (self.l + self.k) * e(theta)
        zero = jnp.zeros_like(theta)
        return jnp.stack([s0, p_A[0], p_A[1], theta, zero, zero, zero])

    def geometry_rhs(self, y: Array, theta_p: Array) -> Array:
        s, gamma, phi = y[0], y[3], y[6]
        delta = theta_p - gamma - phi
        cos_phi = jnp.cos(phi)
        tan_phi = jnp.tan(phi)
        gamma_s = tan_phi / self.l
        return jnp.stack(
            [
                1.0 / (cos_phi * jnp.cos(delta)),
                jnp.cos(gamma),
                jnp.sin(gamma),
                gamma_s,
                1.0 / (self.r * cos_phi),
                1.0 / self.r + jnp.zeros_like(s),
                jnp.tan(delta) / (self.k * cos_phi) - gamma_s,
            ]
        )

    def kinematic_margin(self, y: Array, theta_p: Array) -> Array:
        """min(cos phi, cos delta) - sin 3 deg: the rates divide by both cosines."""
        phi = y[6]
        delta = theta_p - y[3] - phi
        return jnp.minimum(jnp.cos(phi), jnp.cos(delta)) - SINGULAR_COS

    def coordinates(self, y: Array, theta_p: Array) -> Array:
        del theta_p
        return y[1:]

    def wheel_speeds(self, q: Array, qd: Array) -> Array:
        gamma_d, alpha4_d, psi_d = qd[2], qd[3], qd[4]
        ratio = self.l2 / self.r
        return jnp.stack([psi_d - ratio * gamma_d, psi_d + ratio * gamma_d, alpha4_d])

    def points(self, q: Array) -> dict[str, Array]:
        p_A = q[0:2]
        gamma, phi = q[2], q[5]
        p_S = p_A + self.l * e(gamma)
        return {"A": p_A, "E": p_S + self.k * e(gamma + phi), "4": p_S}

    def constraints(self, q: Array) -> Array:
        gamma, phi = q[2], q[5]
        c, s = jnp.cos(gamma), jnp.sin(gamma)
        cp, sp = jnp.cos(gamma + phi), jnp.sin(gamma + phi)
        z = jnp.zeros_like(gamma)
        one = jnp.ones_like(gamma)
        r, l = self.r, self.l
        return jnp.stack(
            [
                jnp.stack([one, z, z, z, -r * c, z]),
                jnp.stack([z, one, z, z, -r * s, z]),
                jnp.stack([one, z, -l * s, -r * cp, z, z]),
                jnp.stack([z, one, l * c, -r * sp, z, z]),
            ]
        )

    # -- dynamics (docs/models.md) -------------------------------------------------------
    actuators: ClassVar[tuple[Actuator, ...]] = (
        Actuator("M_n", "drive_torque", "drive_motor_torque", "drive moment M_n on psi"),
        Actuator("M_s", "steer_torque", "steer_motor_torque", "steering moment M_s on phi"),
    )
    #: The physical wheels. The planar dynamics lumps wheels 2 and 3 into the substitute
    #: wheel 2z at A (multipliers lambda1, lambda2); `friction_forces` shares its force
    #: between them by `axle_share`.
    contacts: ClassVar[tuple[Part, ...]] = (
        Part("2", "driven wheel 2 (left)"),
        Part("3", "driven wheel 3 (right)"),
        Part("4", "steered wheel 4"),
    )

    def mass_constants(self):
        """M, K, J of the kinetic energy (kg, kg m, kg m^2)."""
        M = self.m1 + 2 * self.m2 + self.m4
        K = self.m1 * self.h + self.m4 * self.l
        J = (self.I_z1 + 2 * self.I_x2 + 2 * self.I_z2 * (self.l2 / self.r) ** 2
             + self.m1 * self.h**2 + 2 * self.m2 * self.l2**2 + self.m4 * self.l**2)  # fmt: skip
        return M, K, J

    def kinetic_energy(self, q: Array, qd: Array) -> Array:
        r"""$T = \tfrac12 M (x'^2 + y'^2) + K\gamma'(-x'\sin\gamma + y'\cos\gamma)
        + \tfrac12 J\gamma'^2 + I_{z2}\psi'^2 + \tfrac12 I_{z2}\alpha_4'^2
        + \tfrac12 I_{x4}(\gamma' + \varphi')^2$ (J)."""
        gamma = q[2]
        xd, yd, gd, a4d, psid, phid = qd
        M, K, J = self.mass_constants()
        return (0.5 * M * (xd**2 + yd**2) + K * gd * (-xd * jnp.sin(gamma) + yd * jnp.cos(gamma))
                + 0.5 * J * gd**2 + self.I_z2 * psid**2 + 0.5 * self.I_z2 * a4d**2
                + 0.5 * self.I_x4 * (gd + phid) ** 2)  # fmt: skip

    def normal_loads(self) -> Array:
        r"""Static normal loads on wheels 2, 3 and 4 (N), from the moment balance about the
        rear axle (docs/models.md): frame weight $m_1 g$ at $h$ ahead of A, wheel 4 with its
        weight $m_4 g$ at $l$, driving wheels $2 m_2 g$ at A; the axle's load
        $N_{2z} = N_2 + N_3$ is shared equally (the frame's centre of gravity lies on the
        body axis):

            N_4  = m4 g + m1 g h / l
            N_2z = 2 m2 g + m1 g (1 - h / l),    N_2 = N_3 = N_2z / 2

        The paper's $(m_4 + m_1/2) g$ and $(2 m_2 + m_1/2) g$ are the case $h = l/2$. All
        loads are positive exactly for $-m_4 l / m_1 < h < l (1 + 2 m_2 / m_1)$, which
        construction checks."""
        on_4 = self.m1 * self.h / self.l  # share of the frame's mass carried by wheel 4
        half = 0.5 * self.g * (2 * self.m2 + (self.m1 - on_4))
        return jnp.stack([half, half, self.g * (self.m4 + on_4)])

    def frame_acceleration(self, q: Array, qd: Array, qdd: Array) -> Array:
        r"""Acceleration of the frame's centre of gravity $G = A + h\,e(\gamma)$ in body
        axes (forward, left) (m/s^2):

            a_x = x_A'' cos(gamma) + y_A'' sin(gamma) - h gamma'^2
            a_y = -x_A'' sin(gamma) + y_A'' cos(gamma) + h gamma''"""
        return body_axes_acceleration(q, qd, qdd, self.h)

    def dynamic_normal_loads(self, q: Array, qd: Array, qdd: Array) -> Array:
        r"""Normal loads on wheels 2, 3, 4 (N) at one sample, with load transfer: the
        vertical force balance and the pitch and roll moment balances about the contact
        plane, the frame's d'Alembert force $-m_1 a_G$ acting at the height `h_z` of its
        centre of gravity (docs/models.md, load transfer). The other bodies (driving wheels,
        wheel 4 with the steering wheel) carry their inertial forces at ground level:

            N_4 = m4 g + m1 (g h - a_x h_z) / l
            N_2 = (M g - N_4) / 2 - m1 a_y h_z / (2 l2)
            N_3 = (M g - N_4) / 2 + m1 a_y h_z / (2 l2)

        with $(a_x, a_y)$ from `frame_acceleration` and $M = m_1 + 2 m_2 + m_4$. For
        $h_z = 0$ these are `normal_loads`."""
        a_x, a_y = self.frame_acceleration(q, qd, qdd)
        on_4 = self.m1 * (self.h - a_x * self.h_z / self.g) / self.l  # mass on wheel 4
        half = 0.5 * self.g * (2 * self.m2 + (self.m1 - on_4))
        roll = self.m1 * a_y * self.h_z / (2 * self.l2)
        return jnp.stack([half - roll, half + roll, self.g * (self.m4 + on_4)])

    def passive_forces(self, q: Array, qd: Array) -> Array:
        """Rolling resistance f N on the spins psi (N = N_2z = N_2 + N_3, the axle's static
        load) and alpha4 (static N_4), steering resistance M_o on phi, each opposing its rate
        (smooth sign). Generalised forces (N m). The rolling resistance stays on the static
        loads: load transfer moves the friction limits only (docs/models.md)."""
        N2, N3, N4 = self.normal_loads()
        z = jnp.zeros_like(q[0])
        return jnp.stack([
            z, z, z,
            -N4 * self.f * self.smooth_sign(qd[3]),
            -(N2 + N3) * self.f * self.smooth_sign(qd[4]),
            -self.M_o * self.smooth_sign(qd[5]),
        ])  # fmt: skip

    def actuation(self) -> Array:
        """B: drive moment M_n acts on psi, steering moment M_s on phi."""
        B = jnp.zeros((6, 2))
        return B.at[4, 0].set(1.0).at[5, 1].set(1.0)

    def _lumped_forces(self, q: Array, lam: Array) -> tuple[Array, Array]:
        """(circumferential, transverse) ground force on the substitute wheel 2z and on
        wheel 4 from the multipliers (world frame lambda1..4) (N)."""
        gamma, phi = q[2], q[5]
        out = []
        for (fx, fy), heading in (((lam[0], lam[1]), gamma), ((lam[2], lam[3]), gamma + phi)):
            c, s = jnp.cos(heading), jnp.sin(heading)
            out.append(jnp.stack([fx * c + fy * s, -fx * s + fy * c]))
        return out[0], out[1]

    def friction_forces(self, q: Array, qdd: Array, lam: Array, normal: Array) -> Array:
        r"""Friction (circumferential, transverse) of wheels 2, 3, 4 (nw, 2) (N). The
        substitute wheel 2z's force $(F_c, F_t)$ is shared between wheels 2 and 3 by
        `axle_share` (docs/models.md, "How the axle shares its force"):

        - ``"equal"``: the C80 drives both rear wheels from one motor through a
          differential, whose two output moments are equal, $M_n / 2$ each. A wheel's spin
          balance $I_{z2}\ddotlpha_i = M_n/2 - r F_i - f N_i\,\mathrm{sgn}$ with
          $\ddotlpha_{2,3} = \ddot\psi \mp (l_2/r)\ddot\gamma$ gives

              F_2 = F_c / 2 + I_z2 l2 gamma'' / r^2,   F_3 = F_c / 2 - I_z2 l2 gamma'' / r^2

          (their difference is the yaw moment that spins the wheels apart, which the lumped
          model carries in J). The rigid axle's lateral force is statically indeterminate:
          it is shared in halves, $F_t / 2$ each (both wheels run at the same slip angle; a
          tyre's cornering stiffness grows less than in proportion to its load, so the
          lighter wheel's true share lies between its load share and one half, and one
          half is the conservative end). Affine in (lam, qdd) and independent of the loads.
        - ``"optimistic_bound"``: $F_i = F_{2z} N_i / (N_2 + N_3)$, the split that puts
          both wheels at the same share of mu N (the most favourable one).

        Wheel 4 carries its own multipliers (lambda3, lambda4)."""
        f2z, f4 = self._lumped_forces(q, lam)
        if self.axle_share == "optimistic_bound":
            axle = normal[0] + normal[1]
            return jnp.stack([f2z * (normal[0] / axle), f2z * (normal[1] / axle), f4])
        d = self.I_z2 * self.l2 * qdd[2] / self.r**2
        zero = jnp.zeros_like(d)
        half = 0.5 * f2z
        return jnp.stack([half + jnp.stack([d, zero]), half - jnp.stack([d, zero]), f4])

    def friction_cones(self, q: Array, qd: Array, qdd: Array, lam: Array
                       ) -> tuple[Array, Array, Array]:  # fmt: skip
        """The default split: one cone per wheel (each force and load affine). The
        optimistic split: two cones, the substitute wheel 2z's force against the axle's load
        N_2 + N_3 (with that split, |F_2| <= mu N_2 and |F_3| <= mu N_3 hold exactly when this
        does and N_2, N_3 >= 0), and wheel 4's; affine also with load transfer."""
        if self.axle_share != "optimistic_bound":
            return super().friction_cones(q, qd, qdd, lam)
        f2z, f4 = self._lumped_forces(q, lam)
        N = self.dynamic_normal_loads(q, qd, qdd)
        return jnp.stack([f2z, f4]), jnp.stack([N[0] + N[1], N[2]]), N

    def gear_ratios(self) -> Array:
        return jnp.stack([self.i_N, self.i_s])

    def load_constraints(self, q: Array) -> Array:
        """All four no-slip constraints carry force."""
        return self.constraints(q)

    def drive_torque(self, u: Array) -> Array:
        """The drive moment M_n (N m)."""
        return u[..., 0]

    # -- closed forms ------------------------------------------------------------------------
    def steady_circle(self, radius) -> dict[str, Array]:
        """Steady state with E on a circle of ``radius`` (m): steering angle phi (rad) and
        frame rate per unit speed of A, dgamma/dsigma (1/m). docs/models.md."""
        phi = jnp.arcsin(self.l / jnp.sqrt(radius**2 - self.k**2))
        return {"phi": phi, "gamma_s": jnp.tan(phi) / self.l}


def robocar_c80(**overrides) -> ThreeWheelRobot:
    """The Robocar C80 of the paper's Table 1 (docs/models.md), with optional overrides.

    With Table 1's h = l / 2 = 0.35 m the static normal loads are N_2z = (32 + 490) 9.81 =
    5120.82 N on the axle (N_2 = N_3 = 2560.41 N) and N_4 = (24 + 490) 9.81 = 5042.34 N, so
    mu N = 1024.2 / 1008.5 N on the axle and wheel 4, the paper's friction limits. The
    height of the frame's centre of gravity is not in Table 1: h_z = 0 (no load transfer,
    the paper's planar model); set it to model load transfer and tip-over. Overrides of h,
    l or the masses move the loads by the moment balance (`ThreeWheelRobot.normal_loads`);
    h must lie in (-m4 l / m1, l (1 + 2 m2 / m1)), (-0.0171, 0.7229) m for Table 1's l and
    masses.
    """
    params = dict(
        l=0.70, h=0.35, h_z=0.0, l2=0.35, k=0.30, r=0.15,
        m1=980.0, m2=16.0, m4=24.0,
        I_x2=6.0, I_x4=10.2, I_z1=108.0, I_z2=2.8,
        M_o=40.36, f=0.02, mu=0.2, i_N=60.0, i_s=120.0, g=9.81, sign_width=1e-3,
        axle_share="equal",
    )  # fmt: skip
    return make_preset(ThreeWheelRobot, "robocar_c80", params, overrides)
