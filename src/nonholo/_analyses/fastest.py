r"""The fastest slip-safe speed profile along a path (time-optimal path parameterisation).

The geometry is solved once in the distance $\sigma$ travelled by A (`nonholo`);
any speed profile is then a function $v(\sigma)$, and with $u = v^2$ and $a = dv/dt =
\tfrac12\,du/d\sigma$ every sample's kinematics is affine in $(u, a)$:

    qd = z'(sigma) v,     qdd = z''(sigma) u + z'(sigma) a.

The inverse dynamics is linear in qdd and quadratic in qd, so each wheel's friction force
and normal load are affine in $(u, a)$ at fixed $\sigma$, as long as the passive forces are
constant (smooth signs saturated):

    F_w = F0 + u F1 + a F2,     N_w = N0 + u N1 + a N2.

The no-slip condition $\|F_w\| \le \mu N_w$ is then a second-order cone in $(u, a)$ and
the tip condition $N_w \ge 0$ a half-plane. This module

1. lays a grid in $\sigma$ from rest to rest (the joins of the path inserted as knots; at a
   join both one-sided geometries bind both intervals that meet there, because the
   simulator may pair either side's acceleration with either side's geometry),
2. extracts the affine coefficients at every grid point from three evaluations of the
   model and checks affinity at a fourth (`FastestProfile.affinity_residual`),
3. computes the maximum-velocity curve $u_{max}(\sigma)$ (bisection on $u$ with the
   closed-form admissible interval of $a$, `cone_interval`),
4. runs a backward pass for the largest stoppable $u_i$ (in closed form where braking
   into the next knot's bound binds: the cones along the line $u = k_{i+1} - 2 h a$,
   `_interval_at`; else bisection) and a forward pass that takes the largest
   admissible acceleration on each interval (`jax.lax.scan`), the acceleration of
   interval $i$ admissible at both of its ends,

optionally with limits on the motor moments (affine in $(u, a)$ as well: half-planes),

and returns the profile as a `nonholo.KnotProfile` (piecewise-constant
acceleration in distance is speed linear in time between knots).

**Cones.** Under the robots' default axle split (`axle_share = "equal"`: the drive's
circumferential forces as the hardware shares them, the lateral force in halves) every
wheel's force and load are affine in $(u, a)$: one cone per wheel. Under the optimistic
split of the three-wheeled robot (its lumped axle force in proportion to the two loads, not
affine when `h_z` > 0), $\|F_2\| \le \mu N_2$ and $\|F_3\| \le \mu N_3$ hold exactly when
$\|F_{2z}\| \le \mu (N_2 + N_3)$ and $N_2, N_3 \ge 0$: one cone on the lumped force and the
summed load (`AbstractRobot.friction_cones`). The two-wheeled robot's optimistic split
shares only the lateral force by the loads, which is no cone for `h_z` > 0: that case is
refused.

**Low speeds.** The passive forces use tanh(rate / sign_width). Where a rate is within
`SATURATED_WIDTHS` widths of zero the resistance lies between 0 and its saturated value;
the loads are affine in each resistance's factor, and the cone is convex, so the profile
is made safe for the whole range by requiring both ends (passive force on and off) at
every knot where a rate may be that small (at rest, and at the first and last knots of the
profile). The set of such knots follows from the speeds, so the search is repeated with
the set of the previous profile until it no longer grows (`FastestProfile.passes`). The
first search starts from the knots that every search flags (at rest, and where a rate stays
that small even at the knot's speed cap): on the paper's path one search suffices.

**One program.** `fastest_solution` is the whole method as a pure function: the grid (the
uniform knots, then one slot per join of the path's table; unused slots repeat the last
knot), the coefficients, and the searches inside a `jax.lax.while_loop` of at most
`MAX_PASSES`, with a `FastestStatus` where no profile is found. It compiles once per grid
size and table size, and `jax.vmap` batches it over robots, paths, friction coefficients
and limits. `fastest_profile` is its host-side driver: it checks the arguments, runs the
compiled function and raises the status's reason.
"""

from __future__ import annotations

import itertools
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._model.dynamics import inverse_dynamics
from .._model.geometry import SolverSettings, solve_path_geometry
from .._model.motion import kinematics_at
from .._model.profiles import KnotProfile
from .._model.robots.base import AbstractRobot
from .._model.scenario import Scenario
from .._programs import path_rows
from .._types import Array, Float
from .envelope import AFFINE_RTOL

#: A resisted rate at least this many smooth-sign widths from zero counts as saturated
#: (tanh(20) = 1 - 8e-18).
SATURATED_WIDTHS = 20.0
#: Bisection steps on u (a bracket [0, v_cap^2] narrowed 2^-60 times).
BISECTIONS = 60
#: Most searches with a grown set of low-speed knots.
MAX_PASSES = 6


class FastestProfile(eqx.Module):
    """The fastest slip-safe profile of one (robot, scenario) and what it was built from
    (SI units; grid of ``n`` knots in the distance of A).

    - `profile`: the `KnotProfile` (knot times `t`, speeds `v`); `travel_time` (s)
    - `sigma` (m): the grid; `a` (m/s^2, n-1): the acceleration on each interval
    - `v_max` (m/s): the maximum-velocity curve (largest speed with an admissible
      acceleration at each knot, both sides); `v_stop` (m/s): the largest speed from which
      the robot can still stop at the end (the backward pass)
    - `affinity_residual`: largest relative misfit of the affine model at a fourth point
    - `low_speed` (n, 2, k): where the resistance of each smooth-sign coordinate was taken
      both on and off (each knot's left and right side); `passes`: searches run
    - `status`: `FastestStatus.FOUND`, or `FastestStatus.NOT_CONVERGED` where the set of
      low-speed knots still grew after `MAX_PASSES` searches (the profile is that of the
      last search)
    """

    profile: KnotProfile
    travel_time: Array
    sigma: Float[Array, " n"]
    a: Float[Array, " m"]
    v_max: Float[Array, " n"]
    v_stop: Float[Array, " n"]
    affinity_residual: Array
    low_speed: Array
    passes: int = eqx.field(static=True)
    status: int = eqx.field(static=True, default=0)


# -- cones ------------------------------------------------------------------------------------
def friction_cones(robot: AbstractRobot, q, qd, qdd, lam) -> tuple[Array, Array, Array]:
    """The friction cones of one sample (`AbstractRobot.friction_cones`): force (nc, 2) and
    load (nc,) of each cone, and the normal load of every wheel (nw,) for the tip condition."""
    return robot.friction_cones(q, qd, qdd, lam)


def friction_cones_count(robot: AbstractRobot) -> int:
    """How many friction cones `friction_cones` gives for ``robot`` (traced shapes only)."""
    z = jnp.zeros(len(robot.coordinate_names))
    m = jax.eval_shape(robot.load_constraints, z).shape[0]
    F, _, _ = jax.eval_shape(lambda q, lam: friction_cones(robot, q, q, q, lam), z, jnp.zeros(m))
    return int(F.shape[0])


def _check_robot(robot: AbstractRobot) -> None:
    problem = robot.friction_cones_problem()
    if problem is not None:
        raise ValueError(f"fastest_profile: {problem}")


