r"""The interface every robot implements, and what the library derives from it.

A robot is an `eqx.Module` whose physical parameters are array leaves. Its kinematics is a
driftless ODE in the distance $\sigma$ travelled by point A (docs/models.md):
the *geometry state* ``y`` holds the path parameter $s$ of the sensor point E first, then
whatever the robot integrates. From ``y`` the robot builds its generalised coordinates ``q``;
rates and accelerations follow by the chain rule (`nonholo`). For the dynamics the
robot provides its kinetic energy, Pfaffian constraints, generalised forces, actuator map,
ground forces and normal loads. docs/robots.md walks through adding a robot.

What the generic code needs beyond the declarations (which coordinates the actuators drive,
which actuators make up the drive moment, which contacts carry the same loads) the library
reads off the declarations themselves (`derive_structure`), by evaluating them eagerly on
concrete values: no robot states it.
"""

from __future__ import annotations

import abc
from typing import ClassVar, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..._checks import check_positive
from ..._types import Array
from ..paths import Path


class Coordinate(NamedTuple):
    """A generalised coordinate: its name in ``q``, its unit, what it is, and whether it is
    written out (with its rate ``<name>_dot`` and acceleration ``<name>_ddot``)."""

    name: str
    units: str
    description: str
    report: bool = False


class Part(NamedTuple):
    """A named part of a robot (wheel, point, wheel-ground contact): its label, as in the
    output names (``omega_<name>``, ``x_<name>``, ``slip_ratio_<name>``), and what it is."""

    name: str
    description: str


class Actuator(NamedTuple):
    """An actuator: its name (as in the equations), the output series of its moment at the
    wheel or joint, the output series at the motor (moment / gear ratio; ``None`` if it has
    no motor of its own), and what it is."""

    name: str
    series: str
    motor_series: str | None
    description: str


