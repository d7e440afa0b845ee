r"""Speed profiles of point A: speed $v(t)$ (m/s), acceleration $a(t) = dv/dt$ (m/s^2) and
distance travelled $\sigma(t) = \int_0^t v\,dt$ (m), all in closed form and differentiable in
time and in every parameter of the profile.

Every profile is piecewise linear in speed through knots $(t_k, v_k)$, $k = 0, \dots, n-1$,
with $0 \le t_0 \le t_1 \le \dots \le t_{n-1}$ (`TrapezoidProfile` computes its knots from
cruise speed, accelerations and distance; `TimeScaledProfile` rescales another profile's).
Time runs from $t = 0$: before the first knot and after the last the speed is held, so there
are $n + 1$ pieces, $j = 0, \dots, n$,

$$[0, t_0), \quad [t_0, t_1), \quad \dots, \quad [t_{n-2}, t_{n-1}), \quad [t_{n-1}, \infty),$$

and on piece $j$, which starts at time $T_j$ with speed $V_j$, slope $S_j$ and distance
$C_j = \sigma(T_j)$ ($T_0 = 0$, $V_0 = v_0$, $S_0 = 0$, $C_0 = 0$; $S_n = 0$),

$$v = V_j + S_j \tau, \qquad a = S_j, \qquad \sigma = C_j + V_j \tau + \tfrac12 S_j \tau^2,
\qquad \tau = t - T_j .$$

So $\sigma(0) = 0$ always, also for a profile whose first knot lies after $t = 0$.

**Which side of a knot.** A time exactly on a knot belongs to the piece that *starts* there
(right-continuous, the default); with ``left=True`` it belongs to the piece that *ends* there.
With several knots at one time (the zero-length cruise of a triangular move), the right side is
the piece after all of them and the left side the piece before all of them; a zero-length
piece is never chosen. The piece is picked by comparisons of $t$ with the knots alone (no
``clip`` or ``where`` on $t$), and the value and every derivative, with respect to $t$ and to
every parameter (knot times and speeds, accelerations, cruise speed, distance, start time,
scale), are those of the chosen piece's formula: the one-sided derivatives of that side.
Speed and distance are continuous across a knot; the acceleration jumps, and so do the
derivatives of the speed with respect to parameters that move the knot. ``left`` may be a
traced boolean, so it can be chosen per sample under ``jax.vmap``.

All methods take one sample (a scalar ``t`` or ``sigma``); batch them with ``jax.vmap``.
"""

from __future__ import annotations

import abc

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from .._checks import as_float, check_positive, check_value, concrete
from .._types import Array, Bool, Scalar, ScalarLike

BoolLike = bool | Bool[Array, ""]


def _scalar(owner: str, name: str, x) -> Array:
    x = as_float(x)
    if x.ndim != 0:
        raise ValueError(
            f"{owner}: {name} must be a scalar (one sample; batch with jax.vmap), got shape "
            f"{x.shape}"
        )
    return x


def _pieces(t_knots, v_knots):
    r"""Start time $T_j$, speed $V_j$, slope $S_j$ and distance $C_j$ of the $n + 1$ pieces.

    Zero-length intervals (equal consecutive knot times) get slope 0 and carry no distance;
    the piece choice never selects them.
    """
    n = t_knots.shape[0]
    dt = jnp.diff(t_knots)
    has_length = dt > 0  # structure of the knots, not a boundary in t
    slope = jnp.where(has_length, jnp.diff(v_knots) / jnp.where(has_length, dt, 1.0), 0.0)
    seg_dist = 0.5 * (v_knots[:-1] + v_knots[1:]) * dt
    at_knots = v_knots[0] * t_knots[0] + jnp.concatenate([jnp.zeros(1), jnp.cumsum(seg_dist)])
    zero = jnp.zeros(1)
    T = jnp.concatenate([zero, t_knots])
    V = jnp.concatenate([v_knots[:1], v_knots])
    S = jnp.concatenate([zero, slope, zero])
    C = jnp.concatenate([zero, at_knots])
    assert T.shape == V.shape == S.shape == C.shape == (n + 1,)
    return T, V, S, C


def _piece(t_knots, t, left):
    """Index ``j`` in ``0..n`` of the piece that time ``t`` belongs to (see the module)."""
    left = jnp.asarray(left, dtype=bool)
    return jnp.sum(jnp.where(left, t > t_knots, t >= t_knots))


def _pwl(t_knots, v_knots, t, left):
    """``(v, a, sigma)`` of the piecewise-linear speed profile at time ``t``."""
    T, V, S, C = _pieces(t_knots, v_knots)
    j = _piece(t_knots, t, left)
    tau = t - T[j]
    return V[j] + S[j] * tau, S[j] + jnp.zeros_like(tau), C[j] + (V[j] + 0.5 * S[j] * tau) * tau