# -- closed-form intervals of the acceleration ------------------------------------------------
@jax.custom_jvp
def _bound(x):
    """An interval's end, whose derivative is 0 where it is infinite (no bound): the
    quotients that give an infinite end would otherwise carry inf * 0 = NaN into the
    derivatives wherever forward mode carries explicit zero tangents (`jax.jacfwd`)."""
    return x


@_bound.defjvp
def _bound_jvp(primals, tangents):
    (x,), (t,) = primals, tangents
    return x, jnp.where(jnp.isfinite(x), t, jnp.zeros_like(t))


def linear_interval(c0, c1) -> tuple[Array, Array]:
    """The interval of ``a`` with ``c0 + a c1 >= 0`` as (lo, hi); empty as lo > hi."""
    inf = jnp.inf
    safe = jnp.where(c1 != 0, c1, 1.0)
    root = -c0 / safe
    lo = jnp.where(c1 > 0, root, jnp.where((c1 == 0) & (c0 < 0), inf, -inf))
    hi = jnp.where(c1 < 0, root, jnp.where((c1 == 0) & (c0 < 0), -inf, inf))
    return _bound(lo), _bound(hi)


def cone_interval(P, D, m0, m1) -> tuple[Array, Array]:
    r"""The interval of ``a`` with $\|P + a D\| \le m_0 + a m_1$ (P, D: (..., 2); m0, m1:
    (...)) as (lo, hi), empty as lo > hi. The set is convex (a second-order cone cut by a
    line); it is the part of $\{A a^2 + B a + C \le 0\}$, $A = D\cdot D - m_1^2$,
    $B = 2(P\cdot D - m_0 m_1)$, $C = P\cdot P - m_0^2$, on the side $m_0 + a m_1 \ge 0$:

    - $A > 0$: between the roots; none for a negative discriminant
    - $A < 0$ (then $m_1 \ne 0$): the unbounded branch in the direction of $m_1$, beyond
      the root on that side; the whole half-line for a negative discriminant
    - $A = 0$: the linear inequality $B a + C \le 0$

    Roots in the stable form $q = -(B + \mathrm{sign}(B)\sqrt{B^2 - 4AC})/2$, $q/A$, $C/q$.
    """
    A = jnp.sum(D * D, -1) - m1**2
    B = 2.0 * (jnp.sum(P * D, -1) - m0 * m1)
    C = jnp.sum(P * P, -1) - m0**2
    return _quadratic_interval(A, B, C, m0, m1)


def _quadratic_interval(A, B, C, m0, m1) -> tuple[Array, Array]:
    r"""`cone_interval` from its quadratic $A a^2 + B a + C \le 0$ and the side
    $m_0 + a m_1 \ge 0$."""
    inf = jnp.inf
    disc = B**2 - 4.0 * A * C
    sq = _root(disc)
    qq = -0.5 * (B + jnp.where(B >= 0, sq, -sq))
    nz = lambda x: jnp.where(x != 0, x, 1.0)
    r1 = jnp.where(A != 0, qq / nz(A), inf)
    r2 = jnp.where(qq != 0, C / nz(qq), jnp.where(C == 0, 0.0, -inf))
    r_lo, r_hi = jnp.minimum(r1, r2), jnp.maximum(r1, r2)
    # A > 0
    lo_p = jnp.where(disc >= 0, r_lo, inf)
    hi_p = jnp.where(disc >= 0, r_hi, -inf)
    # A < 0: the branch along m1
    neg_all = disc < 0
    lo_n = jnp.where(m1 > 0, jnp.where(neg_all, -inf, r_hi), -inf)
    hi_n = jnp.where(m1 > 0, inf, jnp.where(neg_all, inf, r_lo))
    # A == 0: B a + C <= 0
    lo_z, hi_z = linear_interval(-C, -B)
    lo = jnp.where(A > 0, lo_p, jnp.where(A < 0, lo_n, lo_z))
    hi = jnp.where(A > 0, hi_p, jnp.where(A < 0, hi_n, hi_z))
    hl_lo, hl_hi = linear_interval(m0, m1)
    return _bound(jnp.maximum(lo, hl_lo)), _bound(jnp.minimum(hi, hl_hi))


# -- affine coefficients ----------------------------------------------------------------------
class _Coefficients(eqx.Module):
    """Affine model of one knot side, each as [constant, per u, per a] with no passive force:
    cone forces F (3, nc, 2) and loads N (3, nc), the wheels' loads T (3, nw) and the
    actuator moments U (3, nu); the friction Pj (k, nc, 2) and moments Uj (k, nu) of each
    smooth-sign coordinate's saturated resistance, those coordinates' rates per unit speed
    z1 (k,), each actuator's coordinate rate per unit speed ``rate`` (nu,: qd B / v), and
    the relative residual of the fit."""

    F: Array
    N: Array
    T: Array
    U: Array
    Pj: Array
    Uj: Array
    z1: Array
    rate: Array
    residual: Array


def _coefficients(robot, scenario, y, piece) -> _Coefficients:
    z, z1, z2 = kinematics_at(robot, scenario, y, 1.0, 0.0, piece)
    q, d1, d2 = z[1:], z1[1:], z2[1:]
    B = robot.actuation()
    nq = q.shape[0]
    idx = [robot.coordinate_names.index(c) for c in robot.smooth_sign_coordinates]
    # saturated resistances: the sign of each rate (a rate of exactly 0 gives 0)
    Q_sat = robot.passive_forces(q, d1 * 1e12)

    def model(v, a, Q):
        qd, qdd = d1 * v, d2 * v**2 + d1 * a
        u, lam, _ = inverse_dynamics(robot.kinetic_energy, robot.load_constraints,
                                     lambda q, qd: Q, B, q, qd, qdd,
                                     robot.actuated_coordinates)  # fmt: skip
        return (*friction_cones(robot, q, qd, qdd, lam), u)

    zero = jnp.zeros(nq)
    g10, g20, g11 = model(1.0, 0.0, zero), model(2.0, 0.0, zero), model(1.0, 1.0, zero)
    per_u = [(b - a_) / 3.0 for a_, b in zip(g10, g20, strict=True)]
    const = [a_ - p for a_, p in zip(g10, per_u, strict=True)]
    per_a = [c - a_ for a_, c in zip(g10, g11, strict=True)]
    F, N, T, U = (jnp.stack([c, p, d]) for c, p, d in zip(const, per_u, per_a, strict=True))
    # passive parts, one coordinate at a time, and the check at a fourth point with all on
    parts = [model(0.0, 0.0, zero.at[j].set(Q_sat[j])) for j in idx]
    Pj = jnp.stack([g[0] - const[0] for g in parts]) if idx else jnp.zeros((0,) + F.shape[1:])
    Uj = jnp.stack([g[3] - const[3] for g in parts]) if idx else jnp.zeros((0,) + U.shape[1:])
    v4, a4 = 1.5, -0.7
    g4 = model(v4, a4, Q_sat)
    u4 = v4**2
    fit = (
        F[0] + jnp.sum(Pj, 0) + u4 * F[1] + a4 * F[2],
        N[0] + u4 * N[1] + a4 * N[2],
        T[0] + u4 * T[1] + a4 * T[2],
        U[0] + jnp.sum(Uj, 0) + u4 * U[1] + a4 * U[2],
    )
    rel = lambda m, g: jnp.max(jnp.abs(m - g)) / (jnp.max(jnp.abs(g)) + 1.0)  # noqa: E731
    # forces against the largest load, moments against the largest moment (each + 1 N, N m)
    scale = jnp.max(jnp.abs(N[0])) + 1.0
    res = jnp.maximum(jnp.max(jnp.stack([jnp.max(jnp.abs(m - g)) for m, g in
                                         zip(fit[:3], g4[:3], strict=True)])) / scale,
                      rel(fit[3], g4[3]))  # fmt: skip
    return _Coefficients(F=F, N=N, T=T, U=U, Pj=Pj, Uj=Uj, z1=d1[jnp.asarray(idx, int)] if idx
                         else jnp.zeros(0), rate=d1 @ B, residual=res)  # fmt: skip


