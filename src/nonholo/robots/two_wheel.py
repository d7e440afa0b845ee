r"""Two-wheeled robot (Pioneer 2-DX): differential drive with a trailing caster wheel.

Geometry (MODELS.md section 2): A is the midpoint of the driving axle (wheel 2 left, wheel 3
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

from .._checks import as_float, check_value
from .._types import Array
from ..paths import Path
from .base import AbstractRobot, e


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
    """

    r: Array = _f()
    l2: Array = _f()
    r2: Array = _f()
    l1: Array = _f()
    l: Array = _f()
    mu: Array = _f()
    g: Array = _f()

    kind: ClassVar[str] = "two_wheel"
    state_names: ClassVar[tuple[str, ...]] = (
        "s_E", "x_A", "y_A", "gamma", "alpha_2", "alpha_3", "alpha_4",
    )  # fmt: skip
    coordinate_names: ClassVar[tuple[str, ...]] = (
        "x_A", "y_A", "gamma", "alpha_2", "alpha_3", "beta", "alpha_4",
    )  # fmt: skip
    positive_fields: ClassVar[tuple[str, ...]] = ("r", "l2", "r2", "l1", "l", "mu", "g")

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

    def steady_circle(self, radius) -> dict[str, Array]:
        """Steady state with E on a circle of ``radius`` (m): theta (rad) with
        sin(theta) = l1 / R, and dgamma/dsigma = 1 / sqrt(R^2 - l1^2) (1/m)."""
        check_value("TwoWheelRobot.steady_circle", "radius", radius, low=0.0)
        return {
            "theta": jnp.arcsin(self.l1 / radius),
            "gamma_s": 1.0 / jnp.sqrt(radius**2 - self.l1**2),
        }


def pioneer_2dx(**overrides) -> TwoWheelRobot:
    """The Pioneer 2-DX of the paper (MODELS.md section 2). The paper's Table 2 is missing,
    so every value is an assumption, documented here:

    - r = 0.0825 m: the Pioneer 2-DX's 16.5 cm driving wheels.
    - l2 = 0.165 m: half track of the Pioneer 2-DX.
    - r2 = r / 3: the paper says the driving wheels' diameter is 3x the trailing wheel's.
    - l1 = 0.20 m: A -> E, fitted to the paper's frame-rate plateau (0.251 rad/s on A1;
      admissible 0.13 .. 0.22 m).
    - l = 0.20 m: axle -> trailing wheel contact.
    - mu = 0.5: rubber tyre on a dry indoor floor (not in the paper).
    """
    params = dict(r=0.0825, l2=0.165, r2=0.0825 / 3.0, l1=0.20, l=0.20, mu=0.5, g=9.81)
    unknown = set(overrides) - set(params)
    if unknown:
        raise ValueError(
            f"pioneer_2dx: unknown parameter(s) {sorted(unknown)}; accepted: {sorted(params)}"
        )
    params.update(overrides)
    return TwoWheelRobot(**params)
