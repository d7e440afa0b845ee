r"""Two-wheeled robot (Pioneer 2-DX): differential drive with a trailing caster wheel.

Geometry (docs/models.md): A is the midpoint of the driving axle (wheel 2 left, wheel 3
right, radius r, half track l2), $\gamma$ the frame yaw; the sensor point
$E = A + l_1 e(\gamma)$ lies on the body axis; the trailing wheel 4 (radius r2) touches the
ground at $C = A - l\,e(\gamma)$ (caster offset neglected). Its swivel angle $\beta$
(relative to the body axis) follows the velocity of C: $\tan\beta = -l\,\dot\gamma / v$.

Generalised coordinates, units m and rad:
$q = [x_A, y_A, \gamma, \alpha_2, \alpha_3, \beta, \alpha_4]$ (spins of wheels 2, 3, 4).

No-slip (Pfaffian) constraints $A(q)\dot q = 0$:

    -x' sin(gamma) + y' cos(gamma) = 0                                   (axle, lateral)
    x' cos(gamma) + y' sin(gamma) - l2 gamma' - r alpha2' = 0            (wheel 2 rolls)
    x' cos(gamma) + y' sin(gamma) + l2 gamma' - r alpha3' = 0            (wheel 3 rolls)
    x' cos(gamma+beta) + y' sin(gamma+beta) - l gamma' sin(beta) - r2 alpha4' = 0
    -x' sin(gamma+beta) + y' cos(gamma+beta) - l gamma' cos(beta) = 0    (caster, lateral)

Kinematics per metre travelled by A, with $\theta = \theta_p(s) - \gamma$:

    ds/dsigma = 1 / cos(theta),   dgamma/dsigma = tan(theta) / l1

Geometry state ``y = [s_E, x_A, y_A, gamma, alpha2, alpha3, alpha4]``; beta is algebraic.
"""

from __future__ import annotations

from typing import ClassVar

import equinox as eqx
import jax.numpy as jnp
import numpy as np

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