def _root(delta, v, slope):
    r"""Smallest $\tau \ge 0$ with $v \tau + \tfrac12 S \tau^2 = \Delta$, for $\Delta \ge 0$,
    $v \ge 0$ and $v + S \tau \ge 0$ on the piece, as

    $$\tau = \frac{2 \Delta}{v + \sqrt{v^2 + 2 S \Delta}},$$

    which, unlike $(-v + \sqrt{\cdot}) / S$, has no $0/0$ at $S = 0$ (it is $\Delta / v$
    there, and $\sqrt{2 \Delta / S}$ for $v = 0$). Where the denominator vanishes ($v = 0$
    and $S \Delta = 0$: A at rest) it returns $\tau = 0$, with derivative 0.
    """
    q = v**2 + 2.0 * slope * delta
    q_pos = q > 0
    root = jnp.where(q_pos, jnp.sqrt(jnp.where(q_pos, q, 1.0)), 0.0)
    den = v + root
    den_pos = den > 0
    return jnp.where(den_pos, 2.0 * delta / jnp.where(den_pos, den, 1.0), 0.0)


class AbstractProfile(eqx.Module):
    r"""Speed profile of point A, piecewise linear through its `knots`; time ``t`` in s from
    0, distance $\sigma$ in m from $t = 0$. ``left`` selects the side of a knot (module
    docstring): by default a time on a knot belongs to the piece that starts there."""

    @abc.abstractmethod
    def knots(self) -> tuple[Array, Array]:
        """Knot times (s, non-decreasing, >= 0) and speeds (m/s, >= 0) of the profile."""

    def evaluate(self, t: ScalarLike, left: BoolLike = False) -> tuple[Scalar, Scalar, Scalar]:
        r"""``(v, a, sigma)`` at time ``t``: speed (m/s), acceleration (m/s^2) and distance
        $\sigma(t) = \int_0^t v$ (m), by the formula of the piece ``t`` belongs to."""
        t = _scalar(type(self).__name__, "t", t)
        return _pwl(*self.knots(), t, left)

    def speed(self, t: ScalarLike, left: BoolLike = False) -> Scalar:
        """Speed of A, v(t) (m/s)."""
        return self.evaluate(t, left)[0]

    def acceleration(self, t: ScalarLike, left: BoolLike = False) -> Scalar:
        """Acceleration of A, a(t) = dv/dt (m/s^2): the slope of the piece ``t`` belongs to,
        so right-continuous at knots by default and left-continuous with ``left=True``."""
        return self.evaluate(t, left)[1]

    def distance(self, t: ScalarLike, left: BoolLike = False) -> Scalar:
        r"""Distance travelled by A since $t = 0$, $\sigma(t)$ (m)."""
        return self.evaluate(t, left)[2]

    def time_at_distance(self, sigma: ScalarLike, left: BoolLike = False) -> Scalar:
        r"""The earliest time $t^* \ge 0$ at which $\sigma(t^*) = $ ``sigma`` (s); ``+inf``
        if A stops before it gets there (a ``sigma`` less than $8\epsilon$ relative above the
        distance where it stops counts as reached), NaN for ``sigma < 0``.

        $\sigma(t)$ is non-decreasing, so $t^*$ lies in piece $j$ and
        $t^* = T_j + \tau$ with $\tau$ the root of $V_j \tau + \tfrac12 S_j \tau^2 = \sigma -
        C_j$ in the piece, taken in the form $\tau = 2 \Delta / (V_j + \sqrt{V_j^2 + 2 S_j
        \Delta})$, stable for every sign of $S_j$ including 0 (on a decelerating piece
        ($S_j < 0$) the same form is solved back from the piece's end, so that $\sqrt{\cdot}
        = v(t^*)$ is computed without cancellation when A comes to rest). When $t^*$ is a
        knot, ``left`` picks the piece as `evaluate` does: by default the one that starts at
        $t^*$, with ``left=True`` the one that ends there (same value to rounding;
        derivatives with respect to the parameters are those of that side's formula).

        Differentiable in ``sigma`` ($dt^*/d\sigma = 1 / v(t^*)$) and in the parameters, and
        vmappable (``left`` too). Where A is at rest at $t^*$ (a start from rest, an arrival)
        the one-sided derivative in ``sigma`` is infinite: the derivatives returned there are
        not meaningful.
        """
        sigma = _scalar(type(self).__name__, "sigma", sigma)
        left = jnp.asarray(left, dtype=bool)
        t_knots, v_knots = self.knots()
        T, V, S, C = _pieces(t_knots, v_knots)
        reach = jnp.where(v_knots[-1] > 0, jnp.inf, C[-1])
        # The total distance is a sum of rounded products (a move's nominal distance D may
        # come out 1 ulp short): a sigma less than 8 eps above it counts as reached, at rest.
        eps = jnp.finfo(C.dtype).eps
        sigma = jnp.where((sigma > reach) & (sigma <= reach * (1 + 8 * eps)), reach, sigma)
        # Piece j >= 1 starts at T_j. t* > T_j iff sigma > C_j. t* >= T_j iff also, when
        # sigma == C_j, A was still short of C_j at every earlier time: C_j exceeds the
        # distance at the last earlier piece start (true when T_j = 0: no earlier start).
        earlier = jnp.where(T[None, :] < T[:, None], C[None, :], -jnp.inf)
        arrives = C > jnp.max(earlier, axis=1)
        starts_before = jnp.where(left, sigma > C, (sigma > C) | ((sigma == C) & arrives))
        j = jnp.sum(starts_before[1:])
        # Solve from the end of a decelerating piece, back in time: v(t*)^2 is then
        # V_end^2 + 2 |S| (C_end - sigma), a sum without cancellation, where from the start
        # it is V^2 - 2 |S| (sigma - C), which loses sqrt(eps) when A arrives at rest.
        T_end = jnp.concatenate([T[1:], T[-1:]])
        C_end = jnp.concatenate([C[1:], C[-1:]])
        V_end = jnp.concatenate([V[1:], V[-1:]])
        forward = T[j] + _root(sigma - C[j], V[j], S[j])
        backward = T_end[j] - _root(C_end[j] - sigma, V_end[j], -S[j])
        t_star = jnp.where(S[j] < 0, backward, forward)
        t_star = jnp.where(sigma > reach, jnp.inf, t_star)
        return jnp.where(sigma < 0, jnp.nan, t_star)

    @property
    def duration(self) -> Scalar:
        """Time of the last knot (s)."""
        return self.knots()[0][-1]

    @property
    def jump_times(self) -> Array:
        """Knot times, where the acceleration jumps (s)."""
        return self.knots()[0]