class _Prepared(eqx.Module):
    r"""The admissible accelerations of one knot side (`_interval`) as polynomials in u, for a
    fixed ``e``: each cone's quadratic in a, $A a^2 + (B_0 + u B_1) a + C_0 + u C_1 + u^2
    C_2 \le 0$ on the side $m_{00} + u m_{01} + a m_1 \ge 0$ (nv, nc); each motor's two
    half-planes ``lim0 + u lim1 + a lim2 >= 0`` (2, nv, nu); the wheels' loads ``T0 + u T1 +
    a T2 >= 0`` (nw); ``need`` (nv,): the vertices required. A search evaluates a knot side
    at many u; the coefficients are formed once."""

    A: Array
    B0: Array
    B1: Array
    C0: Array
    C1: Array
    C2: Array
    m00: Array
    m01: Array
    m1: Array
    lim0: Array
    lim1: Array
    lim2: Array
    T0: Array
    T1: Array
    T2: Array
    need: Array


def _prepare(c: _Coefficients, on: Array, mu, limits, e, limited: bool = True) -> _Prepared:
    """`_Prepared` of one knot side: ``on`` (nv, k) the factors of the resistances at each
    vertex that is required (NaN rows: not required); ``limits`` (nu,): largest |moment| of
    each actuator (inf: none); ``e`` = 0 (the interval's start) or 2 h (its end, where u + e a
    applies). ``limited=False``: no motor has a limit (no half-planes for them)."""
    F, N, T, U = c.F, c.N, c.T, c.U
    need = ~jnp.any(jnp.isnan(on), axis=1)  # (nv,)
    fac = jnp.nan_to_num(on)
    F0 = F[0][None] + jnp.einsum("vk,knc->vnc", fac, c.Pj)  # (nv, nc, 2)
    F1 = jnp.broadcast_to(F[1][None], F0.shape)
    D = jnp.broadcast_to(F[2] + e * F[1], F0.shape)
    m00, m01 = mu * N[0], mu * N[1]
    m1 = mu * (N[2] + e * N[1])
    dot = lambda x, y: jnp.sum(x * y, -1)  # noqa: E731
    A = dot(D, D) - m1**2
    B0 = 2.0 * (dot(F0, D) - m00 * m1)
    B1 = 2.0 * (dot(F1, D) - m01 * m1)
    C0 = dot(F0, F0) - m00**2
    C1 = 2.0 * (dot(F0, F1) - m00 * m01)
    C2 = dot(F1, F1) - m01**2
    # |U| <= limit: two half-planes per actuator and vertex
    U0 = U[0][None] + fac @ c.Uj  # (nv, nu)
    U1 = jnp.broadcast_to(U[1][None], U0.shape)
    Ue = jnp.broadcast_to(U[2] + e * U[1], U0.shape)
    lim0 = jnp.stack([limits - U0, limits + U0])
    lim1 = jnp.stack([-U1, U1])
    lim2 = jnp.stack([-Ue, Ue])
    if not limited:
        lim0, lim1, lim2 = (x[..., :0] for x in (lim0, lim1, lim2))
    b = lambda x: jnp.broadcast_to(x, A.shape)  # noqa: E731
    return _Prepared(A=A, B0=B0, B1=B1, C0=C0, C1=C1, C2=C2, m00=b(m00), m01=b(m01), m1=b(m1),
                     lim0=lim0, lim1=lim1, lim2=lim2, T0=T[0], T1=T[1], T2=T[2] + e * T[1],
                     need=need)  # fmt: skip


def _interval_at(p: _Prepared, u, gamma=None) -> tuple[Array, Array]:
    r"""The admissible accelerations of a `_Prepared` knot side at speed squared ``u`` (at the
    interval's start), as (lo, hi); empty as lo > hi.

    With ``gamma``: the accelerations ``a`` admissible together with the speed squared
    $u + \gamma a$, a line in (u, a) (the backward pass's, $\gamma = -2h$). Along it each
    cone's force and load are affine in a, so its condition is again a second-order cone
    cut by a line, and the half-planes are half-lines: the same intervals with the
    coefficients taken along the line (parametrised by a, not u: the line is steep in u for
    a short interval)."""
    # A a^2 + (B0 + u B1) a + C0 + u C1 + u^2 C2 (with u + gamma a for u), in powers of a
    A, B = p.A, p.B0 + u * p.B1
    C = p.C0 + u * (p.C1 + u * p.C2)
    m1, lim2, T2 = p.m1, p.lim2, p.T2
    if gamma is not None:
        A = A + gamma * (p.B1 + gamma * p.C2)
        B = B + gamma * (p.C1 + 2.0 * u * p.C2)
        m1, lim2, T2 = m1 + gamma * p.m01, lim2 + gamma * p.lim1, T2 + gamma * p.T1
    lo, hi = _quadratic_interval(A, B, C, p.m00 + u * p.m01, m1)
    lo_l, hi_l = linear_interval(p.lim0 + u * p.lim1, lim2)  # (2, nv, nu)
    lo = jnp.concatenate([lo, lo_l[0], lo_l[1]], axis=1)
    hi = jnp.concatenate([hi, hi_l[0], hi_l[1]], axis=1)
    lo = jnp.max(jnp.where(p.need[:, None], lo, -jnp.inf))
    hi = jnp.min(jnp.where(p.need[:, None], hi, jnp.inf))
    tlo, thi = linear_interval(p.T0 + u * p.T1, T2)
    return _bound(jnp.maximum(lo, jnp.max(tlo))), _bound(jnp.minimum(hi, jnp.min(thi)))


def _interval(c: _Coefficients, on: Array, mu, limits, u, e) -> tuple[Array, Array]:
    """Admissible accelerations at one knot side for speed squared ``u`` at the start of the
    interval and ``e`` = 0 (the interval's start) or 2 h (its end, where u + e a applies)
    (`_prepare`, `_interval_at`)."""
    return _interval_at(_prepare(c, on, mu, limits, e), u)


