r"""The interface every robot implements.

A robot is an `eqx.Module` whose physical parameters are array leaves. Its kinematics is a
driftless ODE in the distance $\sigma$ travelled by point A (MODELS.md sections 2-3):
the *geometry state* ``y`` holds the path parameter $s$ of the sensor point E first, then
whatever the robot integrates. From ``y`` the robot builds its generalised coordinates ``q``;
rates and accelerations follow by the chain rule (`nonholo.motion`). For the dynamics the
robot provides its kinetic energy, Pfaffian constraints and generalised forces.
"""

from __future__ import annotations

import abc
from typing import ClassVar

import equinox as eqx
import jax.numpy as jnp

from .._checks import check_positive
from .._types import Array
from ..paths import Path


class AbstractRobot(eqx.Module):
    """Base class of the robot models.

    Class attributes (structure, not parameters):

    - `kind`: the robot's name on the command line (``"three_wheel"``, ``"two_wheel"``).
    - `state_names`: names of the geometry state ``y`` (``y[0]`` is always ``s_E``).
    - `coordinate_names`: names of the generalised coordinates ``q``.
    - `wheel_names`: the wheels whose angular speeds `wheel_speeds` returns.
    """

    kind: ClassVar[str]
    state_names: ClassVar[tuple[str, ...]]
    coordinate_names: ClassVar[tuple[str, ...]]
    wheel_names: ClassVar[tuple[str, ...]] = ("2", "3", "4")
    positive_fields: ClassVar[tuple[str, ...]] = ()

    def __check_init__(self):
        for name in self.positive_fields:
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

    @abc.abstractmethod
    def coordinates(self, y: Array, theta_p: Array) -> Array:
        """Generalised coordinates q from the geometry state (and the path heading at E)."""

    @abc.abstractmethod
    def wheel_speeds(self, q: Array, qd: Array) -> Array:
        """Angular speeds of wheels 2, 3 (driven, 2 on the left) and 4 (rad/s)."""

    @abc.abstractmethod
    def points(self, q: Array) -> dict[str, Array]:
        """Positions (m) of A, E and wheel 4: keys ``"A"``, ``"E"``, ``"4"``."""

    @abc.abstractmethod
    def constraints(self, q: Array) -> Array:
        """Pfaffian no-slip constraint matrix A(q), such that A(q) qd = 0 (shape (nc, nq))."""

    # -- dynamics (the constrained-Lagrange engine, `nonholo.lagrange`, uses these) ------------
    actuator_names: ClassVar[tuple[str, ...]]
    wheel_contacts: ClassVar[tuple[str, ...]]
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

    @abc.abstractmethod
    def contact_forces(self, q: Array, lam: Array) -> dict[str, Array]:
        """Per wheel contact: (circumferential, transverse) ground force from the multipliers."""

    @abc.abstractmethod
    def normal_loads(self) -> Array:
        """Static normal load of each wheel contact, in `wheel_contacts` order (N)."""

    @abc.abstractmethod
    def gear_ratios(self) -> Array:
        """Gear ratio of each actuator (motor moment = moment / ratio)."""

    @abc.abstractmethod
    def drive_torque(self, u: Array) -> Array:
        """The robot's drive moment from the actuator moments (N m)."""

    def smooth_sign(self, x):
        """tanh(x / sign_width): the sign of a rate, smooth so that loads are differentiable."""
        return jnp.tanh(x / self.sign_width)


def make_preset(cls, name: str, params: dict, overrides: dict):
    """Build ``cls(**params)`` with ``overrides`` applied, refusing unknown names."""
    unknown = set(overrides) - set(params)
    if unknown:
        raise ValueError(
            f"{name}: unknown parameter(s) {sorted(unknown)}; accepted: {sorted(params)}"
        )
    return cls(**{**params, **overrides})


def e(theta):
    """Unit vector (cos theta, sin theta)."""
    return jnp.stack([jnp.cos(theta), jnp.sin(theta)])


def n(theta):
    """Unit normal (-sin theta, cos theta)."""
    return jnp.stack([-jnp.sin(theta), jnp.cos(theta)])