class KnotProfile(AbstractProfile):
    """Speed piecewise linear through knots ``(t[i], v[i])``: strictly increasing times
    ``t >= 0`` (s), non-negative speeds (m/s). The robot drives forwards only. Time runs from
    0: before ``t[0]`` the speed is held at ``v[0]``, after ``t[-1]`` at ``v[-1]``."""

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
        check_value("KnotProfile", "t", self.t, low=0.0, low_open=False)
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
    cruise speed the move is triangular with peak speed sqrt(2 D a d / (a + d)).

    Knots ``[t_start, t1, t2, t3, t3 + dwell]``; a triangular move has ``t1 == t2`` and
    ``dwell = 0`` gives ``t3 == t3 + dwell`` (zero-length pieces, never chosen)."""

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
        check_value("TrapezoidProfile", "t_start", self.t_start, low=0.0, low_open=False)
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


class TimeScaledProfile(AbstractProfile):
    r"""A profile played ``scale`` $= c > 0$ times as fast: the same distances in $1/c$ of the
    time,

    $$v_c(t) = c\, v(c t), \qquad a_c(t) = c^2 a(c t), \qquad \sigma_c(t) = \sigma(c t),$$

    with knots $(t_k / c,\ c\, v_k)$ and duration $T / c$. This is the family along which
    every load is a quadratic in $c^2$ at a fixed distance (DESIGN.md, envelopes)."""

    base: AbstractProfile
    scale: Array

    def __init__(self, base: AbstractProfile, scale: ScalarLike):
        self.base = base
        self.scale = as_float(scale)

    def __check_init__(self):
        if not isinstance(self.base, AbstractProfile):
            raise ValueError(
                f"TimeScaledProfile.base must be a speed profile, got {type(self.base).__name__}"
            )
        if self.scale.ndim != 0:
            raise ValueError(f"TimeScaledProfile.scale must be a scalar, got {self.scale.shape}")
        check_positive("TimeScaledProfile", "scale", self.scale)

    def knots(self):
        t, v = self.base.knots()
        # Multiply by 1/c rather than divide by c: XLA may evaluate a vector divided by a
        # broadcast scalar as a multiplication by the reciprocal in one program (jit, jvp)
        # and as a true division in another (eager), 1 ulp apart, and a time that should sit
        # exactly on a knot would then fall on either side of it.
        inv = 1.0 / self.scale
        return t * inv, v * self.scale


def paper_profile() -> KnotProfile:
    """The paper's speed profile of A (docs/models.md), 0 .. 40 s."""
    return KnotProfile(
        t=[0.0, 5.0, 18.5, 21.5, 30.0, 37.5, 40.0],
        v=[0.0, 0.5, 0.5, 1.0, 1.0, 0.0, 0.0],
    )