def _largest(gap, hi, *args, known=None) -> Array:
    """Largest u in [0, hi] with ``gap(u, *args) >= 0`` (the width of an admissible interval
    of the acceleration; admissible at 0 assumed, the admissible u an interval from 0), by
    bisection on values with their derivatives stopped: the result is always a tested
    admissible value (or 0).

    Its derivative with respect to ``args`` (and ``hi``) is the implicit one: where ``hi``
    is admissible, ``hi``'s; else that of the root of ``gap(u) = 0``, ``-gap_args / gap_u``
    at the bisection's value (one Newton step whose value is discarded), so that the search
    differentiates in forward mode (`jax.jvp`, `jax.jacfwd`) without differentiating its
    loop. A root at 0, or one where ``gap`` does not fall, has none.

    ``known`` (bool, optional): where True the caller has the answer otherwise and the
    bisection is skipped (its result is then unused)."""
    fixed = jax.lax.stop_gradient(args)
    hi_c = jax.lax.stop_gradient(hi)

    def body(state):
        i, lo, hi_ = state
        mid = 0.5 * (lo + hi_)
        ok = gap(mid, *fixed) >= 0.0
        return i + 1, jnp.where(ok, mid, lo), jnp.where(ok, hi_, mid)

    top = gap(hi_c, *fixed) >= 0.0
    skip = top if known is None else top | known
    # The bisection only where the top is not admissible (its result is unused there): the
    # backward pass of one profile skips it along its maximum-velocity curve (a loop vmapped
    # over profiles runs while one of them bisects).
    start = (jnp.asarray(0), jnp.zeros_like(hi_c), hi_c)
    _, lo, _ = jax.lax.while_loop(lambda s: (s[0] < BISECTIONS) & ~skip, body, start)
    # The slope is read a relative 2^-30 inside the root: where the interval closes as a
    # double root of one cone (its width a square root of the discriminant) the last
    # value may round onto the root itself, where the square root has no derivative; a
    # little inside, the width's derivatives are those of the discriminant over one
    # square root, whose ratio is the root's derivative to about 1e-9.
    inside = lo * (1.0 - 2.0**-30)
    g = gap(inside, *args)  # carries the derivatives of args
    _, slope = jax.jvp(lambda u: gap(u, *fixed), (inside,), (jnp.ones_like(lo),))
    falls = (slope < 0) & jnp.isfinite(slope) & (lo > 0)
    root = lo - (g - jax.lax.stop_gradient(g)) / jnp.where(falls, slope, -1.0)
    return jnp.where(top, hi, jnp.where(falls, root, lo))


def _root(u):
    """sqrt(max(u, 0)) with the derivative 0 where u <= 0 (a speed at rest: its square's
    derivative is 0 there too)."""
    pos = u > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, u, 1.0)), 0.0)


def _vertices(on_mask, verts):
    """(n, 2, nv, k) factors, NaN for vertices not required: a vertex with a coordinate's
    resistance off is required where that coordinate is flagged low-speed."""
    off = verts == 0.0  # (nv, k)
    need = jnp.all(~off[None, None] | on_mask[:, :, None, :], axis=-1)  # (n, 2, nv)
    return jnp.where(need[..., None], verts[None, None], jnp.nan)


def _search(coef: _Coefficients, on: Array, mu, limits, sigma, u_cap, limited: bool = True):
    """Max-velocity curve, backward and forward pass for one set of required vertices.
    Intervals of zero length (the padding of `fastest_solution`'s grid, repeated knots at
    the end, where the robot is at rest) hold the speed and are always admissible.
    ``limited=False``: no motor torque limits (``limits`` all inf; static)."""
    h = jnp.diff(sigma)
    flat = h <= 0.0
    h = jnp.where(flat, 1.0, h)
    right = jax.tree.map(lambda x: x[:, 1], coef)
    left = jax.tree.map(lambda x: x[:, 0], coef)
    on_r, on_l = on[:, 1], on[:, 0]

    # every knot side's intervals as polynomials in u, formed once for all the bisections:
    # at the start of an interval (e = 0; also the maximum-velocity curve's) and at its end
    # (e = 2h), side 0 the right one, 1 the left one
    both = jax.tree.map(lambda r, l: jnp.stack([r, l], 1), right, left)
    on_both = jnp.stack([on_r, on_l], 1)
    prep = lambda c, o, e: _prepare(c, o, mu, limits, e, limited)  # noqa: E731
    sides = lambda f: jax.vmap(f, in_axes=(0, 0, None))  # noqa: E731
    at_start = jax.vmap(sides(prep), in_axes=(0, 0, None))(both, on_both, 0.0)
    take = lambda tree, sl: jax.tree.map(lambda x: x[sl], tree)  # noqa: E731
    at_end = jax.vmap(sides(prep))(take(both, slice(1, None)), on_both[1:], 2.0 * h)

    def knot_gap(u, p):
        lo, hi = jax.vmap(_interval_at, in_axes=(0, None))(p, u)
        return jnp.min(hi) - jnp.max(lo)

    u_max = jax.vmap(lambda p, cap: _largest(knot_gap, cap, p))(at_start, u_cap)
    # Each interval's acceleration is required at both of its ends with both one-sided
    # geometries there (the same but at joins): a sample at a knot that is also a join may
    # pair either side's acceleration with either side's geometry (`sampling`).
    starts, ends = take(at_start, slice(0, -1)), at_end

    def parts(p_s, p_e, u):
        lo1, hi1 = jax.vmap(_interval_at, in_axes=(0, None))(p_s, u)
        lo2, hi2 = jax.vmap(_interval_at, in_axes=(0, None))(p_e, u)
        return jnp.maximum(jnp.max(lo1), jnp.max(lo2)), jnp.minimum(jnp.min(hi1), jnp.min(hi2))

    def window(p_s, p_e, hh, u, k_next):
        lo, hi = parts(p_s, p_e, u)
        lo = jnp.maximum(lo, -u / (2.0 * hh))  # the speed stays real
        hi = jnp.minimum(hi, (k_next - u) / (2.0 * hh))  # the next knot can still stop
        return lo, hi

    def window_gap(u, p_s, p_e, hh, k_next):
        # The window is nonempty when every upper bound is above every lower bound. The
        # pair (next knot's bound, speed stays real) differs by k_next / 2h >= 0 whatever u
        # is, so it is left out: with k_next = 0 (the last interval) those two bounds
        # coincide, the window is the single point -u / 2h for every admissible u, and its
        # width would be flat 0, which gives the root no slope to differentiate. The
        # pairs kept close at the root with a slope.
        lo, hi = parts(p_s, p_e, u)
        return jnp.minimum(hi - jnp.maximum(lo, -u / (2.0 * hh)), (k_next - u) / (2.0 * hh) - lo)

    line = jax.vmap(_interval_at, in_axes=(0, None, None))

    def back(k_next, xs):
        p_s, p_e, hh, um, fl = xs
        # Where the window closes on its bound "the next knot can still stop" (braking into
        # k_next), the largest u is that of the line a = (k_next - u) / 2h inside every
        # constraint: a closed form (`_interval_at` along the line). That is the answer unless the
        # window is still open just above it (then another pair of bounds closes it, found
        # by bisection) or its top, u_max, is admissible.
        gamma = -2.0 * hh
        lo1, hi1 = line(p_s, k_next, gamma)
        lo2, hi2 = line(p_e, k_next, gamma)
        a_lo = jnp.maximum(jnp.max(lo1), jnp.max(lo2))
        a_hi = jnp.minimum(jnp.min(hi1), jnp.min(hi2))
        # the largest u on the line is that of its smallest admissible a; where that point
        # (admissible: on the line, inside every constraint) has the window closed just
        # above it, it is the answer to a relative 2^-30 at worst (exact but where another
        # pair of bounds crosses within that)
        u_line = k_next + gamma * a_lo
        above = jax.lax.stop_gradient(u_line) * (1.0 + 2.0**-30)
        closed = window_gap(above, *jax.lax.stop_gradient((p_s, p_e, hh, k_next))) < 0.0
        binds = (a_lo <= a_hi) & (u_line > 0.0) & (u_line <= um) & closed
        k = _largest(window_gap, um, p_s, p_e, hh, k_next, known=binds | fl)
        top = k == um  # `_largest` found u_max admissible (the result is then u_max)
        k = jnp.where(fl, jnp.minimum(k_next, um), jnp.where(binds & ~top, u_line, k))
        return k, k

    _, ks = jax.lax.scan(back, jnp.zeros(()), (starts, ends, h, u_max[:-1], flat),
                         reverse=True)  # fmt: skip
    k = jnp.concatenate([ks, jnp.zeros(1)])

    def fwd(u, xs):
        p_s, p_e, hh, k_here, k_next, fl, cap = xs
        lo, hi = window(p_s, p_e, hh, u, k_next)
        # At u = k_here (the last interval ended on the backward pass's bound, or an ulp
        # below it) the window closes to a single point: k_here is where the bisection of
        # the backward pass found it closing, or the start knot's own maximum speed, where
        # the knot's interval closes (except k_here = its cap, the bracket's top). The point
        # is taken as the middle of the window a relative 2^-40 below k_here, where it is
        # open by about 1e-6 of its scale where it closes as a double root of one cone
        # (its ends centre -+ a square root), far less where two bounds cross:
        # - the same test compiled in this loop may round the window at k_here empty by an
        #   ulp (the backward pass tested k_here admissible: a bisection's k > 0 was);
        # - its upper end's derivative would be the centre's plus a square root's, whose
        #   total derivative along k_here(theta) is 0 / 0 at the root; the middle's is the
        #   centre's alone.
        below = k_here * (1.0 - 2.0**-40)
        tested = (k_here > 0) & (u >= below) & (k_here < cap)
        lo_in, hi_in = window(p_s, p_e, hh, jnp.minimum(u, below), k_next)
        step = jnp.where(tested, 0.5 * (lo_in + hi_in), hi)
        u_next = jnp.where(fl, u, jnp.clip(u + 2.0 * hh * step, 0.0, k_next))
        a = jnp.where(fl, 0.0, (u_next - u) / (2.0 * hh))
        return u_next, (u_next, a, fl | (lo <= hi) | (tested & (lo_in <= hi_in)))

    xs = (starts, ends, h, k[:-1], k[1:], flat, u_cap[:-1])
    _, (u_next, a, ok) = jax.lax.scan(fwd, jnp.zeros(()), xs)
    u = jnp.concatenate([jnp.zeros(1), u_next])
    return u, a, u_max, k, jnp.all(ok)


