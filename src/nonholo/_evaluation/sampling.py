r"""Where a run is sampled, and how its peaks and integrals are taken: one policy for
`nonholo.run`, the command line, sweeps and envelopes.

Loads jump at every join of the path (the curvature steps, so $\ddot\gamma$ steps) and at
every knot of the speed profile (the acceleration steps); several of them spike there and
decay. A uniform grid only catches a spike if a sample lands on it. So:

1. **Events.** Each run is sampled on the user's grid *plus* every event instant inside it:
   each knot time of the profile and each time at which E reaches a join of the path
   ($t_j$ with $\sigma(t_j) = \sigma_j$, the join distances of the geometry solve). Every
   event is sampled twice, with the limits from the left and from the right (the profile's
   interval and the path piece that end there, and those that start there).
2. **Peaks.** The largest value over grid and events is refined inside its smooth piece,
   between the neighbouring samples, by Brent's method (`refine_max`: `REFINE_STEPS`
   parabolic or golden-section steps to `REFINE_XTOL` of the bracket), then polished by a
   secant step on the slope, so that the location is stationary to ~1e-13 s: the peak's
   derivative with respect to a parameter is the value's partial derivative there, and a
   location off by delta would add the slope times how fast the parameter moves the peak in
   time.
   Refined: the slip ratio of each contact, |moment| of each actuator, the drive moment and
   the actuators' power. A peak on an event
   is the event's one-sided value.
3. **Integrals** (energy $\int P\,dt$, and $\int u^2\,dt$ for RMS values) use Gauss-Lobatto
   quadrature on every interval between consecutive samples of grid and events: the two
   samples are the interval's end nodes (their one-sided values), the `QUAD_NODES` interior
   nodes lie strictly inside its smooth piece; the rule is of order $2 n_q + 2$.

Derivatives with respect to any parameter follow the events: a join time moves with the
path, so the quadrature intervals and a peak sitting on an event move with it.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._model.geometry import Geometry
from .._model.scenario import Scenario
from .._types import Array, Bool, Float, Int

#: Interior Gauss-Lobatto nodes per interval between consecutive samples (the interval's
#: two samples are the end nodes); the rule is of order 2 * QUAD_NODES + 2.
QUAD_NODES = 2
#: Steps of Brent's search refining each peak inside its smooth piece (`refine_max`), and
#: the location tolerance at which it stops, as a fraction of the bracket.
REFINE_STEPS = 16
REFINE_XTOL = 1e-7

#: Sample ranks: the order of samples that share a time (a left limit comes first).
RANK_LEFT, RANK_GRID, RANK_RIGHT, RANK_UNUSED = 0, 1, 2, 3


class Samples(eqx.Module):
    """The instants at which a run is evaluated (leading axis ``n``).

    - `t`: time (s); `left`: take limits from the left (an event's value just before it);
    - `piece`: the path piece whose formulas apply (-1: from the distance travelled);
    - `rank`: `RANK_GRID` for the user's grid, `RANK_LEFT` / `RANK_RIGHT` for the two sides
      of an event, `RANK_UNUSED` for an event outside the grid (its `valid` is false).
    - `num_grid`: the user's grid is the first `num_grid` samples (static).
    """

    t: Float[Array, " n"]
    left: Bool[Array, " n"]
    piece: Int[Array, " n"]
    rank: Int[Array, " n"]
    valid: Bool[Array, " n"]
    num_grid: int = eqx.field(static=True)

    @property
    def is_event(self) -> Array:
        return (self.rank == RANK_LEFT) | (self.rank == RANK_RIGHT)

    def order(self) -> Array:
        """Permutation sorting the samples by time, left limits before the grid before right
        limits at equal times, unused samples last."""
        t = jnp.where(self.valid, self.t, jnp.inf)
        return jnp.lexsort((self.rank, t))


def event_samples(scenario: Scenario, geometry: Geometry, t_grid: Float[Array, " n"]) -> Samples:
    """The user's grid ``t_grid`` followed by both sides of every knot of the profile and of
    every join that E reaches within the grid's span."""
    profile = scenario.profile
    t0, t1 = t_grid[0], t_grid[-1]
    n = t_grid.shape[0]
    t_knots = profile.knots()[0]
    joins = geometry.joins
    reached = joins <= jnp.minimum(geometry.sigma_end, geometry.sigma_stop)
    # A join the run never reaches has no time (inf); keep it out of the derivative (the
    # gradient of an unselected inf is NaN, which a where cannot mask afterwards).
    t_joins = jax.vmap(profile.time_at_distance)(jnp.where(reached, joins, 0.0))
    t_joins = jnp.where(reached, t_joins, jnp.inf)
    nk, nj = t_knots.shape[0], joins.shape[0]

    def inside(t):
        return jnp.isfinite(t) & (t >= t0) & (t <= t1)

    knot_ok = inside(t_knots)
    join_ok = inside(t_joins) & reached
    ev_t = jnp.concatenate([t_knots, t_knots, t_joins, t_joins])
    ev_ok = jnp.concatenate([knot_ok, knot_ok, join_ok, join_ok])
    ev_left = jnp.concatenate([jnp.ones(nk, bool), jnp.zeros(nk, bool),
                               jnp.ones(nj, bool), jnp.zeros(nj, bool)])  # fmt: skip
    j = jnp.arange(nj)
    ev_piece = jnp.concatenate([-jnp.ones(2 * nk, int), j, j + 1])
    ev_rank = jnp.where(ev_left, RANK_LEFT, RANK_RIGHT)
    return Samples(
        t=jnp.concatenate([t_grid, jnp.where(ev_ok, ev_t, t1)]),
        left=jnp.concatenate([jnp.zeros(n, bool), ev_left & ev_ok]),
        piece=jnp.concatenate([-jnp.ones(n, int), jnp.where(ev_ok, ev_piece, -1)]),
        rank=jnp.concatenate([jnp.full(n, RANK_GRID), jnp.where(ev_ok, ev_rank, RANK_UNUSED)]),
        valid=jnp.concatenate([jnp.ones(n, bool), ev_ok]),
        num_grid=n,
    )


def lobatto_rule(interior: int) -> tuple[np.ndarray, np.ndarray, float]:
    """Gauss-Lobatto rule on [0, 1] with ``interior`` nodes besides the two ends: the
    interior nodes, their weights, and the weight of each end. Exact for polynomials of
    degree 2 * interior + 1 (1: Simpson's rule; 2: order 6)."""
    n = interior + 2
    p = np.polynomial.legendre.Legendre.basis(n - 1)
    x = np.sort(p.deriv().roots().real)  # on [-1, 1]
    w = 2.0 / (n * (n - 1) * p(x) ** 2)
    return 0.5 * (x + 1.0), 0.5 * w, 1.0 / (n * (n - 1))


def quadrature_nodes(samples: Samples) -> tuple[Float[Array, " m"], Float[Array, " m"],
                                               Float[Array, " k"], Int[Array, " n"]]:  # fmt: skip
    """Gauss-Lobatto quadrature on every interval between consecutive samples in time order:
    the interval's two samples are its end nodes (their one-sided values: an event's left
    limit closes the piece before it, its right limit opens the next), and `QUAD_NODES`
    interior nodes lie strictly inside it, so each belongs to one smooth piece. Returns the
    interior nodes and their weights (``QUAD_NODES`` per interval), the end weight of each
    interval (``k`` = n - 1, applied to both of its ends) and the time order of the samples
    (`Samples.order`). Zero-length intervals (the two sides of an event) weigh 0."""
    xi, w, w_end = lobatto_rule(QUAD_NODES)
    order = samples.order()
    ts = jnp.where(samples.valid, samples.t, samples.t[samples.num_grid - 1])[order]
    a, b = ts[:-1], ts[1:]
    h = b - a
    nodes = a[:, None] + h[:, None] * jnp.asarray(xi)[None, :]
    weights = h[:, None] * jnp.asarray(w)[None, :]
    return nodes.reshape(-1), weights.reshape(-1), h * w_end, order


def integrate(f_samples, f_nodes, node_weights, end_weights, order) -> Array:
    """Per-interval integrals (k,) of a quantity given at the samples (n, in their own
    order) and at the interior nodes of `quadrature_nodes`."""
    fs = f_samples[order]
    ends = end_weights * (fs[:-1] + fs[1:])
    return ends + jnp.sum((node_weights * f_nodes).reshape(-1, QUAD_NODES), axis=1)


def sample_weights(end_weights, order) -> Array:
    """The weight of each sample (n, in the samples' own order) in the whole integral of
    `quadrature_nodes`: the end weights of the (at most two) intervals it closes or opens.
    Then the integral over the run is ``sample_weights @ f_samples + node_weights @
    f_nodes``, the sum of `integrate`'s intervals without gathering the samples into time
    order for every quantity."""
    n = order.shape[0]
    return jnp.zeros(n).at[order[:-1]].add(end_weights).at[order[1:]].add(end_weights)


def refine_max(value, lo, hi, steps: int = REFINE_STEPS, polish: bool = True):
    r"""Maximise ``value(t)``, smooth and unimodal on ``[lo, hi]``, by Brent's method
    (R. P. Brent, *Algorithms for Minimization without Derivatives*, 1973, ch. 5): parabolic
    steps through the three best points where they are safe, golden-section steps where
    not, inside a bracket that always holds the maximum; values only, ``steps`` of them after
    the first (a fixed count: vmapped runs share one loop; a search that has converged to
    `REFINE_XTOL` of the bracket stops moving). Then one secant step on the slope (by
    `jax.jvp` in t) from the two best points polishes the location (kept only inside the
    bracket). Returned with the gradient stopped: the value there is differentiated by the
    caller (at a smooth interior maximum the location drops out of the peak's derivative).
    A bracket of zero length returns ``lo``.

    ``polish=False`` skips the secant step, for callers that want the peak's value and not
    its derivative: ``value`` then returns ``(f, aux)`` and the result is ``(t, f, aux)``
    at the best point found, with ``aux`` any pytree computed beside ``f`` (no further
    evaluation: the program holds one copy of ``value``). The location is then within about
    `REFINE_XTOL` of the bracket and the value within ~1e-12 of the polished one's (a
    maximum is flat: a location off by delta changes it by f_tt delta^2 / 2; measured 7e-13
    for a 4 ms spike in a 100 ms bracket)."""
    if polish:
        f_aux = lambda tt: (value(tt), None)
    else:
        f_aux = value
    golden = 0.5 * (3.0 - np.sqrt(5.0))
    width = hi - lo
    a0, b0 = lo + 1e-9 * width, hi - 1e-9 * width
    tol1 = REFINE_XTOL * width
    tol2 = 2.0 * tol1
    x0 = a0 + golden * (b0 - a0)
    signed = lambda mag, s: jnp.where(s >= 0, jnp.abs(mag), -jnp.abs(mag))

    # Minimises f = -value. State: bracket (a, b); x the best point, w the second best, v
    # the previous w, their values; d the last step, e the one before (Brent's notation).
    # The loop evaluates ``value`` once per pass (pass 0 at the first golden point), so the
    # program holds one traced copy of it (each copy of a run's point evaluation adds
    # seconds to the compile: two in all with the slope's, one without the polish).
    def body(i, carry):
        (a, b, x, w, v, fx, fw, fv, d, e), aux_x = carry
        xm = 0.5 * (a + b)
        done = jnp.abs(x - xm) <= tol2 - 0.5 * (b - a)
        # The parabola through x, w, v: accepted if it falls inside the bracket and moves
        # less than half the step before last (else the search might stall).
        r = (x - w) * (fx - fv)
        q = (x - v) * (fx - fw)
        p = (x - v) * q - (x - w) * r
        q = 2.0 * (q - r)
        p = jnp.where(q > 0, -p, p)
        q = jnp.abs(q)
        para = ((jnp.abs(e) > tol1) & (jnp.abs(p) < jnp.abs(0.5 * q * e)) & (p > q * (a - x))
                & (p < q * (b - x)))  # fmt: skip
        d_para = p / jnp.where(para, q, 1.0)
        near_end = (x + d_para - a < tol2) | (b - x - d_para < tol2)
        d_para = jnp.where(near_end, signed(tol1, xm - x), d_para)
        e_gold = jnp.where(x >= xm, a - x, b - x)
        d_new = jnp.where(para, d_para, golden * e_gold)
        e_new = jnp.where(para, d, e_gold)
        u = jnp.where(jnp.abs(d_new) >= tol1, x + d_new, x + signed(tol1, d_new))
        first = i == 0
        fu, aux_u = f_aux(jnp.where(first, x0, u))
        fu = -fu
        better = fu <= fx
        a2 = jnp.where(better, jnp.where(u >= x, x, a), jnp.where(u < x, u, a))
        b2 = jnp.where(better, jnp.where(u >= x, b, x), jnp.where(u < x, b, u))
        to_w = ~better & ((fu <= fw) | (w == x))
        to_v = ~better & ~to_w & ((fu <= fv) | (v == x) | (v == w))
        pick = lambda yes, no, cond: jnp.where(cond, yes, no)
        stepped = (
            a2, b2, pick(u, x, better), pick(x, pick(u, w, to_w), better),
            pick(w, pick(u, v, to_v), better | to_w), pick(fu, fx, better),
            pick(fx, pick(fu, fw, to_w), better), pick(fw, pick(fu, fv, to_v), better | to_w),
            d_new, e_new,
        )  # fmt: skip
        filled = (a, b, x0, x0, x0, fu, fu, fu, jnp.zeros_like(d), jnp.zeros_like(e))
        state = tuple(jnp.where(first, f, jnp.where(done, c, s))
                      for f, c, s in zip(filled, carry[0], stepped, strict=True))  # fmt: skip
        # The extra outputs follow the best point: those of u where u became it.
        take_u = first | (~done & better)
        aux = jax.tree.map(lambda new, old: jnp.where(take_u, new, old), aux_u, aux_x)
        return state, aux

    # The initial carry varies with the bracket wherever the bracket does (vmapped over runs
    # and searches): every pass overwrites it, but a constant start would make each vmap
    # level batch the loop's body twice to find which carries vary (JAX's while-loop
    # batching rule), a second trace of a run's point evaluation per level.
    z = 0.0 * a0
    # The extra outputs' shapes: ``value`` traced once more, abstractly (no computation).
    aux0 = None if polish else jax.tree.map(
        lambda sd: jnp.zeros(sd.shape, sd.dtype) + z.astype(sd.dtype),
        jax.eval_shape(lambda tt: f_aux(tt)[1], a0))  # fmt: skip
    (a, b, x, w, _, fx, _, _, _, _), aux = jax.lax.fori_loop(
        0, steps + 1, body, ((a0, b0, x0, x0, x0, z, z, z, z, z), aux0)
    )
    if not polish:
        found = hi > lo
        return jax.lax.stop_gradient((jnp.where(found, x, lo), -fx, aux))
    # One secant step on the slope (forward-mode derivative in t, exact to rounding) from
    # the two best points: values alone cannot place a maximum closer than
    # ~sqrt(rounding / curvature), slopes can. Where the location misses the stationary
    # point by delta, d peak / d theta is off by f_tt delta times the rate at which theta
    # moves the peak in time (a spike 4 ms after a join, delayed by an arc's radius).
    slope = lambda tt: jax.jvp(value, (tt,), (jnp.ones_like(tt),))[1]
    t0 = jnp.where(w != x, w, jnp.where(x + tol1 < b, x + tol1, x - tol1))
    s0, s1 = jax.vmap(slope)(jnp.stack([t0, x]))  # one traced copy of the slope
    den = s1 - s0
    t2 = x - s1 * (x - t0) / jnp.where(den != 0, den, 1.0)
    secant_ok = (
        (den != 0) & jnp.isfinite(t2) & (t2 >= a - tol2) & (t2 <= b + tol2) & (t2 > lo) & (t2 < hi)
    )
    best = jnp.where(secant_ok, t2, x)
    return jax.lax.stop_gradient(jnp.where(hi > lo, best, lo))