class TwoWheelRobot(AbstractRobot):
    """Parameters of the two-wheeled robot (SI units; ``pioneer_2dx`` preset documents each).

    - `r`: radius of the driving wheels 2, 3 (m)
    - `l2`: half track, A -> contact point of a driving wheel (m)
    - `r2`: radius of the trailing wheel 4 (m)
    - `l1`: A -> sensor point E, ahead of the axle (m)
    - `l`: A -> contact point of the trailing wheel, behind the axle (m)
    - `mu`: sliding friction coefficient (-)
    - `g`: gravitational acceleration (m/s^2)

    Mass properties (dynamics; not in the paper, see `pioneer_2dx`):

    - `m1`: body (kg), centre of gravity at `h` ahead of A on the body axis (m; negative:
      behind the axle; every static load stays positive for -l (1 + 2 m2 / m1) < h < m4 l / m1)
    - `h_z`: height of the body's centre of gravity above the ground (m); moves the normal
      loads with the accelerations (load transfer, `dynamic_normal_loads`); 0 in the preset
    - `m2`: each driving wheel with its gearmotor's moving parts (kg); `m4`: caster (kg)
    - `I_z1`: body yaw inertia about its centre of gravity (kg m^2)
    - `I_x2`: a driving wheel about the vertical axis; `I_z2`: its spin inertia (kg m^2)
    - `I_x4`: caster assembly about the swivel axis; `I_z4`: caster wheel spin (kg m^2)
    - `f`: rolling-resistance lever arm, moment f N per wheel (m)
    - `i_N`: gear ratio of each drive motor (-)
    - `sign_width`: width of the smooth sign tanh(x / width) of the rolling resistance (rad/s)
    - `axle_share`: how the axle's lateral force is shared between wheels 2 and 3
      (`robots.base.AXLE_SHARES`): ``"equal"`` (default: in halves;
      `friction_forces`) or ``"optimistic_bound"`` (in proportion to the loads: an upper
      bound on slip-safe speeds)
    """

    r: Array = _f()
    l2: Array = _f()
    r2: Array = _f()
    l1: Array = _f()
    l: Array = _f()
    mu: Array = _f()
    g: Array = _f()
    m1: Array = _f()
    h: Array = _f()
    h_z: Array = _f()
    m2: Array = _f()
    m4: Array = _f()
    I_z1: Array = _f()
    I_x2: Array = _f()
    I_z2: Array = _f()
    I_x4: Array = _f()
    I_z4: Array = _f()
    f: Array = _f()
    i_N: Array = _f()
    sign_width: Array = _f()
    axle_share: str = axle_share_field()

    kind: ClassVar[str] = "two_wheel"
    state_names: ClassVar[tuple[str, ...]] = (
        "s_E", "x_A", "y_A", "gamma", "alpha_2", "alpha_3", "alpha_4",
    )  # fmt: skip
    coordinate_parts: ClassVar[tuple[Coordinate, ...]] = (
        Coordinate("x_A", "m", "x of the axle midpoint A"),
        Coordinate("y_A", "m", "y of the axle midpoint A"),
        Coordinate("gamma", "rad", "frame yaw", report=True),
        Coordinate("alpha_2", "rad", "spin angle of wheel 2"),
        Coordinate("alpha_3", "rad", "spin angle of wheel 3"),
        Coordinate("beta", "rad", "swivel angle of the trailing wheel 4", report=True),
        Coordinate("alpha_4", "rad", "spin angle of the trailing wheel 4"),
    )
    wheels: ClassVar[tuple[Part, ...]] = (
        Part("2", "driven wheel 2 (left)"),
        Part("3", "driven wheel 3 (right)"),
        Part("4", "trailing wheel 4"),
    )
    point_parts: ClassVar[tuple[Part, ...]] = (
        Part("A", "axle midpoint A"),
        Part("E", "sensor point E"),
        Part("4", "contact point of the trailing wheel 4"),
    )
    smooth_sign_coordinates: ClassVar[tuple[str, ...]] = ("alpha_2", "alpha_3", "alpha_4")
    kinematics_panels: ClassVar[tuple[tuple[tuple[str, ...], str], ...]] = (
        (("omega_2", "omega_3", "omega_4"), "wheel speed [rad/s]"),
        (("gamma_dot",), "frame rate [rad/s]"),
        (("gamma",), "frame yaw [rad]"),
        (("v_A",), "v_A [m/s]"),
    )
    kinematic_fields: ClassVar[tuple[str, ...]] = ("r", "l2", "r2", "l1", "l")
    positive_fields: ClassVar[tuple[str, ...]] = (
        "r", "l2", "r2", "l1", "l", "mu", "g", "m1", "m2", "m4", "I_z1", "I_x2", "I_z2",
        "I_x4", "I_z4", "i_N", "sign_width",
    )  # fmt: skip

    def __check_init__(self):
        check_axle_share("TwoWheelRobot", self.axle_share)
        check_value("TwoWheelRobot", "f", self.f, low=0.0, low_open=False)
        check_value("TwoWheelRobot", "h_z", self.h_z, low=0.0, low_open=False)
        check_value("TwoWheelRobot", "h", self.h)  # finite; its range follows
        # The robot's centre of gravity inside the support, i.e. all static loads of
        # `normal_loads` positive (wheel masses included):
        #   N_4 > 0  <=>  m4 l - m1 h > 0,   N_2 = N_3 > 0  <=>  (m1 + 2 m2) l + m1 h > 0.
        vals = [concrete(x) for x in (self.h, self.l, self.m1, self.m2, self.m4)]
        if any(v is None or v.ndim for v in vals):  # traced or batched: no check
            return
        h, l, m1, m2, m4 = (float(v) for v in vals)
        if not (l > 0 and m1 > 0 and m2 > 0 and m4 > 0):
            return  # AbstractRobot.__check_init__ (runs after this one) names the bad value
        low, high = -l * (1.0 + 2.0 * m2 / m1), m4 * l / m1
        if not low < h < high:
            raise ValueError(
                f"TwoWheelRobot.h must lie in (-l (1 + 2 m2 / m1), m4 l / m1) = "
                f"({low:g}, {high:g}) m (the centre of gravity between the caster and the "
                f"axle, or a static normal load is <= 0 and the robot tips), got {h:g}"
            )

    def _gamma_s(self, y, theta_p):
        theta = theta_p - y[3]
        return theta, jnp.tan(theta) / self.l1

    def initial_state(self, path: Path, s0) -> Array:
        s0 = as_float(s0)
        theta = path.heading(s0)
        p_A = path.position(s0) - self.l1 * e(theta)
        zero = jnp.zeros_like(theta)
        return jnp.stack([s0, p_A[0], p_A[1], theta, zero, zero, zero])

    def geometry_rhs(self, y: Array, theta_p: Array) -> Array:
        gamma = y[3]
        theta, gamma_s = self._gamma_s(y, theta_p)
        return jnp.stack(
            [
                1.0 / jnp.cos(theta),
                jnp.cos(gamma),
                jnp.sin(gamma),
                gamma_s,
                (1.0 - self.l2 * gamma_s) / self.r,
                (1.0 + self.l2 * gamma_s) / self.r,
                jnp.sqrt(1.0 + (self.l * gamma_s) ** 2) / self.r2,
            ]
        )

    def kinematic_margin(self, y: Array, theta_p: Array) -> Array:
        """cos theta - sin 3 deg: the rates divide by cos theta."""
        return jnp.cos(theta_p - y[3]) - SINGULAR_COS

    def coordinates(self, y: Array, theta_p: Array) -> Array:
        _, gamma_s = self._gamma_s(y, theta_p)
        beta = -jnp.arctan(self.l * gamma_s)
        return jnp.stack([y[1], y[2], y[3], y[4], y[5], beta, y[6]])

    def wheel_speeds(self, q: Array, qd: Array) -> Array:
        return jnp.stack([qd[3], qd[4], qd[6]])

    def points(self, q: Array) -> dict[str, Array]:
        p_A = q[0:2]
        gamma = q[2]
        return {"A": p_A, "E": p_A + self.l1 * e(gamma), "4": p_A - self.l * e(gamma)}

    def constraints(self, q: Array) -> Array:
        gamma, beta = q[2], q[5]
        c, s = jnp.cos(gamma), jnp.sin(gamma)
        cb, sb = jnp.cos(gamma + beta), jnp.sin(gamma + beta)
        z = jnp.zeros_like(gamma)
        r, r2, l, l2 = self.r, self.r2, self.l, self.l2
        return jnp.stack(
            [
                jnp.stack([-s, c, z, z, z, z, z]),
                jnp.stack([c, s, -l2 + z, -r + z, z, z, z]),
                jnp.stack([c, s, l2 + z, z, -r + z, z, z]),
                jnp.stack([cb, sb, -l * jnp.sin(beta), z, z, z, -r2 + z]),
                jnp.stack([-sb, cb, -l * jnp.cos(beta), z, z, z, z]),
            ]
        )

    # -- dynamics (beyond the paper; docs/models.md) --------------------------------------
    #: tau_2, tau_3: drive moments on wheels 2 and 3; tau_beta: the aligning moment on the
    #: swivel that keeps the caster rolling along its velocity (supplied by its trail).
    actuators: ClassVar[tuple[Actuator, ...]] = (
        Actuator("tau_2", "wheel_torque_2", "motor_torque_2", "drive moment of wheel 2"),
        Actuator("tau_3", "wheel_torque_3", "motor_torque_3", "drive moment of wheel 3"),
        Actuator("tau_beta", "swivel_torque", None, "aligning moment on the caster swivel"),
    )
    contacts: ClassVar[tuple[Part, ...]] = (
        Part("2", "driven wheel 2 (left)"),
        Part("3", "driven wheel 3 (right)"),
        Part("4", "trailing wheel 4"),
    )

    def mass_constants(self):
        """M, K, J of the kinetic energy (kg, kg m, kg m^2); caster mass at C = A - l e."""
        M = self.m1 + 2 * self.m2 + self.m4
        K = self.m1 * self.h - self.m4 * self.l
        J = (self.I_z1 + 2 * self.I_x2 + self.m1 * self.h**2 + 2 * self.m2 * self.l2**2
             + self.m4 * self.l**2)  # fmt: skip
        return M, K, J

    def kinetic_energy(self, q: Array, qd: Array) -> Array:
        r"""$T = \tfrac12 M (x'^2 + y'^2) + K\gamma'(-x'\sin\gamma + y'\cos\gamma)
        + \tfrac12 J \gamma'^2 + \tfrac12 I_{z2}(\alpha_2'^2 + \alpha_3'^2)
        + \tfrac12 I_{x4}(\gamma' + \beta')^2 + \tfrac12 I_{z4}\alpha_4'^2$ (J)."""
        gamma = q[2]
        xd, yd, gd, a2d, a3d, bd, a4d = qd
        M, K, J = self.mass_constants()
        return (0.5 * M * (xd**2 + yd**2) + K * gd * (-xd * jnp.sin(gamma) + yd * jnp.cos(gamma))
                + 0.5 * J * gd**2 + 0.5 * self.I_z2 * (a2d**2 + a3d**2)
                + 0.5 * self.I_x4 * (gd + bd) ** 2 + 0.5 * self.I_z4 * a4d**2)  # fmt: skip

    def normal_loads(self) -> Array:
        r"""Static normal loads on wheels 2, 3 and the caster 4 (N), from the moment balance
        about the axle: body weight $m_1 g$ at $h$ on the body axis (ahead of A for h > 0),
        caster with its weight $m_4 g$ at $-l$, driving wheels $m_2 g$ each at A:

            N_4       = m4 g - m1 g h / l
            N_2 = N_3 = m2 g + m1 g (1 + h / l) / 2

        All three are positive exactly for $-l (1 + 2 m_2 / m_1) < h < m_4 l / m_1$, which
        construction checks."""
        body_on_caster = -self.m1 * self.h / self.l
        axle = self.m1 - body_on_caster
        return self.g * jnp.stack([0.5 * axle + self.m2, 0.5 * axle + self.m2,
                                   body_on_caster + self.m4])  # fmt: skip

    def frame_acceleration(self, q: Array, qd: Array, qdd: Array) -> Array:
        r"""Acceleration of the body's centre of gravity $G = A + h\,e(\gamma)$ in body
        axes (forward, left) (m/s^2):

            a_x = x_A'' cos(gamma) + y_A'' sin(gamma) - h gamma'^2
            a_y = -x_A'' sin(gamma) + y_A'' cos(gamma) + h gamma''"""
        return body_axes_acceleration(q, qd, qdd, self.h)

    def dynamic_normal_loads(self, q: Array, qd: Array, qdd: Array) -> Array:
        r"""Normal loads on wheels 2, 3 and the caster 4 (N) at one sample, with load
        transfer: the vertical force balance and the pitch and roll moment balances about
        the contact plane, the body's d'Alembert force $-m_1 a_G$ acting at the height `h_z`
        of its centre of gravity (docs/models.md, load transfer). The driving wheels and the
        caster carry their inertial forces at ground level:

            N_4 = m4 g - m1 (g h - a_x h_z) / l
            N_2 = (M g - N_4) / 2 - m1 a_y h_z / (2 l2)
            N_3 = (M g - N_4) / 2 + m1 a_y h_z / (2 l2)

        with $(a_x, a_y)$ from `frame_acceleration` and $M = m_1 + 2 m_2 + m_4$. For
        $h_z = 0$ these are `normal_loads`."""
        a_x, a_y = self.frame_acceleration(q, qd, qdd)
        body_on_caster = -self.m1 * (self.h - a_x * self.h_z / self.g) / self.l
        axle = self.m1 - body_on_caster
        roll = self.m1 * a_y * self.h_z / (2 * self.l2)
        half = self.g * (0.5 * axle + self.m2)
        return jnp.stack([half - roll, half + roll, self.g * (body_on_caster + self.m4)])

    def passive_forces(self, q: Array, qd: Array) -> Array:
        """Rolling resistance f N on the spins of wheels 2, 3, 4, opposing them (N m), with
        the static loads N: load transfer moves the friction limits only (docs/models.md)."""
        N2, N3, N4 = self.normal_loads()
        z = jnp.zeros_like(q[0])
        sg = self.smooth_sign
        return jnp.stack([z, z, z, -N2 * self.f * sg(qd[3]), -N3 * self.f * sg(qd[4]), z,
                          -N4 * self.f * sg(qd[6])])  # fmt: skip

    def actuation(self) -> Array:
        """B: tau_2 on alpha2, tau_3 on alpha3, tau_beta on beta."""
        return jnp.zeros((7, 3)).at[3, 0].set(1.0).at[4, 1].set(1.0).at[5, 2].set(1.0)

    def load_constraints(self, q: Array) -> Array:
        """The constraints that carry force: axle lateral, rolling of wheels 2, 3 and 4. The
        caster's lateral constraint holds kinematically (beta follows the velocity of C) but
        an ideal free caster transmits no lateral force; without this the lateral forces of
        axle and caster would be statically indeterminate."""
        return self.constraints(q)[:4]

    def friction_forces(self, q: Array, qdd: Array, lam: Array, normal: Array) -> Array:
        r"""Friction (circumferential, transverse) of wheels 2, 3, 4 (nw, 2) (N). Each
        driving wheel has its own motor, so its circumferential force is its own multiplier
        (lambda2, lambda3); the caster rolls (lambda4) and transmits no lateral force. The
        axle's lateral force lambda1 is statically indeterminate between wheels 2 and 3 and
        shared by `axle_share` (docs/models.md, "How the axle shares its force"):
        ``"equal"``: in halves (the conservative end of the range of real tyres);
        ``"optimistic_bound"``: in proportion to the wheels' loads ``normal``."""
        del qdd
        z = jnp.zeros_like(lam[0])
        if self.axle_share == "optimistic_bound":
            axle = normal[0] + normal[1]
            s2, s3 = normal[0] / axle, normal[1] / axle
        else:
            s2 = s3 = 0.5
        return jnp.stack([jnp.stack([lam[1], lam[0] * s2]),
                          jnp.stack([lam[2], lam[0] * s3]),
                          jnp.stack([lam[3], z])])  # fmt: skip

    def friction_cones_problem(self) -> str | None:
        if self.axle_share != "optimistic_bound":
            return None
        h_z = concrete(self.h_z)
        if h_z is None:  # under a trace: h_z may be > 0
            return ("the two-wheeled robot's optimistic_bound split is a friction cone only "
                    "with h_z = 0, which a traced h_z cannot promise")  # fmt: skip
        if h_z.ndim == 0 and float(h_z) == 0.0:
            return None
        return (
            "the two-wheeled robot's optimistic_bound split with h_z > 0 shares its axle's "
            "lateral force between wheels 2 and 3 by their loads, which is not a friction "
            f"cone; use axle_share = 'equal' (the default) or h_z = 0; got h_z = {h_z}"
        )

    def gear_ratios(self) -> Array:
        return jnp.stack([self.i_N, self.i_N, jnp.ones_like(self.i_N)])

    def drive_torque(self, u: Array) -> Array:
        """Total drive moment of both wheels (N m)."""
        return u[..., 0] + u[..., 1]

    def steady_circle(self, radius) -> dict[str, Array]:
        """Steady state with E on a circle of ``radius`` (m): theta (rad) with
        sin(theta) = l1 / R, and dgamma/dsigma = 1 / sqrt(R^2 - l1^2) (1/m)."""
        check_value("TwoWheelRobot.steady_circle", "radius", radius, low=0.0)
        return {
            "theta": jnp.arcsin(self.l1 / radius),
            "gamma_s": 1.0 / jnp.sqrt(radius**2 - self.l1**2),
        }