def _cone_ratios(coef: _Coefficients, u, a, sigma, mu) -> Array:
    """Each cone's |F| / (mu N) on each interval of the profile (u at the knots, a on the
    intervals), (N - 1, nc): the larger of its two ends, on either side of their knots,
    with every smooth-sign resistance saturated (the loads of the profile at speed)."""
    h = jnp.diff(sigma)
    F0 = coef.F[:, :, 0] + jnp.sum(coef.Pj, axis=2)  # (N, 2, nc, 2)

    def ratio(i, e, uu, aa):  # knot i (both sides), u at the interval's start, e = 0 or 2h
        P = F0[i] + uu * coef.F[i, :, 1]
        D = coef.F[i, :, 2] + e * coef.F[i, :, 1]
        load = coef.N[i, :, 0] + uu * coef.N[i, :, 1] + aa * (coef.N[i, :, 2] + e * coef.N[i, :, 1])
        force = jnp.linalg.norm(P + aa * D, axis=-1)
        return jnp.max(force / jnp.where(load > 0, mu * load, jnp.inf), axis=0)  # (nc,)

    idx = jnp.arange(h.shape[0])
    start = jax.vmap(lambda i: ratio(i, 0.0, u[i], a[i]))(idx)
    end = jax.vmap(lambda i: ratio(i + 1, 2.0 * h[i], u[i], a[i]))(idx)
    return jnp.maximum(start, end)


def _grid(joins, end, n: int):
    """``n`` uniform knots on [0, end] and one slot per join (``joins``, (nj,)): a join inside
    (0, end) is a knot of its own, or replaces a uniform knot within 1e-9 of the spacing of
    it; an unused slot repeats ``end`` (a zero-length interval at the end, `_search`). Sorted:
    (n + nj,). Shapes depend on ``n`` and the number of joins only."""
    base = jnp.linspace(0.0, end, n)
    spacing = end / (n - 1)
    for j in range(joins.shape[0]):
        join = joins[j]
        inside = (join > 0.0) & (join < end)
        near = jnp.argmin(jnp.abs(base - join))
        snap = inside & (jnp.abs(base[near] - join) < 1e-9 * spacing)
        base = base.at[near].set(jnp.where(snap, join, base[near]))
        joins = joins.at[j].set(jnp.where(inside & ~snap, join, end))
    return jnp.sort(jnp.concatenate([base, joins]))


class FastestStatus:
    """`FastestSolution.status`: why a fastest profile was or was not found (`MESSAGES`)."""

    FOUND = 0
    NOT_REACHED = 1  # E does not reach the path's end (the kinematics turns singular first)
    DISTANCE = 2  # the distance asked for is beyond where the kinematics turns singular
    NOT_AFFINE = 3  # the loads are not affine in (v^2, a)
    NO_ACCELERATION = 4  # no admissible acceleration at some knot, even at rest
    NO_MOTION = 5  # zero admissible speed on some interval
    NOT_CONVERGED = 6  # the set of low-speed knots still grew after MAX_PASSES searches
    RESISTANCE = 7  # a resistance on an actuated coordinate moves a friction force

    #: One word per code, as flag meanings of a stored status.
    NAMES = ("found", "not_reached", "distance", "not_affine", "no_acceleration", "no_motion",
             "not_converged", "resistance")  # fmt: skip
    MESSAGES = {
        0: "found",
        1: "E does not reach the path's end (infeasible path?)",
        2: "the distance lies beyond where the robot's kinematics turns singular",
        3: "the loads are not affine in (v^2, a)",
        4: ("no admissible acceleration at some knot: even at rest the loads there exceed mu N, "
            "lift a wheel or exceed motor_torque_limits (e.g. a drive limit below what "
            "overcomes the rolling resistance), or a solve failed"),
        5: "the robot cannot move on some interval (zero admissible speed); check mu and the path",
        6: f"the set of low-speed knots still grew after {MAX_PASSES} searches",
        7: ("a resistance on an actuated coordinate moves a friction force (the search takes "
            "such resistances to be the actuator's to overcome)"),
    }  # fmt: skip


