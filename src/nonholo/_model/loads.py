r"""Loads along a run: actuator torques, multipliers, wheel-ground friction against mu N.

For each sample of a `Motion` the robot's constrained-Lagrange inverse dynamics
(`dynamics.inverse_dynamics`) gives the actuator moments and the multipliers; the
multipliers are resolved into circumferential and transverse friction components at each
wheel contact and compared with the limit mu N (static normal loads). Motor side: moment over
gear ratio. Power is the actuators' mechanical power; energy its time integral (trapezoid over
the samples).

Everything is named by the robot's declarations (`AbstractRobot.actuators`, `.contacts`):
nothing here knows a particular robot.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx

from .._types import Array, Bool, Float
from .dynamics import dynamics_lhs, inverse_dynamics, reaction_inverse_matrix
from .motion import Motion

#: A rate within this many smooth-sign widths of zero makes the resistance it drives (and any
#: moment that balances that resistance) depend on the regularisation width.
REGULARISED_WIDTHS = 3.0


def safe_norm(x: Array) -> Array:
    """Euclidean norm over the last axis whose derivative is 0, not NaN, at x = 0 (a wheel
    with no friction at rest), so that one such sample cannot poison a gradient."""
    sq = jnp.sum(x**2, axis=-1)
    positive = sq > 0
    return jnp.where(positive, jnp.sqrt(jnp.where(positive, sq, 1.0)), 0.0)


def slip_ratio(friction: Array, limit: Array) -> Array:
    """|friction| / limit over the last axis of ``friction``: slip starts at 1. +inf where the
    limit mu N is <= 0 (a wheel that has lifted off holds no friction at all: never a
    negative or a finite ratio); the derivative there is 0."""
    positive = limit > 0
    ratio = safe_norm(friction) / jnp.where(positive, limit, 1.0)
    return jnp.where(positive, ratio, jnp.inf)


class Loads(eqx.Module):
    """Loads of one run sampled at the motion's times (leading axis ``n``; SI units).

    - `u`: actuator moments (names in `actuator_names`) (N m), shape (n, nu)
    - `u_motor`: the same at the motors, u / gear ratio (N m)
    - `lam`: Lagrange multipliers (N), shape (n, nc)
    - `friction`: per wheel contact (names in `contacts`), circumferential and transverse
      friction (N), shape (n, nw, 2); `normal_load` N (N), shape (n, nw), and
      `friction_limit` mu N (N), shape (n, nw) (`AbstractRobot.wheel_loads`);
      `normal_load_static`: each contact's static load (`AbstractRobot.normal_loads`), (nw,)
    - `drive`: the robot's drive moment (`AbstractRobot.drive_torque`) and `drive_motor` the
      same at the motor side, over the drive's gear ratio (`AbstractRobot.drive_gear_ratio`)
      (N m)
    - `power` (W) and `energy` (J) of the actuators
    - `regularised`: per sample, whether a rate that enters a resistance through the smooth
      sign (``robot.smooth_sign_coordinates``) lies within `REGULARISED_WIDTHS` sign widths
      of zero, where the resistance, and the moment that balances it, depend on the width
    - `result`: the worst verdict of the per-sample linear solves (lineax); `ok`: the motion
      was ok, every linear solve succeeded and every output is finite. When `ok` is false
      every float output is NaN.
    - `robot_type`: the robot's class, whose declarations name the series
    """

    t: Float[Array, " n"]
    u: Float[Array, "n nu"]
    u_motor: Float[Array, "n nu"]
    lam: Float[Array, "n nc"]
    friction: Float[Array, "n nw 2"]
    normal_load: Float[Array, "n nw"]
    normal_load_static: Float[Array, " nw"]
    friction_limit: Float[Array, "n nw"]
    drive: Float[Array, " n"]
    drive_motor: Float[Array, " n"]
    power: Float[Array, " n"]
    energy: Float[Array, " n"]
    regularised: Bool[Array, " n"]
    result: lx.RESULTS
    ok: Bool[Array, ""]
    robot_type: type = eqx.field(static=True)

    @property
    def actuator_names(self) -> tuple[str, ...]:
        return self.robot_type.actuator_names

    @property
    def contacts(self) -> tuple[str, ...]:
        return self.robot_type.wheel_contacts

    def series(self) -> dict[str, tuple[Array, str, str]]:
        """Named output series ``name -> (values, units, description)`` for ``timeseries.nc``
        (`loads_series_specs`)."""
        specs = loads_series_specs(self.robot_type, self.lam.shape[1])
        return {name: (value(self), units, what) for name, value, units, what in specs}

    @property
    def friction_resultant(self) -> Array:
        return safe_norm(self.friction)

    @property
    def slip_ratio(self) -> Array:
        """|friction| / (mu N) per wheel contact; slip starts at 1; +inf where N <= 0 (the
        wheel has lifted: `slip_ratio`)."""
        return slip_ratio(self.friction, self.friction_limit)


def loads_series_specs(robot_type, num_multipliers: int) -> list[tuple]:
    """``(name, value of a Loads, units, description)`` of each series of `Loads.series`, in
    order, from the robot's declarations and its number of multipliers: the names and
    attributes are known without computing a run."""
    specs = [
        ("drive_torque", lambda L: L.drive, "N m", "drive moment of the robot"),
        ("drive_motor_torque", lambda L: L.drive_motor, "N m", "drive moment at the motor side"),
    ]
    for i, a in enumerate(robot_type.actuators):
        specs.append((a.series, lambda L, i=i: L.u[:, i], "N m",
                      f"{a.description} at the wheel or joint"))  # fmt: skip
        if a.motor_series is not None:
            specs.append((a.motor_series, lambda L, i=i: L.u_motor[:, i], "N m",
                          f"{a.description} at the motor"))  # fmt: skip
    for i in range(num_multipliers):
        specs.append((f"lambda_{i + 1}", lambda L, i=i: L.lam[:, i], "N",
                      f"Lagrange multiplier {i + 1}"))  # fmt: skip
    for j, c in enumerate(robot_type.contacts):
        w, what = c.name, c.description
        specs += [
            (f"friction_long_{w}", lambda L, j=j: L.friction[:, j, 0], "N",
             f"circumferential friction on {what}"),
            (f"friction_lat_{w}", lambda L, j=j: L.friction[:, j, 1], "N",
             f"transverse friction on {what}"),
            (f"friction_{w}", lambda L, j=j: L.friction_resultant[:, j], "N",
             f"resultant friction on {what}"),
            (f"normal_load_{w}", lambda L, j=j: L.normal_load[:, j], "N",
             f"normal load on {what}"),
            (f"friction_limit_{w}", lambda L, j=j: L.friction_limit[:, j], "N",
             f"no-slip limit mu N of {what}"),
            (f"slip_ratio_{w}", lambda L, j=j: L.slip_ratio[:, j], "1",
             f"|friction| / (mu N) of {what}; slips at 1"),
        ]  # fmt: skip
    specs += [
        ("power", lambda L: L.power, "W", "mechanical power of the actuators"),
        ("energy", lambda L: L.energy, "J", "actuator energy since t = 0"),
        ("sign_regularised", lambda L: L.regularised.astype(jnp.int8), "1",
         "1 where a resisted rate is within 3 smooth-sign widths of zero (moments there "
         "depend on the regularisation)"),
    ]  # fmt: skip
    return specs


def loads_at(robot, q, qd, qdd):
    """One sample's inverse dynamics: actuator moments ``u`` (nu,), multipliers ``lam``
    (nc,), friction per contact (nw, 2), normal load per contact (nw,) and the linear
    solver's verdict."""
    B = robot.actuation()
    u, lam, result = inverse_dynamics(
        robot.kinetic_energy,
        robot.load_constraints,
        robot.passive_forces,
        B,
        q,
        qd,
        qdd,
        robot.actuated_coordinates,
    )
    friction, normal = robot.wheel_loads(q, qd, qdd, lam)
    return u, lam, friction, normal, result