class AbstractRobot(eqx.Module):
    """Base class of the robot models.

    A robot declares its parts; everything downstream (output series, netCDF variables,
    figures, command-line choices) is built from these declarations and never branches on
    the robot's kind. Class attributes (structure, not parameters):

    - `kind`: the robot's name on the command line (``"three_wheel"``, ``"two_wheel"``).
    - `state_names`: names of the geometry state ``y`` (``y[0]`` is always ``s_E``).
    - `coordinate_parts`: the generalised coordinates ``q`` (`Coordinate`: name, unit,
      meaning, whether it is written out).
    - `wheels`: the wheels whose angular speeds `wheel_speeds` returns, in that order.
    - `point_parts`: the points `points` returns; ``"A"`` (the point whose speed the profile
      prescribes) and ``"E"`` (the sensor point on the guide path) are always among them.
    - `actuators`: the actuators, in the order of the columns of `actuation`.
    - `contacts`: the wheel-ground contacts whose friction `friction_forces` returns.
    - `smooth_sign_coordinates`: coordinates whose rate enters a resistance through the
      smooth sign tanh(rate / sign_width); where such a rate is within a few widths of zero
      the resistance, and any moment that balances it, depends on the regularisation.
    - `kinematic_fields`: the parameters the geometry depends on (`initial_state`,
      `geometry_rhs`, `kinematic_margin`); a sweep over any other parameter reuses the
      solved geometry.
    - `kinematics_panels`: the kinematics figure, panel by panel: (series names, axis label).
    - `positive_fields`: the parameters that must be > 0 (checked at construction; `mu` and
      `sign_width` always are).

    Parameters every robot has (fields of its own): `mu`, the sliding friction coefficient of
    its contacts (the no-slip limit mu N), and `sign_width`, the width of `smooth_sign`.

    Derived from these for convenience: `coordinate_names`, `wheel_names`, `point_names`,
    `actuator_names`, `wheel_contacts` (tuples of the parts' names). Derived by evaluating
    the declarations (`derive_structure`): `actuated_coordinates`, `drive_actuators`,
    `drive_actuator`, `drive_gear_ratio`.
    """

    kind: ClassVar[str]
    state_names: ClassVar[tuple[str, ...]]
    coordinate_parts: ClassVar[tuple[Coordinate, ...]]
    wheels: ClassVar[tuple[Part, ...]]
    point_parts: ClassVar[tuple[Part, ...]]
    actuators: ClassVar[tuple[Actuator, ...]]
    contacts: ClassVar[tuple[Part, ...]]
    smooth_sign_coordinates: ClassVar[tuple[str, ...]] = ()
    kinematic_fields: ClassVar[tuple[str, ...]] = ()
    kinematics_panels: ClassVar[tuple[tuple[tuple[str, ...], str], ...]] = ()
    positive_fields: ClassVar[tuple[str, ...]] = ()

    coordinate_names: ClassVar[tuple[str, ...]]
    wheel_names: ClassVar[tuple[str, ...]]
    point_names: ClassVar[tuple[str, ...]]
    actuator_names: ClassVar[tuple[str, ...]]
    wheel_contacts: ClassVar[tuple[str, ...]]

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        for derived, parts in (
            ("coordinate_names", "coordinate_parts"),
            ("wheel_names", "wheels"),
            ("point_names", "point_parts"),
            ("actuator_names", "actuators"),
            ("wheel_contacts", "contacts"),
        ):
            if parts in cls.__dict__:
                setattr(cls, derived, tuple(p.name for p in cls.__dict__[parts]))
        if "point_parts" in cls.__dict__:
            missing = {"A", "E"} - set(cls.point_names)
            if missing:
                raise TypeError(f"{cls.__name__}.point_parts must include {sorted(missing)}")

    def __check_init__(self):
        # mu and sign_width are every robot's; the robot names its other positive fields
        for name in dict.fromkeys((*self.positive_fields, "mu", "sign_width")):
            check_positive(type(self).__name__, name, getattr(self, name))

    # -- kinematics --------------------------------------------------------------------------
    @abc.abstractmethod
    def initial_state(self, path: Path, s0) -> Array:
        """Geometry state with E at arc length ``s0`` of the path and the robot aligned with
        the path heading there (steering straight)."""

    @abc.abstractmethod
    def geometry_rhs(self, y: Array, theta_p: Array) -> Array:
        """dy/dsigma: the kinematic state derivative per metre travelled by A, given the path
        heading ``theta_p`` at E's arc length ``y[0]``."""

    def kinematic_margin(self, y: Array, theta_p: Array) -> Array:
        """Positive while the kinematics is regular at state ``y``; the geometry solve stops
        (status infeasible) where it reaches 0, e.g. a steering angle near 90 deg on a path
        too tight for the robot. The default never stops."""
        return jnp.ones_like(y[0])

    @abc.abstractmethod
    def coordinates(self, y: Array, theta_p: Array) -> Array:
        """Generalised coordinates q from the geometry state (and the path heading at E)."""

    @abc.abstractmethod
    def wheel_speeds(self, q: Array, qd: Array) -> Array:
        """Angular speeds of the wheels, in `wheels` order (rad/s)."""

    @abc.abstractmethod
    def points(self, q: Array) -> dict[str, Array]:
        """Positions (m) of the points in `point_parts`, keyed by name (``"A"``, ``"E"``, ...)."""

    @abc.abstractmethod
    def constraints(self, q: Array) -> Array:
        """Pfaffian no-slip constraint matrix A(q), such that A(q) qd = 0 (shape (nc, nq))."""

    # -- dynamics (the constrained-Lagrange engine, `dynamics`, uses these) ------------
    #: Sliding friction coefficient of the wheel-ground contacts (-): a contact slips where
    #: its friction reaches mu times its normal load.
    mu: eqx.AbstractVar[Array]
    #: Width of the smooth sign of the resistances, `smooth_sign` (rad/s or m/s).
    sign_width: eqx.AbstractVar[Array]

    @abc.abstractmethod
    def kinetic_energy(self, q: Array, qd: Array) -> Array:
        """Kinetic energy T(q, qd) (J)."""

    @abc.abstractmethod
    def load_constraints(self, q: Array) -> Array:
        """The rows of A(q) whose multipliers are ground forces (shape (nc', nq))."""

    @abc.abstractmethod
    def passive_forces(self, q: Array, qd: Array) -> Array:
        """Generalised resistance forces Q(q, qd) (rolling, steering) (N m or N)."""

    @abc.abstractmethod
    def actuation(self) -> Array:
        """Actuator map B (nq, nu): column j is the generalised force of unit moment j."""

    def contact_forces(self, q: Array, lam: Array) -> dict[str, Array]:
        """Per wheel contact: (circumferential, transverse) ground force from the multipliers,
        for a robot whose friction forces depend on the multipliers alone (each contact its
        own multipliers). A robot whose contacts share a lumped force overrides
        `friction_forces` instead."""
        raise NotImplementedError(
            f"{type(self).__name__} must define contact_forces or friction_forces"
        )

    @abc.abstractmethod
    def normal_loads(self) -> Array:
        """Static normal load of each wheel contact, in `wheel_contacts` order (N)."""

    def dynamic_normal_loads(self, q: Array, qd: Array, qdd: Array) -> Array:
        """Normal load of each wheel contact at one sample of the motion (N), with any load
        transfer by the accelerations. The default: the static `normal_loads`.

        Contract: affine in the accelerations, so that at the same configuration with rates
        ``c qd`` and accelerations ``c**2 qdd`` (a speed scale c) it equals ``static + c**2
        (value at (qd, qdd) - static)``: `nonholo.run_scaled` forms the loads of
        every speed scale that way. (A rigid body's d'Alembert forces are affine in its
        acceleration, which is affine in qdd and quadratic in qd.)"""
        del q, qd, qdd
        return self.normal_loads()

    def friction_forces(self, q: Array, qdd: Array, lam: Array, normal: Array) -> Array:
        """Ground friction (circumferential, transverse) of each wheel contact (nw, 2) (N)
        at configuration ``q`` and accelerations ``qdd``, from the multipliers ``lam`` and
        the contacts' normal loads ``normal``. Contract: linear in (``lam``, ``qdd``) at
        fixed ``q``, and independent of ``normal`` unless the robot's `axle_share` is the
        optimistic bound (then the affine analyses check what they need:
        `friction_cones_problem`). The default: `contact_forces`."""
        del qdd, normal
        forces = self.contact_forces(q, lam)
        return jnp.stack([forces[w] for w in self.wheel_contacts])

    def wheel_loads(self, q: Array, qd: Array, qdd: Array, lam: Array) -> tuple[Array, Array]:
        """Per wheel contact, in `wheel_contacts` order: the ground friction (circumferential,
        transverse) (nw, 2) and the normal load (nw,) (N) at one sample of the motion:
        `friction_forces` under the `dynamic_normal_loads`."""
        normal = self.dynamic_normal_loads(q, qd, qdd)
        return self.friction_forces(q, qdd, lam, normal), normal

    def friction_cones(self, q: Array, qd: Array, qdd: Array, lam: Array
                       ) -> tuple[Array, Array, Array]:  # fmt: skip
        """The no-slip conditions of one sample as friction cones |F_c| <= mu N_c, with F_c
        and N_c affine in the multipliers and the accelerations (what the closed-form
        envelope and the time-optimal profile need, `nonholo.envelope`, `nonholo.fastest`):
        force (nc, 2), load (nc,), and every wheel's normal load (nw,) for the tip condition
        N >= 0. The default: one cone per wheel contact (`wheel_loads`); a robot whose
        optimistic split shares a lumped force between wheels by their loads groups them."""
        F, N = self.wheel_loads(q, qd, qdd, lam)
        return F, N, N

    def friction_cones_problem(self) -> str | None:
        """Why `friction_cones` would not be affine for these parameters, or None."""
        return None

    @abc.abstractmethod
    def gear_ratios(self) -> Array:
        """Gear ratio of each actuator (motor moment = moment / ratio)."""

    @abc.abstractmethod
    def drive_torque(self, u: Array) -> Array:
        """The robot's drive moment from the actuator moments (N m)."""

    def smooth_sign(self, x):
        """tanh(x / sign_width): the sign of a rate, smooth so that loads are differentiable."""
        return jnp.tanh(x / self.sign_width)

    # -- derived from the declarations (`derive_structure`); no robot states these ---------
    @property
    def actuated_coordinates(self) -> tuple[int, ...] | None:
        """Where each actuator drives one coordinate of its own (`actuation` is exactly a
        selection of the identity's columns): the index in ``q`` of actuator j's coordinate.
        The inverse dynamics then eliminates only the multipliers' square system
        (`dynamics.solve_reactions`); None: the whole reaction system."""
        return derive_structure(self).actuated_coordinates

    @property
    def drive_actuators(self) -> tuple[int, ...]:
        """The actuators whose moments enter the drive moment (`drive_torque`)."""
        return derive_structure(self).drive_actuators

    @property
    def drive_actuator(self) -> int | None:
        """The actuator whose moment the drive moment is, where it is one actuator's (then
        the drive moment's peak is that actuator's, not searched again); None where the
        drive moment combines several."""
        return derive_structure(self).drive_actuator

    def drive_gear_ratio(self) -> Array:
        """The gear ratio of the drive: the drive moment at the motor side is `drive_torque`
        over it. That of the first actuator in `drive_actuators` (the drive's actuators are
        taken to share one ratio, as the two-wheeled robot's two drive motors do)."""
        return self.gear_ratios()[self.drive_actuators[0]]