class FastestSolution(eqx.Module):
    """`fastest_solution`'s result for one (robot, scenario): arrays of a fixed shape (``N =
    n + rows + 1`` knots for a path table of ``rows`` rows: the uniform grid, then a slot per
    join; the unused slots repeat the last knot), so that it batches with `jax.vmap`. SI
    units. The knots in use are the first `count`; past them ``sigma`` and ``t`` repeat
    their last value and the speed is 0.

    - `sigma` (m), `v` (m/s), `t` (s): the knots; `a` (m/s^2, N - 1): acceleration on each
      interval; `travel_time` (s): the time at the last knot (NaN unless `status` is FOUND)
    - `v_max`, `v_stop` (m/s): the maximum-velocity curve and the backward pass
      (`FastestProfile`); `affinity_residual`; `low_speed` (N, 2, k); `passes`
    - `status`: a `FastestStatus` code; `reach` (m): the largest distance the geometry allows
      (where the kinematics turns singular, or the solve's end)
    - `peak_ratio` (nc,): each friction cone's largest |F| / (mu N) along the profile (mu
      without the margin; the resistances saturated), at both ends of every interval with
      its acceleration; `binding_share` (nc,): the fraction of the distance over which
      that cone binds (its ratio the interval's highest and at the limit, 1 - margin, to
      1e-6). `AbstractRobot.friction_cones` orders the cones (one per wheel contact under
      the default axle split)
    """

    sigma: Float[Array, " N"]
    v: Float[Array, " N"]
    t: Float[Array, " N"]
    a: Float[Array, " M"]
    v_max: Float[Array, " N"]
    v_stop: Float[Array, " N"]
    travel_time: Array
    count: Array
    affinity_residual: Array
    low_speed: Array
    passes: Array
    status: Array
    reach: Array
    peak_ratio: Array
    binding_share: Array

    @property
    def found(self) -> Array:
        return self.status == FastestStatus.FOUND


def _candidates(robot: AbstractRobot, limited: bool) -> list[bool]:
    """Which smooth-sign resistances (`smooth_sign_coordinates`) can move a constraint of the
    search: with motor limits every one (each moves some actuator's moment); else those on
    coordinates no actuator drives, since a driven coordinate's resistance is its motor's to
    overcome and leaves the multipliers alone (`fastest_solution` checks that on the
    coefficients). Without a selection of actuated coordinates, every one."""
    acted = robot.actuated_coordinates
    names = robot.coordinate_names
    if limited or acted is None:
        return [True] * len(robot.smooth_sign_coordinates)
    return [names.index(c) not in acted for c in robot.smooth_sign_coordinates]


def _motor_limits(robot, motor_torque_limits, name="motor_torque_limits"):
    """Host check of per-motor limits (``motor_torque_limits`` or ``motor_speed_limits``;
    concrete values only) as an array (nu,)."""
    nu = len(robot.actuator_names)
    if motor_torque_limits is None:
        return jnp.full(nu, jnp.inf)
    if isinstance(motor_torque_limits, jax.core.Tracer):
        return jnp.asarray(motor_torque_limits, dtype=float)
    limits = np.asarray(motor_torque_limits, dtype=float)
    if limits.shape != (nu,) or np.any(np.isnan(limits)) or np.any(limits <= 0):
        raise ValueError(
            f"fastest_profile: {name} must be {nu} numbers > 0 (inf: none), "
            f"one per actuator {robot.actuator_names}, got {motor_torque_limits!r}"
        )
    return jnp.asarray(limits)


class _Problem(eqx.Module):
    """What the passes of `fastest_solution` search, as `_problem` sets it up: the grid
    `sigma` (N,), the affine coefficients `coef` at each knot side (leaves (N, 2, ...)), the
    on/off `verts` of the resistances (nv, k), the `active` ones (k,), the initial low-speed
    flags `low` (N, 2, k), the cones' `mu` and the motors' `limits` (margin included), the
    bracket `u_cap` of v^2 at each knot (N,: v_cap and the motor speed limits), the
    low-speed `width`, and the checks (`reached`, `within`,
    `residual`, `leak`), `reach` and `end` (m)."""

    sigma: Array
    coef: _Coefficients
    verts: Array
    active: Array
    low: Array
    mu: Array
    limits: Array
    u_cap: Array
    width: Array
    reached: Array
    within: Array
    residual: Array
    leak: Array
    reach: Array
    end: Array


def _problem(robot, scenario, settings, n, margin, distance, v_cap, motor_torque_limits,
             motor_speed_limits=None):  # fmt: skip
    """The grid and the cones of `fastest_solution` (its arguments), before any search."""
    _check_robot(robot)
    limits = _motor_limits(robot, motor_torque_limits)
    margin = jnp.asarray(margin, dtype=float)
    limits = limits * robot.gear_ratios() * (1.0 - margin)
    path = scenario.path
    reach = 2.0 * path.length + 10.0
    geometry = solve_path_geometry(robot, path, reach, settings)
    joins = geometry.joins
    limit = jnp.minimum(geometry.sigma_stop, reach)
    # where E reaches the path's end: the last row's join (a table's padding rows after it
    # report joins that E never reaches)
    last = path.count - 1 if hasattr(path, "count") else len(path.segments) - 1
    end_E = jnp.where(joins[last] < reach, joins[last], jnp.nan)
    end = end_E if distance is None else jnp.asarray(distance, dtype=float)
    reached = jnp.isfinite(end) & (end > 0)
    within = end <= limit
    end = jnp.where(reached & within, end, 1.0)  # a placeholder grid where there is no answer
    sigma = _grid(joins[:-1], end, n)
    is_join = jnp.any(sigma[:, None] == joins[None, :], axis=1)
    piece_r = geometry.piece(sigma, False)
    piece_l = jnp.where(is_join, geometry.piece(sigma, True), piece_r)
    pieces = jnp.stack([piece_l, piece_r], 1)
    y = jax.vmap(geometry.with_polynomials().state)(sigma)
    one = lambda y, p: _coefficients(robot, scenario, y, p)
    coef = jax.vmap(jax.vmap(one, in_axes=(None, 0)), in_axes=(0, 0))(y, pieces)
    residual = jnp.max(coef.residual)
    k = coef.z1.shape[-1]
    # resistances that move a friction force at all (a driven coordinate's goes to its motor);
    # with a motor limit, also those that move an actuator's moment
    scale = jnp.max(jnp.abs(coef.N[:, :, 0])) + 1e-300
    active = jnp.max(jnp.abs(coef.Pj), axis=(0, 1, 3, 4)) > 1e-12 * scale  # (k,)
    if motor_torque_limits is not None:
        active = active | (jnp.max(jnp.abs(coef.Uj), axis=(0, 1, 3)) > 1e-12)
    # The vertices are structure: the on/off combinations of the resistances that can be
    # active (`_candidates`: all with motor limits, else those of unactuated coordinates);
    # the others stay on. A vertex with a coordinate off is required only where that
    # coordinate is flagged low-speed, and only active ones are flagged.
    cand = _candidates(robot, motor_torque_limits is not None)
    leak = jnp.any(active & ~jnp.asarray(cand))
    verts = np.ones((2 ** sum(cand), k))
    for r, combo in enumerate(itertools.product((1.0, 0.0), repeat=sum(cand))):
        verts[r, np.flatnonzero(cand)] = combo
    verts = jnp.asarray(verts)
    z1 = jnp.abs(coef.z1)  # (N, 2, k)
    width = jnp.asarray(SATURATED_WIDTHS * robot.sign_width, dtype=float)
    mu = robot.mu * (1.0 - margin)
    u_cap = jnp.asarray(v_cap, dtype=float) ** 2
    if motor_speed_limits is not None:
        # each motor turns at gear ratio x its coordinate's rate, the rate per unit speed
        # times v: a largest v^2 at each knot side, the smaller of both sides per knot
        omega = _motor_limits(robot, motor_speed_limits, "motor_speed_limits") * (1.0 - margin)
        per_v = jnp.abs(coef.rate * robot.gear_ratios())  # (N, 2, nu)
        cap = jnp.where(per_v > 0, (omega / jnp.where(per_v > 0, per_v, 1.0)) ** 2, jnp.inf)
        u_cap = jnp.minimum(u_cap, jnp.min(cap, axis=(1, 2)))
    u_cap = jnp.broadcast_to(u_cap, sigma.shape)
    # The first search's low-speed knots. A rate that changes sign between two knots passes
    # through zero: both knots flagged. So are the knots that every search flags whatever
    # speeds it finds (`fastest_solution`'s growth, v <= sqrt(u_cap) at every knot): those
    # at rest (the first, the end and the padding that repeats it) and those whose rate
    # stays within the saturation width even at the knot's cap. Starting from them instead
    # of growing into them saves a search (the final set, and the profile, are the same:
    # the growth is monotone and they lie in its fixed point).
    sgn = jnp.sign(coef.z1)
    flip = sgn[1:, 0] != sgn[:-1, 1]
    low = jnp.zeros(z1.shape, bool)
    low = low.at[:-1, 1].set(flip).at[1:, 0].set(low[1:, 0] | flip)
    at_rest = (sigma <= 0.0) | (sigma >= end)
    low = low | at_rest[:, None, None] | (z1 * _root(u_cap)[:, None, None] < width)
    low = low & active
    return _Problem(sigma=sigma, coef=coef, verts=verts, active=active, low=low, mu=mu,
                    limits=limits, u_cap=u_cap, width=width, reached=reached, within=within,
                    residual=residual, leak=leak, reach=limit, end=end)  # fmt: skip