def reaction_inverse(robot, q: Float[Array, "n nq"]) -> tuple[Array, lx.RESULTS]:
    """The inverse of each sample's reaction matrix $[B \\;\\; A(q)^T]$
    (`dynamics.reaction_matrix`), shape (n, nq, nq), with each inversion's verdict.
    It depends on the configuration alone: computed once along a geometry, it turns the
    inverse dynamics of any speed scale and any masses, inertias, resistances or gear ratios
    into one matrix-vector product per sample (`loads` with ``inverse``)."""
    B = robot.actuation()

    def one(q):
        inv = reaction_inverse_matrix(robot.load_constraints, B, q,
                                      robot.actuated_coordinates)  # fmt: skip
        ok = jnp.all(jnp.isfinite(inv))
        return inv, lx.RESULTS.where(ok, lx.RESULTS.successful, lx.RESULTS.singular)

    return jax.vmap(one)(q)


def loads(robot, motion: Motion, inverse: tuple[Array, lx.RESULTS] | None = None) -> Loads:
    """Inverse dynamics of ``robot`` along ``motion`` (pure, jittable, vmappable).

    ``inverse``: the `reaction_inverse` at the motion's configurations, if already known (the
    robot's kinematic parameters and the motion's ``q`` must be those it was computed for);
    then each sample costs one matrix-vector product instead of a linear solve."""
    if inverse is None:
        one = lambda q, qd, qdd: loads_at(robot, q, qd, qdd)
        u, lam, _, _, results = jax.vmap(one)(motion.q, motion.qd, motion.qdd)
        return loads_from_solution(robot, motion, jnp.concatenate([u, lam], axis=1), results)
    inv, results = inverse
    lhs_at = lambda q, qd, qdd: dynamics_lhs(robot.kinetic_energy, robot.passive_forces,
                                             q, qd, qdd)  # fmt: skip
    lhs = jax.vmap(lhs_at)(motion.q, motion.qd, motion.qdd)
    return loads_from_solution(robot, motion, jnp.einsum("nij,nj->ni", inv, lhs), results)