class Structure(NamedTuple):
    """What the library reads off a robot's declarations (`derive_structure`).

    - `actuated_coordinates`: the coordinate each actuator drives, where `actuation` is a
      selection of the identity's columns at every probe; else None.
    - `drive_actuators`: the actuators with a nonzero coefficient in `drive_torque` (linear
      in the moments) at some probe.
    - `drive_actuator`: k where `drive_torque` returns actuator k's moment itself (bit for bit)
      at every probe; else None."""

    actuated_coordinates: tuple[int, ...] | None
    drive_actuators: tuple[int, ...]
    drive_actuator: int | None


#: How many probes `derive_structure` evaluates, and the seed of their random values.
PROBES, PROBE_SEED = 3, 20240607
_STRUCTURES: dict = {}
_CACHE_SIZE = 256


def _probe_key(robot):
    """The cache key of a robot's structure: its class, its tree structure (static fields
    included), and per leaf its shape and dtype, and its value where it is concrete. None
    where a part is not hashable (then nothing is cached)."""
    leaves, treedef = jax.tree_util.tree_flatten(robot)
    key = [type(robot), treedef]
    for x in leaves:
        if isinstance(x, jax.core.Tracer):
            key.append(("traced", np.shape(x), str(x.dtype)))
        else:
            a = np.asarray(x)
            key.append(("value", a.shape, str(a.dtype), a.tobytes()))
    try:
        hash(tuple(key))
    except TypeError:
        return None
    return tuple(key)