def fastest_solution(
    robot: AbstractRobot,
    scenario: Scenario,
    settings: SolverSettings,
    n: int = 2001,
    margin=1e-3,
    distance=None,
    v_cap=5.0,
    motor_torque_limits=None,
    motor_speed_limits=None,
) -> FastestSolution:
    """The fastest slip-safe profile as a pure function: `fastest_profile`'s method and
    arguments (``n`` static; every other number may be traced), whose failures are a
    `FastestSolution.status` rather than an exception, so that it compiles once and batches
    with `jax.vmap` over robots, paths (as tables of a fixed number of rows,
    `nonholo.Path.table`), friction coefficients, margins and limits. The low-speed
    searches run in a `jax.lax.while_loop` of at most `MAX_PASSES`."""
    pb = _problem(robot, scenario, settings, n, margin, distance, v_cap, motor_torque_limits,
                  motor_speed_limits)  # fmt: skip
    sigma, coef, verts, active = pb.sigma, pb.coef, pb.verts, pb.active
    mu, limits = pb.mu, pb.limits
    z1, width, low = jnp.abs(coef.z1), pb.width, pb.low

    def search(low):
        return _search(coef, _vertices(low, verts), mu, limits, sigma, pb.u_cap,
                       limited=motor_torque_limits is not None)

    def cond(state):
        return ~state[2]

    def body(state):
        low, passes, _, _, _ = state
        out = search(low)
        v = _root(out[0])
        grown = low | ((z1 * v[:, None, None] < width) & active)
        settled = jnp.array_equal(grown, low)
        done = settled | (passes + 1 >= MAX_PASSES)
        return jnp.where(done, low, grown), passes + 1, done, settled, out

    # as the host loop did: search, grow the low-speed set from the speeds found, and search
    # again until it no longer grows; the carry holds the last search's result
    out0 = jax.tree.map(lambda x: jnp.zeros(x.shape, x.dtype), jax.eval_shape(search, low))
    no = jnp.asarray(False)
    low, passes, _, settled, out = jax.lax.while_loop(
        cond, body, (low, jnp.asarray(0), no, no, out0))  # fmt: skip
    u, a, u_max, kk, ok = out
    v = _root(u)
    h = jnp.diff(sigma)
    vs = v[:-1] + v[1:]
    flat = h <= 0.0
    moving = jnp.all(flat | (vs > 0))
    dt = jnp.where(flat, 0.0, 2.0 * h / jnp.where(vs > 0, vs, 1.0))
    t = jnp.concatenate([jnp.zeros(1), jnp.cumsum(dt)])
    status = jnp.select(
        [~pb.reached, ~pb.within, ~(pb.residual <= AFFINE_RTOL), pb.leak, ~ok, ~moving,
         ~settled],
        [FastestStatus.NOT_REACHED, FastestStatus.DISTANCE, FastestStatus.NOT_AFFINE,
         FastestStatus.RESISTANCE, FastestStatus.NO_ACCELERATION, FastestStatus.NO_MOTION,
         FastestStatus.NOT_CONVERGED],
        FastestStatus.FOUND,
    )  # fmt: skip
    count = jnp.sum(sigma < pb.end) + 1
    ratios = _cone_ratios(coef, u, a, sigma, robot.mu)  # (N - 1, nc)
    top = jnp.argmax(ratios, axis=1)
    limit = (1.0 - jnp.asarray(margin, dtype=float)) * (1.0 - 1e-6)
    binds = (jnp.arange(ratios.shape[1])[None] == top[:, None]) & (ratios >= limit)
    share = jnp.sum(jnp.where(binds, h[:, None], 0.0), 0) / pb.end
    return FastestSolution(
        sigma=sigma, v=v, t=t, a=a, v_max=_root(u_max), v_stop=_root(kk),
        travel_time=jnp.where(status == FastestStatus.FOUND, t[-1], jnp.nan), count=count,
        affinity_residual=pb.residual, low_speed=low, passes=passes, status=status, reach=pb.reach,
        peak_ratio=jnp.max(ratios, 0), binding_share=share,
    )  # fmt: skip


_fastest_solution = eqx.filter_jit(fastest_solution)


def _float_as_array(x):
    """A Python float leaf as a float64 array (an input of the compiled program, not part
    of its structure); any other leaf as it is."""
    return jnp.asarray(x, dtype=float) if isinstance(x, float) else x


