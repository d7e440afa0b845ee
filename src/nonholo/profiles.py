r"""Speed profiles of point A: speed $v(t)$ (m/s), acceleration $a(t)$ (m/s^2) and distance
travelled $\sigma(t) = \int_0^t v\,dt$ (m), all in closed form and differentiable in the
profile's parameters.

Both profiles are piecewise linear in speed; `TrapezoidProfile` computes its knots from
cruise speed, accelerations and distance and then shares the evaluation of `KnotProfile`.
Before the first knot and after the last the speed is held constant.
"""

from __future__ import annotations

import abc

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from ._checks import as_float, check_positive, check_value, concrete
from ._types import Array, Scalar, ScalarLike


def _pwl(t_knots, v_knots, t):
    """Speed, acceleration and distance of a piecewise-linear speed profile at time ``t``.

    Zero-length intervals (equal consecutive knot times) are allowed and carry no distance.
    """
    t = as_float(t)
    dt = jnp.diff(t_knots)
    dv = jnp.diff(v_knots)
    safe_dt = jnp.where(dt > 0, dt, 1.0)
    slope = jnp.where(dt > 0, dv / safe_dt, 0.0)
    seg_dist = 0.5 * (v_knots[:-1] + v_knots[1:]) * dt
    cum = jnp.concatenate([jnp.zeros(1), jnp.cumsum(seg_dist)])
    n = t_knots.shape[0]
    # Interval index: last knot with t_knot <= t, restricted to [0, n-2].
    idx = jnp.clip(jnp.sum(t >= t_knots[1:]), 0, n - 2)
    tau = jnp.clip(t - t_knots[idx], 0.0, jnp.maximum(dt[idx], 0.0))
    v_at = v_knots[idx] + slope[idx] * tau
    dist = cum[idx] + v_knots[idx] * tau + 0.5 * slope[idx] * tau**2
    before = t < t_knots[0]
    after = t > t_knots[-1]
    inside = ~(before | after)
    v = jnp.where(before, v_knots[0], jnp.where(after, v_knots[-1], v_at))
    a = jnp.where(inside & (t < t_knots[-1]), slope[idx], 0.0)
    dist = jnp.where(before, v_knots[0] * (t - t_knots[0]), dist)
    dist = jnp.where(after, cum[-1] + v_knots[-1] * (t - t_knots[-1]), dist)
    return v, a, dist


class AbstractProfile(eqx.Module):
    """Speed profile of point A. Time ``t`` in s, distances from the first knot."""

    @abc.abstractmethod
    def knots(self) -> tuple[Array, Array]:
        """Knot times (s) and speeds (m/s) of the piecewise-linear profile."""

    def speed(self, t) -> Scalar:
        """Speed of A, v(t) (m/s)."""
        return _pwl(*self.knots(), t)[0]

    def acceleration(self, t) -> Scalar:
        """Acceleration of A, a(t) = dv/dt (m/s^2); right-continuous at knots."""
        return _pwl(*self.knots(), t)[1]

    def distance(self, t) -> Scalar:
        """Distance travelled by A since the first knot, sigma(t) (m)."""
        return _pwl(*self.knots(), t)[2]

    def evaluate(self, t) -> tuple[Scalar, Scalar, Scalar]:
        """``(v, a, sigma)`` at time ``t``."""
        return _pwl(*self.knots(), t)

    @property
    def duration(self) -> Scalar:
        """Time of the last knot (s)."""
        return self.knots()[0][-1]

    @property
    def jump_times(self) -> Array:
        """Knot times, where the acceleration jumps (s)."""
        return self.knots()[0]


class KnotProfile(AbstractProfile):
    """Speed piecewise linear through knots ``(t[i], v[i])``: strictly increasing times (s),
    non-negative speeds (m/s). The robot drives forwards only."""

    t: Array
    v: Array

    def __init__(self, t, v):
        self.t = as_float(t)
        self.v = as_float(v)

    def __check_init__(self):
        if self.t.ndim != 1 or self.v.ndim != 1 or self.t.shape != self.v.shape:
            raise ValueError(
                "KnotProfile.t and KnotProfile.v must be 1-D of the same length, got shapes "
                f"{self.t.shape} and {self.v.shape}"
            )
        if self.t.shape[0] < 2:
            raise ValueError("KnotProfile needs at least 2 knots")
        check_value("KnotProfile", "t", self.t)
        check_value("KnotProfile", "v", self.v, low=0.0, low_open=False)
        t = concrete(self.t)
        if t is None:  # traced: checked where it was built
            return
        if np.any(np.diff(t) <= 0):
            raise ValueError(f"KnotProfile.t must be strictly increasing, got {t.tolist()}")

    def knots(self):
        return self.t, self.v


class TrapezoidProfile(AbstractProfile):
    """Point-to-point move: accelerate at ``accel`` (m/s^2) to ``cruise_speed`` (m/s), cruise,
    decelerate at ``decel`` (m/s^2) to rest after ``distance`` (m), starting at ``t_start`` (s)
    and holding rest for ``dwell`` s afterwards. If the distance is too short to reach the
    cruise speed the move is triangular with peak speed sqrt(2 D a d / (a + d))."""

    cruise_speed: Array
    accel: Array
    decel: Array
    distance_: Array
    t_start: Array
    dwell: Array

    def __init__(self, cruise_speed, accel, decel, distance, t_start=0.0, dwell=0.0):
        self.cruise_speed = as_float(cruise_speed)
        self.accel = as_float(accel)
        self.decel = as_float(decel)
        self.distance_ = as_float(distance)
        self.t_start = as_float(t_start)
        self.dwell = as_float(dwell)

    def __check_init__(self):
        for name in ("cruise_speed", "accel", "decel"):
            check_positive("TrapezoidProfile", name, getattr(self, name))
        check_positive("TrapezoidProfile", "distance", self.distance_)
        check_value("TrapezoidProfile", "t_start", self.t_start)
        check_value("TrapezoidProfile", "dwell", self.dwell, low=0.0, low_open=False)

    def knots(self):
        a, d, D = self.accel, self.decel, self.distance_
        v_peak = jnp.minimum(self.cruise_speed, jnp.sqrt(2.0 * D * a * d / (a + d)))
        t_acc = v_peak / a
        t_dec = v_peak / d
        cruise = jnp.maximum(D - 0.5 * v_peak**2 / a - 0.5 * v_peak**2 / d, 0.0)
        t_cruise = cruise / v_peak
        t1 = self.t_start + t_acc
        t2 = t1 + t_cruise
        t3 = t2 + t_dec
        t = jnp.stack([self.t_start, t1, t2, t3, t3 + self.dwell])
        zero = jnp.zeros_like(v_peak)
        v = jnp.stack([zero, v_peak, v_peak, zero, zero])
        return t, v


def paper_profile() -> KnotProfile:
    """The paper's speed profile of A (MODELS.md section 1), 0 .. 40 s."""
    return KnotProfile(
        t=[0.0, 5.0, 18.5, 21.5, 30.0, 37.5, 40.0],
        v=[0.0, 0.5, 0.5, 1.0, 1.0, 0.0, 0.0],
    )


__all__ = ["AbstractProfile", "KnotProfile", "TrapezoidProfile", "paper_profile", "ScalarLike"]
