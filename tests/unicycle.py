r"""A unicycle with a reaction wheel: the example robot of docs/robots.md.

One driven wheel touches the ground at A (radius r); a frictionless ball castor at
C = A - l e(gamma) carries no force; the sensor point E = A + l1 e(gamma) lies on the body
axis; a reaction wheel applies a yaw moment to the body. The whole mass m sits at A.

Generalised coordinates q = [x_A, y_A, gamma, alpha] (alpha: the wheel's spin), and the
no-slip constraints A(q) q' = 0:

    -x' sin(gamma) + y' cos(gamma) = 0                  (no lateral slip)
     x' cos(gamma) + y' sin(gamma) - r alpha' = 0       (rolling)

Kinematics per metre travelled by A, with theta = theta_p(s) - gamma (path heading at E
against the body axis):

    ds/dsigma = 1 / cos(theta),   dgamma/dsigma = tan(theta) / l1,   dalpha/dsigma = 1 / r
"""

from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp

from nonholo.robots import AbstractRobot, Actuator, Coordinate, Part, e, make_preset


def _f():
    return eqx.field(converter=lambda x: jnp.asarray(x, dtype=float))


class Unicycle(AbstractRobot):
    """Parameters (SI units): wheel radius `r`, A -> E `l1`, A -> castor `l`, mass `m`, yaw
    inertia `I_z`, wheel spin inertia `I_w`, rolling-resistance lever arm `f`, friction
    coefficient `mu`, gravity `g`, width of the smooth sign `sign_width` (rad/s)."""

    r: jax.Array = _f()
    l1: jax.Array = _f()
    l: jax.Array = _f()
    m: jax.Array = _f()
    I_z: jax.Array = _f()
    I_w: jax.Array = _f()
    f: jax.Array = _f()
    mu: jax.Array = _f()
    g: jax.Array = _f()
    sign_width: jax.Array = _f()

    # -- its parts -------------------------------------------------------------------------
    kind: ClassVar[str] = "unicycle"
    state_names: ClassVar[tuple[str, ...]] = ("s_E", "x_A", "y_A", "gamma", "alpha")
    coordinate_parts: ClassVar[tuple[Coordinate, ...]] = (
        Coordinate("x_A", "m", "x of the wheel contact A"),
        Coordinate("y_A", "m", "y of the wheel contact A"),
        Coordinate("gamma", "rad", "frame yaw", report=True),
        Coordinate("alpha", "rad", "wheel spin angle"),
    )
    wheels: ClassVar[tuple[Part, ...]] = (Part("w", "the driven wheel"),)
    point_parts: ClassVar[tuple[Part, ...]] = (
        Part("A", "wheel contact A"),
        Part("E", "sensor point E"),
        Part("C", "ball castor C"),
    )
    actuators: ClassVar[tuple[Actuator, ...]] = (
        Actuator("tau_w", "wheel_torque", "wheel_motor_torque", "drive moment of the wheel"),
        Actuator("tau_yaw", "yaw_torque", None, "yaw moment of the reaction wheel"),
    )
    contacts: ClassVar[tuple[Part, ...]] = (Part("w", "the driven wheel"),)
    smooth_sign_coordinates: ClassVar[tuple[str, ...]] = ("alpha",)
    kinematic_fields: ClassVar[tuple[str, ...]] = ("r", "l1")  # what its geometry depends on
    positive_fields: ClassVar[tuple[str, ...]] = ("r", "l1", "l", "m", "I_z", "I_w", "g")

    # -- kinematics ------------------------------------------------------------------------
    def initial_state(self, path, s0):
        s0 = jnp.asarray(s0, dtype=float)
        theta = path.heading(s0)
        p = path.position(s0) - self.l1 * e(theta)
        zero = jnp.zeros_like(theta)
        return jnp.stack([s0, p[0], p[1], theta, zero])

    def geometry_rhs(self, y, theta_p):
        theta = theta_p - y[3]
        return jnp.stack([1.0 / jnp.cos(theta), jnp.cos(y[3]), jnp.sin(y[3]),
                          jnp.tan(theta) / self.l1, 1.0 / self.r + 0.0 * theta])  # fmt: skip

    def coordinates(self, y, theta_p):
        return y[1:]

    def wheel_speeds(self, q, qd):
        return qd[3:4]

    def points(self, q):
        return {"A": q[:2], "E": q[:2] + self.l1 * e(q[2]), "C": q[:2] - self.l * e(q[2])}

    def constraints(self, q):
        c, s = jnp.cos(q[2]), jnp.sin(q[2])
        z = jnp.zeros_like(c)
        return jnp.stack([jnp.stack([-s, c, z, z]), jnp.stack([c, s, z, -self.r + z])])

    # -- dynamics --------------------------------------------------------------------------
    def kinetic_energy(self, q, qd):
        return 0.5 * (self.m * (qd[0] ** 2 + qd[1] ** 2) + self.I_z * qd[2] ** 2
                      + self.I_w * qd[3] ** 2)  # fmt: skip

    def load_constraints(self, q):
        return self.constraints(q)  # both constraints carry ground forces

    def passive_forces(self, q, qd):
        z = jnp.zeros_like(q[0])
        return jnp.stack([z, z, z, -self.normal_loads()[0] * self.f * self.smooth_sign(qd[3])])

    def actuation(self):
        return jnp.zeros((4, 2)).at[3, 0].set(1.0).at[2, 1].set(1.0)

    def contact_forces(self, q, lam):
        # lam[0]: lateral force (constraint row 0 is the body-lateral direction);
        # lam[1]: along the wheel (row 1 is the heading direction).
        return {"w": jnp.stack([lam[1], lam[0]])}

    def normal_loads(self):
        return jnp.stack([self.m * self.g])

    def gear_ratios(self):
        return jnp.stack([jnp.asarray(10.0), jnp.asarray(1.0)])

    def drive_torque(self, u):
        return u[..., 0]


def unicycle(**overrides) -> Unicycle:
    """The unicycle's preset, with parameter ``overrides`` (unknown names raise ValueError)."""
    params = dict(r=0.1, l1=0.25, l=0.2, m=12.0, I_z=0.4, I_w=0.01, f=0.002, mu=0.6, g=9.81,
                  sign_width=1e-3)  # fmt: skip
    return make_preset(Unicycle, "unicycle", params, overrides)