def _probes(robot, rng):
    """`PROBES` copies of ``robot`` on concrete values: its concrete leaves as they are, each
    traced leaf (a swept or differentiated parameter) at a generic value, random in [0.5, 2)
    and drawn anew for each probe. Built without ``__init__`` (no checks: a generic value need
    not be a valid design; the structure is read, not the physics)."""
    leaves, treedef = jax.tree_util.tree_flatten(robot)
    for _ in range(PROBES):
        new = []
        for x in leaves:
            if not isinstance(x, jax.core.Tracer):
                new.append(x)
                continue
            shape, dtype = np.shape(x), np.dtype(x.dtype)
            if np.issubdtype(dtype, np.floating):
                new.append(rng.uniform(0.5, 2.0, size=shape).astype(dtype))
            else:
                new.append(np.ones(shape, dtype))
        yield jax.tree_util.tree_unflatten(treedef, new)


def _selection(B: np.ndarray) -> tuple[int, ...] | None:
    """The rows of a selection of the identity's columns (one entry per column, exactly 1,
    in distinct rows), else None."""
    rows = []
    for j in range(B.shape[1]):
        nz = np.flatnonzero(B[:, j])
        if len(nz) != 1 or B[nz[0], j] != 1.0:
            return None
        rows.append(int(nz[0]))
    return tuple(rows) if len(set(rows)) == len(rows) else None


def _probe_program(probe, nu: int):
    """One compiled program giving a probe's `actuation`, its `drive_torque` at each unit
    moment and at a moment ``u``: ``program(arrays, u)``, ``arrays`` the probe's array leaves
    (`eqx.partition`). Compiled apart from any trace in progress (its operations evaluated
    one by one compiled about twenty programs, 0.7 s of a command's start)."""
    arrays, static = eqx.partition(probe, eqx.is_array)

    def values(arrays, u):
        robot = eqx.combine(arrays, static)
        eye = jnp.eye(nu)
        unit = jnp.stack([jnp.asarray(robot.drive_torque(eye[j]), float) for j in range(nu)])
        return jnp.asarray(robot.actuation()), unit, jnp.asarray(robot.drive_torque(u), float)

    return jax.jit(values).lower(arrays, np.zeros(nu)).compile()


