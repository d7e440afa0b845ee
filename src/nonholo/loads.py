r"""Loads along a run: actuator torques, multipliers, wheel-ground friction against mu N.

For each sample of a `Motion` the robot's constrained-Lagrange inverse dynamics
(`nonholo.lagrange.inverse_dynamics`) gives the actuator moments and the multipliers; the
multipliers are resolved into circumferential and transverse friction components at each
wheel contact and compared with the limit mu N (static normal loads). Motor side: moment over
gear ratio. Power is the actuators' mechanical power; energy its time integral (trapezoid over
the samples).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp

from ._types import Array, Float
from .lagrange import inverse_dynamics
from .motion import Motion


class Loads(eqx.Module):
    """Loads of one run sampled at the motion's times (leading axis ``n``; SI units).

    - `u`: actuator moments (names in `actuator_names`) (N m), shape (n, nu)
    - `u_motor`: the same at the motors, u / gear ratio (N m)
    - `lam`: Lagrange multipliers (N), shape (n, nc)
    - `friction`: per wheel contact (names in `contacts`), circumferential and transverse
      friction (N), shape (n, nw, 2); `friction_limit` mu N (N), shape (nw,)
    - `drive`: the drive moment (M_n, or the sum of both wheels' for the two-wheeled robot) and
      `drive_motor` the same at the motor side (N m)
    - `power` (W) and `energy` (J) of the actuators
    """

    t: Float[Array, " n"]
    u: Float[Array, "n nu"]
    u_motor: Float[Array, "n nu"]
    lam: Float[Array, "n nc"]
    friction: Float[Array, "n nw 2"]
    friction_limit: Float[Array, " nw"]
    drive: Float[Array, " n"]
    drive_motor: Float[Array, " n"]
    power: Float[Array, " n"]
    energy: Float[Array, " n"]
    actuator_names: tuple[str, ...] = eqx.field(static=True)
    contacts: tuple[str, ...] = eqx.field(static=True)

    def series(self) -> dict[str, tuple[Array, str, str]]:
        """Named output series ``name -> (values, units, description)`` for ``timeseries.nc``."""
        names = {
            "M_s": ("steer_torque", "steer_motor_torque", "steering moment M_s"),
            "tau_2": ("wheel_torque_2", "motor_torque_2", "drive moment of wheel 2"),
            "tau_3": ("wheel_torque_3", "motor_torque_3", "drive moment of wheel 3"),
            "tau_beta": ("swivel_torque", None, "aligning moment on the caster swivel"),
        }
        out = {
            "drive_torque": (self.drive, "N m", "drive moment (M_n; two-wheeled: sum of both)"),
            "drive_motor_torque": (self.drive_motor, "N m", "drive moment at the motor side"),
        }
        for i, a in enumerate(self.actuator_names):
            if a not in names:
                continue
            wheel, motor, what = names[a]
            out[wheel] = (self.u[:, i], "N m", f"{what} at the wheel")
            if motor is not None:
                out[motor] = (self.u_motor[:, i], "N m", f"{what} at the motor")
        for i in range(self.lam.shape[1]):
            out[f"lambda_{i + 1}"] = (self.lam[:, i], "N", f"Lagrange multiplier {i + 1}")
        for j, w in enumerate(self.contacts):
            out[f"friction_long_{w}"] = (self.friction[:, j, 0], "N",
                                         f"circumferential friction on wheel {w}")  # fmt: skip
            out[f"friction_lat_{w}"] = (self.friction[:, j, 1], "N",
                                        f"transverse friction on wheel {w}")  # fmt: skip
            out[f"friction_{w}"] = (self.friction_resultant[:, j], "N",
                                    f"resultant friction on wheel {w}")  # fmt: skip
            out[f"friction_limit_{w}"] = (jnp.broadcast_to(self.friction_limit[j], self.t.shape),
                                          "N", f"no-slip limit mu N of wheel {w}")  # fmt: skip
            out[f"slip_ratio_{w}"] = (self.slip_ratio[:, j], "1",
                                      f"|friction| / (mu N) of wheel {w}; slips at 1")  # fmt: skip
        out["power"] = (self.power, "W", "mechanical power of the actuators")
        out["energy"] = (self.energy, "J", "actuator energy since t = 0")
        return out

    @property
    def friction_resultant(self) -> Array:
        return jnp.linalg.norm(self.friction, axis=-1)

    @property
    def slip_ratio(self) -> Array:
        """|friction| / (mu N) per wheel contact; slip starts at 1."""
        return self.friction_resultant / self.friction_limit


def loads(robot, motion: Motion) -> Loads:
    """Inverse dynamics of ``robot`` along ``motion`` (pure, jittable, vmappable)."""
    B = robot.actuation()

    def one(q, qd, qdd):
        u, lam = inverse_dynamics(robot.kinetic_energy, robot.load_constraints,
                                  robot.passive_forces, B, q, qd, qdd)  # fmt: skip
        forces = robot.contact_forces(q, lam)
        return u, lam, jnp.stack([forces[w] for w in robot.wheel_contacts])

    u, lam, friction = jax.vmap(one)(motion.q, motion.qd, motion.qdd)
    power = jnp.sum(u * (motion.qd @ B), axis=-1)
    dt = jnp.diff(motion.t)
    energy = jnp.concatenate([jnp.zeros(1), jnp.cumsum(0.5 * (power[1:] + power[:-1]) * dt)])
    return Loads(
        t=motion.t,
        u=u,
        u_motor=u / robot.gear_ratios(),
        drive=robot.drive_torque(u),
        drive_motor=robot.drive_torque(u) / robot.gear_ratios()[0],
        lam=lam,
        friction=friction,
        friction_limit=robot.mu * robot.normal_loads(),
        power=power,
        energy=energy,
        actuator_names=robot.actuator_names,
        contacts=robot.wheel_contacts,
    )