def loads_from_solution(robot, motion: Motion, x: Float[Array, "n nq"], results,
                        also_ok=True, wheel=None, energy=None) -> Loads:  # fmt: skip
    """The `Loads` along ``motion`` from each sample's solution ``x`` = (u, lambda) of the
    reaction system and the solves' verdicts ``results`` (per sample); ``also_ok``: a further
    condition for `Loads.ok` (where false, every float output is NaN). ``wheel``: the
    (friction, normal load) of every sample if the caller formed them (else
    `AbstractRobot.wheel_loads`); ``energy``: the energy at every sample if the caller
    integrated it (else the trapezoid over the samples)."""
    B = robot.actuation()
    nu = B.shape[1]
    u, lam = x[:, :nu], x[:, nu:]
    if wheel is None:
        wheel = jax.vmap(robot.wheel_loads)(motion.q, motion.qd, motion.qdd, lam)
    friction, normal = wheel
    failed = results != lx.RESULTS.successful
    result = jax.tree.map(lambda r: r[jnp.argmax(failed)], results)  # the first failure, if any
    power = jnp.sum(u * (motion.qd @ B), axis=-1)
    if energy is None:
        dt = jnp.diff(motion.t)
        energy = jnp.concatenate([jnp.zeros(1),
                                  jnp.cumsum(0.5 * (power[1:] + power[:-1]) * dt)])  # fmt: skip
    idx = [robot.coordinate_names.index(c) for c in robot.smooth_sign_coordinates]
    near_zero = jnp.abs(motion.qd[:, idx]) < REGULARISED_WIDTHS * robot.sign_width
    regularised = jnp.any(near_zero, axis=1) if idx else jnp.zeros(motion.t.shape, dtype=bool)
    ratios = robot.gear_ratios()
    # The outputs that the others are formed from are checked: the rest are their products
    # with finite parameters (gear ratios, mu) and sums (energy: of the power, or the
    # caller's integral, whose inputs the caller checks).
    primary = dict(u=u, lam=lam, friction=friction, normal_load=normal, power=power)
    finite = jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in primary.values()]))
    ok = motion.ok & ~jnp.any(failed) & finite & also_ok
    floats = dict(
        primary, energy=energy, u_motor=u / ratios, drive=robot.drive_torque(u),
        drive_motor=robot.drive_torque(u) / robot.drive_gear_ratio(),
        friction_limit=robot.mu * normal,
    )  # fmt: skip
    floats = {k: jnp.where(ok, x, jnp.nan) for k, x in floats.items()}
    return Loads(t=motion.t, **floats, normal_load_static=robot.normal_loads(),
                 regularised=regularised, result=result, ok=ok,
                 robot_type=type(robot))  # fmt: skip