def _read_structure(robot) -> Structure:
    rng = np.random.default_rng(PROBE_SEED)
    name = type(robot).__name__
    nu = len(robot.actuators)
    selections, drive_coef, drive_is = set(), set(), set()
    program = None
    for probe in _probes(robot, rng):
        program = program or _probe_program(probe, nu)
        u = rng.normal(size=nu)
        B, unit, drive = (np.asarray(x) for x in program(eqx.filter(probe, eqx.is_array), u))
        B = B.astype(float)
        if B.shape != (len(robot.coordinate_names), nu):
            raise TypeError(
                f"{name}.actuation() has shape {B.shape}; the robot declares "
                f"{len(robot.coordinate_names)} coordinates and {nu} actuators"
            )
        selections.add(_selection(B))
        coef = [float(unit[j]) for j in range(nu)]
        drive_coef.update(j for j in range(nu) if coef[j] != 0.0)
        drive_is.add(tuple(j for j in range(nu) if drive == u[j]))
    if not drive_coef:
        raise TypeError(f"{name}.drive_torque depends on no actuator")
    drive_actuators = tuple(sorted(drive_coef))
    drive = drive_is.pop() if len(drive_is) == 1 else ()
    return Structure(
        actuated_coordinates=selections.pop() if len(selections) == 1 else None,
        drive_actuators=drive_actuators,
        drive_actuator=drive[0] if len(drive) == 1 and drive == drive_actuators else None,
    )


def derive_structure(robot) -> Structure:
    """The `Structure` of ``robot``, read off its declarations by evaluating them on concrete
    values (one small program of their own, also while ``robot`` is being traced) at `PROBES`
    probes: `actuation`, and `drive_torque` at unit and at random moments. Each probe takes
    the robot's concrete parameters as they are and its traced ones at generic random values,
    so a structure that holds only at special values of a traced parameter is not seen (the
    safe side: the general path is taken). Cached per class, tree structure and concrete
    values."""
    key = _probe_key(robot)
    if key is None:
        return _read_structure(robot)
    if key not in _STRUCTURES:
        if len(_STRUCTURES) >= _CACHE_SIZE:
            _STRUCTURES.clear()
        _STRUCTURES[key] = _read_structure(robot)
    return _STRUCTURES[key]


#: How the lumped force of a rigid axle is shared between its two wheels (`axle_share` of
#: the robots; docs/models.md, "How the axle shares its force"):
#:
#: - ``"equal"`` (the default): the circumferential forces as the drive shares them (an open
#:   differential: equal drive moments; one motor per wheel: each wheel its own), and the
#:   axle's lateral force in equal halves, the end of the range of real tyres that loads the
#:   lighter wheel the most;
#: - ``"optimistic_bound"``: the whole lumped force in proportion to the two wheels' loads,
#:   so that both use the same share of mu N: the most favourable split, whose slip-safe
#:   speeds are upper bounds, not safe values.
AXLE_SHARES = ("equal", "optimistic_bound")


def axle_share_field(default: str = "equal"):
    """The robots' `axle_share` field: structure (a choice of model), not a number."""
    return eqx.field(static=True, default=default)


def check_axle_share(owner: str, value) -> None:
    if value not in AXLE_SHARES:
        raise ValueError(
            f"{owner}.axle_share: unknown rule {value!r}; accepted: {', '.join(AXLE_SHARES)}"
        )


#: The kinematics counts as singular (the path is infeasible for the robot) when an angle whose
#: cosine divides the rates (steering angle, E-tracking angle) comes within 3 deg of 90 deg.
SINGULAR_COS = float(np.sin(np.radians(3.0)))


def make_preset(cls, name: str, params: dict, overrides: dict):
    """Build ``cls(**params)`` with ``overrides`` applied, refusing unknown names."""
    unknown = set(overrides) - set(params)
    if unknown:
        raise ValueError(
            f"{name}: unknown parameter(s) {sorted(unknown)}; accepted: {sorted(params)}"
        )
    return cls(**{**params, **overrides})


def body_axes_acceleration(q: Array, qd: Array, qdd: Array, h) -> Array:
    """Acceleration (forward, left) in body axes (m/s^2) of the point at ``h`` ahead of A
    on the body axis, for coordinates that start with (x_A, y_A, gamma):
    a_x = x_A'' cos(gamma) + y_A'' sin(gamma) - h gamma'^2,
    a_y = -x_A'' sin(gamma) + y_A'' cos(gamma) + h gamma''."""
    gamma, gd, gdd = q[2], qd[2], qdd[2]
    c, s = jnp.cos(gamma), jnp.sin(gamma)
    return jnp.stack([qdd[0] * c + qdd[1] * s - h * gd**2,
                      -qdd[0] * s + qdd[1] * c + h * gdd])  # fmt: skip


def e(theta):
    """Unit vector (cos theta, sin theta)."""
    return jnp.stack([jnp.cos(theta), jnp.sin(theta)])


def n(theta):
    """Unit normal (-sin theta, cos theta)."""
    return jnp.stack([-jnp.sin(theta), jnp.cos(theta)])