def fastest_profile(
    robot: AbstractRobot,
    scenario: Scenario,
    settings: SolverSettings,
    n: int = 2001,
    margin: float = 1e-3,
    distance: float | None = None,
    v_cap: float = 5.0,
    motor_torque_limits=None,
    motor_speed_limits=None,
) -> FastestProfile:
    """The fastest profile of A from rest to rest along ``scenario``'s path on which no
    wheel slips or tips (module docstring); ``scenario.profile`` is not used.

    - ``n``: knots of the uniform grid in distance (the joins are added), 3 .. 200001
    - ``margin``: the cones use mu (1 - margin), in [0, 0.5): covers the growth of the
      loads between knots, O(spacing^2) (docs/models.md: measured)
    - ``distance``: the distance of A (m), by default where E reaches the path's end
    - ``v_cap``: largest speed considered (m/s), (0, 100]
    - ``motor_torque_limits``: largest |moment| at each actuator's motor (N m; the moment at
      the joint over its gear ratio), in the order of ``robot.actuator_names``; > 0, inf for
      none; None (default): no limit. They are linear in (v^2, a) too, and get the margin
    - ``motor_speed_limits``: largest speed of each actuator's motor (rad/s: the gear ratio
      times the rate of its coordinate), same order; > 0, inf for none; None: no limit. A
      largest speed of A at each knot (the motors' rates are proportional to it there)

    Host-side: checks its arguments, runs the compiled `fastest_solution` (one program per
    grid size and path table size) and raises `ValueError` with the reason where it finds
    no profile. `fastest_solution` is the same method as a pure function (for `jax.jit` and
    `jax.vmap`)."""
    _check_robot(robot)
    if not isinstance(n, int) or not 3 <= n <= 200_001:
        raise ValueError(f"fastest_profile: n must be an integer in [3, 200001], got {n!r}")
    if not 0.0 <= margin < 0.5:
        raise ValueError(f"fastest_profile: margin must lie in [0, 0.5), got {margin}")
    if not 0.0 < v_cap <= 100.0:
        raise ValueError(f"fastest_profile: v_cap must lie in (0, 100] m/s, got {v_cap}")
    limits = None if motor_torque_limits is None else _motor_limits(robot, motor_torque_limits)
    speeds = (None if motor_speed_limits is None
              else _motor_limits(robot, motor_speed_limits, "motor_speed_limits"))  # fmt: skip
    path = scenario.path
    table = path.table(path_rows(len(path.segments))) if hasattr(path, "segments") else path
    number = lambda x: jnp.asarray(float(x))  # noqa: E731 (an input, not a new program)
    # a robot or profile changed with a Python float (`eqx.tree_at(..., robot, 60.0)`) holds
    # it as a leaf that `eqx.filter_jit` would take as static: one program per value
    robot, profile = jax.tree.map(_float_as_array, (robot, scenario.profile))
    sol = _fastest_solution(robot, Scenario(table, profile), settings, n,
                            number(margin), None if distance is None else number(distance),
                            number(v_cap), limits, speeds)  # fmt: skip
    status = int(sol.status)
    if status == FastestStatus.DISTANCE:
        raise ValueError(
            f"fastest_profile: distance must lie in (0, {float(sol.reach):g}] m (the robot's "
            f"kinematics turns singular beyond), got {distance:g}"
        )
    if status == FastestStatus.NOT_AFFINE:
        raise ValueError(
            f"fastest_profile: the loads of {type(robot).__name__} are not affine in (v^2, a) "
            f"(relative residual {float(sol.affinity_residual):.3g} > {AFFINE_RTOL:g}); the "
            "method needs them so"
        )
    if status not in (FastestStatus.FOUND, FastestStatus.NOT_CONVERGED):
        raise ValueError(f"fastest_profile: {FastestStatus.MESSAGES[status]}")
    return profile_of(sol)


#: Knots of the fastest profile behind the sensitivity metric ``fastest_travel_time``.
SENSITIVITY_POINTS = 1001


def sensitivity_metric(robot, scenario: Scenario, t, settings: SolverSettings,
                       geometry=None) -> Array:  # fmt: skip
    """T* of the fastest slip-safe profile along ``scenario``'s path, as the metric
    ``fastest_travel_time`` of `nonholo.sensitivities` (`fastest_solution` on
    `SENSITIVITY_POINTS` knots, its defaults otherwise; NaN where none is found). The run's
    grid ``t`` and ``geometry`` are not used: the search solves the geometry to the path's
    end. Forward mode only (``settings`` with `diffrax.ForwardMode` for geometry parameters)."""
    del t, geometry
    return fastest_solution(robot, scenario, settings, SENSITIVITY_POINTS).travel_time


def profile_of(sol: FastestSolution) -> FastestProfile:
    """The `FastestProfile` of one (unbatched) `FastestSolution` whose status is FOUND or
    NOT_CONVERGED: its first `count` knots (host side)."""
    m = int(sol.count)
    t, v = np.asarray(sol.t)[:m], np.asarray(sol.v)[:m]
    return FastestProfile(
        profile=KnotProfile(t, v), travel_time=jnp.asarray(t[-1]), sigma=sol.sigma[:m],
        a=sol.a[: m - 1], v_max=sol.v_max[:m], v_stop=sol.v_stop[:m],
        affinity_residual=sol.affinity_residual, low_speed=sol.low_speed[:m],
        passes=int(sol.passes), status=int(sol.status),
    )  # fmt: skip


# -- scenario files ---------------------------------------------------------------------------
def _segment_toml(seg) -> str:
    from .._model.paths import Arc, Bloss, Clothoid, Line

    if isinstance(seg, Line):
        return f'{{ kind = "line", length = {float(seg.length)!r} }}'
    if isinstance(seg, Arc):
        return (f'{{ kind = "arc", radius = {float(seg.radius)!r}, angle_deg = '
                f'{math.degrees(float(seg.angle))!r}, turn = "{seg.turn}" }}')  # fmt: skip
    if isinstance(seg, Clothoid | Bloss):
        kind = "clothoid" if isinstance(seg, Clothoid) else "bloss"
        return (f'{{ kind = "{kind}", length = {float(seg.length)!r}, kappa0 = '
                f'{float(seg.kappa0)!r}, kappa1 = {float(seg.kappa1)!r} }}')  # fmt: skip
    raise ValueError(f"scenario_toml: no TOML form for segment {type(seg).__name__}")


def scenario_toml(scenario: Scenario, fastest: FastestProfile, dt: float | None = None,
                  header: str = "") -> str:  # fmt: skip
    """A scenario file (`nonholo`) with ``scenario``'s path and the fastest profile's
    knots, sampled every ``dt`` s or a little less, so that the grid ends on the last knot
    (default: the median knot interval, at most 0.01 s; the simulator samples both sides of
    every knot besides)."""
    t = np.asarray(fastest.profile.t)
    v = np.asarray(fastest.profile.v)
    if dt is None:
        dt = float(min(0.01, np.median(np.diff(t))))
    # a whole number of steps to the last knot: the sampled grid ends at the arrival
    dt = float(t[-1]) / math.ceil(float(t[-1]) / dt)
    path = scenario.path
    segs = ",\n".join(f"  {_segment_toml(s)}" for s in path.segments)
    lines = [f"# {line}" for line in header.splitlines()] + [
        "[path]",
        f"x0 = {float(path.x0)!r}",
        f"y0 = {float(path.y0)!r}",
        f"heading0_deg = {math.degrees(float(path.heading0))!r}",
        f"segments = [\n{segs},\n]",
        "",
        "[profile]",
        'kind = "knots"',
        f"t = [{', '.join(repr(float(x)) for x in t)}]",
        f"v = [{', '.join(repr(float(x)) for x in v)}]",
        "",
        "[sampling]",
        f"dt = {dt!r}",
        f"duration = {float(t[-1])!r}",
        "",
    ]
    return "\n".join(lines)