def pioneer_2dx(**overrides) -> TwoWheelRobot:
    """The Pioneer 2-DX of the paper (docs/models.md). The paper's Table 2 is missing,
    so every value is an assumption, documented here:

    - r = 0.0825 m: the Pioneer 2-DX's 16.5 cm driving wheels.
    - l2 = 0.165 m: half track of the Pioneer 2-DX.
    - r2 = r / 3: the paper says the driving wheels' diameter is 3x the trailing wheel's.
    - l1 = 0.20 m: A -> E, fitted to the paper's frame-rate plateau (0.251 rad/s on A1;
      admissible 0.13 .. 0.22 m).
    - l = 0.20 m: axle -> trailing wheel contact.
    - mu = 0.5: rubber tyre on a dry indoor floor (not in the paper).

    Mass properties (not in the paper; a ~9 kg Pioneer 2-DX with its battery):

    - m1 = 7.4 kg body, centre of gravity h = -0.03 m (just behind the axle);
      m2 = 0.6 kg per driving wheel with gear; m4 = 0.4 kg caster; total 9.0 kg.
      Static normal loads (`TwoWheelRobot.normal_loads`): N_2 = N_3 = (0.6 + 3.145) 9.81 =
      36.73845 N, N_4 = (0.4 + 1.11) 9.81 = 14.8131 N; h must lie in
      (-l (1 + 2 m2 / m1), m4 l / m1) = (-0.2324, 0.0108) m.
    - h_z = 0: the height of the body's centre of gravity (not in the paper) is left out,
      as in the paper's planar model (no load transfer); set it to model load transfer.
    - I_z1 = m1 (0.44^2 + 0.38^2) / 12 = 0.2084 kg m^2 (a 44 x 38 cm box).
    - I_z2 = m2 r^2 / 2 = 2.04e-3 kg m^2, I_x2 = m2 r^2 / 4 = 1.02e-3 kg m^2 (solid discs).
    - I_x4 = 2e-4 kg m^2 (caster fork about the swivel), I_z4 = 0.1 kg (r2)^2 / 2.
    - f = 0.001 m (rubber on a hard floor), i_N = 38.3 (gearhead), sign width 1e-3 rad/s.
    """
    r = 0.0825
    params = dict(
        r=r, l2=0.165, r2=r / 3.0, l1=0.20, l=0.20, mu=0.5, g=9.81,
        m1=7.4, h=-0.03, h_z=0.0, m2=0.6, m4=0.4,
        I_z1=7.4 * (0.44**2 + 0.38**2) / 12.0, I_x2=0.6 * r**2 / 4.0, I_z2=0.6 * r**2 / 2.0,
        I_x4=2e-4, I_z4=0.1 * (r / 3.0) ** 2 / 2.0, f=0.001, i_N=38.3, sign_width=1e-3,
        axle_share="equal",
    )  # fmt: skip
    return make_preset(TwoWheelRobot, "pioneer_2dx", params, overrides)
