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
   between the neighbouring samples, by Brent's method (`refine_max`: started from the best
   sample and its two neighbours, `WARM_STEPS` parabolic or golden-section steps to
   `REFINE_XTOL` of the bracket), then polished by a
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
#: Steps of the search started from known points (the best sample and its neighbours):
#: each run's peaks start there (`refine_max`'s ``start``).
WARM_STEPS = 10

#: The summary rule (`summary_points`): Gauss-Legendre nodes per interval, the interior
#: split points of a run (evenly apart in half its time plus half its distance), the layer
#: mesh around an instant where a smoothed sign switches (multiples of the layer's width;
#: the rule on each cell is mapped by asinh, `_mapped_nodes`), and the number of layer
#: sides the rule resolves (a switch inside a piece has two, one at an event one).
GAUSS_NODES = 8
SPLITS = 32
LAYER_MESH = (1.0, 4.0, 36.0)
LAYER_SLOTS = 14
#: A rate within this many sign widths of zero at an event's side, moving away from zero,
#: starts a layer there (beyond it tanh is saturated to 2 exp(-24)).
END_WIDTHS = 12.0
#: Newton steps (safeguarded by the bracket) that place a rate's zero crossing.
CROSSING_STEPS = 8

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


def refine_max(value, lo, hi, steps: int | None = None, polish: bool = True, start=None):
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

    ``start`` = (x, f(x), w, f(w), v, f(v)): points already evaluated, x the best of them
    and w, v the bracket's ends (w the better; one neighbour may serve as both), whose values
    start the search instead of a golden-section point, so that its first step can be a
    parabola; ``steps`` (default `WARM_STEPS`) evaluations follow. Without it ``steps``
    (default `REFINE_STEPS`) follow the first.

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
    warm = start is not None
    if steps is None:
        steps = WARM_STEPS if warm else REFINE_STEPS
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
        first = (i == 0) & (not warm)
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
    if warm:
        # The search starts from known points: the best sample ``x`` and its neighbours at
        # the bracket's ends (``w`` the better of them), values given (of ``value``); the
        # first step may then be parabolic (d and e as after steps the bracket's size).
        xs, fxs, ws, fws, vs, fvs = start
        init = (lo + z, hi + z, xs + z, ws + z, vs + z, -fxs + z, -fws + z, -fvs + z,
                width + z, width + z)  # fmt: skip
        (a, b, x, w, _, fx, _, _, _, _), aux = jax.lax.fori_loop(0, steps, body, (init, aux0))
    else:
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
    # A warm start's best point may be a given end of the bracket (a peak on an event): the
    # polish and the result stay strictly inside it, as a cold search's points do, so that a
    # value taken there is the piece's own (its caller then keeps the event's value, whose
    # instant carries the event's derivatives) and a slope is not taken across a join.
    x = jnp.clip(x, a0, b0)
    # (w evaluated by the search: strictly inside the bracket, not a given end point)
    t0 = jnp.where((w != x) & (w > a0) & (w < b0), w,
                   jnp.where(x + tol1 < b, x + tol1, x - tol1))  # fmt: skip
    s0, s1 = jax.vmap(slope)(jnp.stack([t0, x]))  # one traced copy of the slope
    den = s1 - s0
    t2 = x - s1 * (x - t0) / jnp.where(den != 0, den, 1.0)
    secant_ok = (
        (den != 0) & jnp.isfinite(t2) & (t2 >= a - tol2) & (t2 <= b + tol2) & (t2 > lo) & (t2 < hi)
    )
    best = jnp.clip(jnp.where(secant_ok, t2, x), a0, b0)
    return jax.lax.stop_gradient(jnp.where(hi > lo, best, lo))


class Points(eqx.Module):
    """Where a run's summary is evaluated (`summary_points`): `samples` (both sides of every
    event, the run's two ends, then the Gauss nodes of every interval) and each point's
    weight in the integrals over the run (zero for the events and ends). `layers`: the
    switching instants found and used, and `layers_missed`: those left out (more than
    `LAYER_SLOTS`)."""

    samples: Samples
    weights: Float[Array, " n"]
    layers: Int[Array, ""]
    layers_missed: Int[Array, ""]
    layer_t: Float[Array, " k"]  # each slot's anchor (s), width (s), side (+-1), use
    layer_width: Float[Array, " k"]
    layer_side: Float[Array, " k"]
    layer_used: Bool[Array, " k"]
    num_events: int = eqx.field(static=True, default=0)  # the samples' leading event values

    def time_order(self) -> tuple[Array, Array]:
        """`Samples.order` of the points, and its inverse (each point's place in it), by a
        merge instead of a sort: the points after the first `num_events` (the Gauss nodes)
        are in time order already, all of rank `RANK_GRID`, and only the few event values
        are placed among them (a sort of ~900 points took ~2.5% of a design sweep). The same
        permutation: at equal times left limits, then grid ranks (events before nodes, by
        index), then right limits; unused events last."""
        s, ne = self.samples, self.num_events
        n = s.t.shape[0]
        te = jnp.where(s.valid[:ne], s.t[:ne], jnp.inf)
        re = s.rank[:ne]
        tn = s.t[ne:]
        e_order = jnp.lexsort((re, te))
        e_place = jnp.zeros(ne, int).at[e_order].set(jnp.arange(ne))
        right = re == RANK_RIGHT
        # nodes before each event: those earlier, and those at its time if it is a right limit
        nodes_before = jnp.where(right, jnp.searchsorted(tn, te, side="right"),
                                 jnp.searchsorted(tn, te, side="left"))  # fmt: skip
        # events before each node: left limits and grid values at or before its time, right
        # limits before it (unused ones sit at infinity)
        at_or_before = jnp.sort(jnp.where(right, jnp.inf, te))
        before = jnp.sort(jnp.where(right, te, jnp.inf))
        events_before = (jnp.searchsorted(at_or_before, tn, side="right")
                         + jnp.searchsorted(before, tn, side="left"))  # fmt: skip
        position = jnp.concatenate([e_place + nodes_before.astype(int),
                                    jnp.arange(n - ne) + events_before.astype(int)])  # fmt: skip
        order = jnp.zeros(n, int).at[position].set(jnp.arange(n))
        return order, position


def _gauss_rule(k: int) -> tuple[np.ndarray, np.ndarray]:
    x, w = np.polynomial.legendre.leggauss(k)
    return 0.5 * (x + 1.0), 0.5 * w


@eqx.filter_custom_jvp
def _moving_root(root, slope, coord, inputs):
    r"""``root``, the instants where the rates ``coord`` of the run of ``inputs`` = (robot,
    scenario, geometry) pass a level (their slopes there ``slope``), with the derivative of a
    root that moves with the inputs: by the implicit function theorem
    $dt_c = -(\partial g / \partial\theta)\,d\theta / \dot g$, one evaluation of the rates
    with the inputs' tangents. Only a derivative evaluates anything: a program that takes
    none carries no copy of the motion for it."""
    del slope, coord, inputs
    return root


@_moving_root.def_jvp
def _moving_root_jvp(primals, tangents):
    from .._model.motion import motion_at

    root, slope, coord, inputs = primals

    def rate(inputs):
        robot, scenario, geometry = inputs
        m = motion_at(robot, scenario, geometry, root, jnp.zeros_like(root, bool),
                      -jnp.ones(root.shape, int))  # fmt: skip
        return jnp.take_along_axis(m.qd, coord[:, None], axis=1)[:, 0]

    _, dg = eqx.filter_jvp(rate, (inputs,), (tangents[3],))
    dg = jnp.zeros_like(root) if dg is None else dg
    return root, -dg / jnp.where(slope != 0, slope, 1.0)


def summary_points(robot, scenario: Scenario, geometry: Geometry, t0, t1) -> Points:
    r"""The points of the summary rule over ``[t0, t1]`` (docs/models.md, "Sampling policy").

    Between consecutive events every load is a smooth function of time, so the integrals are
    taken on each smooth piece by a Gauss-Legendre rule (`GAUSS_NODES` per interval) and the
    peaks are bracketed on the same nodes plus both sides of every event. The intervals are
    cut at:

    - the events (`event_samples`) and the run's ends;
    - `SPLITS` instants evenly apart in half the run's time plus half its distance
      (`_even_splits`: no interval spans more than 2 / 33 of either);
    - **layers**: where a rate that enters a resistance through the smooth sign
      tanh(rate / w) (`robot.smooth_sign_coordinates`) passes through zero with slope g', the
      sign switches within w / |g'| (milliseconds), a near-jump inside a smooth piece. Each
      side of such an instant t_c gets the graded cuts t_c +- (w / |g'|) `LAYER_MESH`, within
      its piece, and the Gauss rule of each cell is taken in asinh((t - t_c) / W)
      (`_mapped_nodes`). The instants are: a sign change of the rate between consecutive scouts (the
      events and the splits), placed by safeguarded Newton steps; a rate within
      `END_WIDTHS` widths of zero at one side of an event, moving away from it (a start
      from rest, a steering rate that sets off at a join), at the zero of its tangent; and
      a rate that passes one width from zero between consecutive scouts without crossing
      it (it decays into the layer or leaves it), where |rate| = w.
      A layer whose cut at ``LAYER_MESH[1]`` widths would not fit in its piece is smooth enough
      for the rule and is left out; at most `LAYER_SLOTS` sides are used, the narrowest first
      (`Points.layers_missed` counts the sides left out).

    The cuts other than the events carry no derivative (the integral does not depend on them
    to the rule's accuracy); the events' do. None depends on the user's time step."""
    from .._model.motion import motion_at

    profile = scenario.profile
    geometry = geometry.with_polynomials()
    t0, t1 = jnp.asarray(t0, float), jnp.asarray(t1, float)
    ev = event_samples(scenario, geometry, jnp.stack([t0, t1]))
    ne = ev.t.shape[0]
    # -- scouts: events, ends and splits ----------------------------------------------------
    frozen = jax.lax.stop_gradient((robot, scenario, geometry, t0, t1))
    f_robot, f_sc, f_geo, f_t0, f_t1 = frozen
    f_prof = f_sc.profile
    idx = np.array([robot.coordinate_names.index(c) for c in robot.smooth_sign_coordinates],
                   dtype=int)  # fmt: skip
    # the splits, and the spare cuts that refine them where layer slots stay unused, in one
    # search (`_even_splits`)
    n_spare = LAYER_SLOTS * (len(LAYER_MESH) + 1) if idx.size else 0
    fractions = np.concatenate([np.arange(1, SPLITS + 1) / (SPLITS + 1),
                                (np.arange(n_spare) + 0.5) / max(n_spare, 1)])  # fmt: skip
    t_even = _even_splits(f_prof, f_t0, f_t1, jnp.asarray(fractions))
    t_split, spare = t_even[:SPLITS], t_even[SPLITS:]
    ns = t_split.shape[0]
    boundary = jnp.concatenate([jnp.ones(ne, bool), jnp.zeros(ns, bool)])
    sc_t = jnp.concatenate([jax.lax.stop_gradient(ev.t), t_split])
    # the same with the events' derivatives (a layer that starts at an event moves with it)
    sc_tm = jnp.concatenate([jnp.where(ev.valid, ev.t, t1), t_split])
    sc_left = jnp.concatenate([ev.left, jnp.zeros(ns, bool)])
    sc_piece = jnp.concatenate([ev.piece, -jnp.ones(ns, int)])
    sc_rank = jnp.concatenate([ev.rank, jnp.full(ns, RANK_GRID)])
    sc_valid = jnp.concatenate([ev.valid, jnp.ones(ns, bool)])
    order = jnp.lexsort((sc_rank, jnp.where(sc_valid, sc_t, jnp.inf)))
    sc_t, sc_tm, sc_left, sc_piece, boundary, sc_valid = (
        x[order] for x in (sc_t, sc_tm, sc_left, sc_piece, boundary, sc_valid))
    width = f_robot.sign_width
    # the events' times in order, bounding the smooth pieces
    e_order = jnp.argsort(jnp.where(ev.valid, jax.lax.stop_gradient(ev.t), jnp.inf))
    e_t = jnp.where(ev.valid, jax.lax.stop_gradient(ev.t), f_t1)[e_order]
    e_tm = jnp.where(ev.valid, ev.t, t1)[e_order]  # with their derivatives
    if idx.size:
        m = motion_at(f_robot, f_sc, f_geo, jnp.where(sc_valid, sc_t, f_t1), sc_left, sc_piece)
        g, gd = m.qd[:, idx], m.qdd[:, idx]  # (n, J)
        J = idx.size
        a, b = sc_t[:-1], sc_t[1:]
        pair = sc_valid[:-1] & sc_valid[1:] & (b > a)
        i_lo = jnp.clip(jnp.searchsorted(e_t, a, side="right") - 1, 0, ne - 1)
        i_hi = jnp.clip(jnp.searchsorted(e_t, b, side="left"), 0, ne - 1)
        lo, hi = e_t[i_lo], e_t[i_hi]
        ga, gb = g[:-1], g[1:]
        # Candidates, per pair of consecutive scouts and rate (flattened pair-major): a root
        # of s g(t) - target between the pair's ends, the layer's anchor and side.
        flat = lambda x: jnp.broadcast_to(x, ga.shape).reshape(-1)
        coord = flat(jnp.asarray(idx)[None, :])
        # interior: a sign change; the layer is centred on the zero
        c_ok = flat(pair[:, None] & (ga * gb < 0))
        # ends: at an event's side the rate within `reach` widths of zero and, at the pair's
        # other end, a width further from it; the layer starts at the event and its width is
        # the time the rate takes to move one sign width (w / |g'| where it grows linearly,
        # sqrt(2 w / |g''|) where it starts with zero slope, as after a clothoid's start)
        near_a = (jnp.abs(ga) < END_WIDTHS * width) & (jnp.abs(gb) > jnp.abs(ga) + width)
        near_b = (jnp.abs(gb) < END_WIDTHS * width) & (jnp.abs(ga) > jnp.abs(gb) + width)
        # (a pair whose rate changes sign has its crossing's layer instead)
        no_cross = pair[:, None] & ~(ga * gb < 0)
        l_ok = flat(no_cross & boundary[:-1, None] & near_a)
        r_ok = flat(no_cross & boundary[1:, None] & near_b)
        # the ends' duplicates (one event side, rates that switch together within a factor 2
        # of each other's width, estimated as w / |g'|: wheels that start together) once
        # (the smaller of w / |g'| at the event and the chord's: finite where g' = 0)
        chord = width * (b - a)[:, None] / jnp.maximum(jnp.abs(jnp.abs(gb) - jnp.abs(ga)), width)
        est_l = flat(jnp.minimum(width / jnp.abs(gd[:-1]), chord))
        est_r = flat(jnp.minimum(width / jnp.abs(gd[1:]), chord))

        # An end is a duplicate where the next smaller estimate among the same anchor's and
        # side's ends is at least half its own. One pair of scouts holds each anchor and side
        # (scouts at one time form no pair), so the comparison runs over a pair's J rates
        # (J x J; a sort of all ends by anchor, side and estimate cost ~5% of a design sweep).
        def unique(ok, est):
            ok, est = ok.reshape(-1, J), est.reshape(-1, J)
            k = jnp.arange(J)
            # below[p, i, m]: rate m of pair p is ok and comes before rate i (estimate, index)
            below = ok[:, None, :] & ((est[:, None, :] < est[:, :, None])
                                      | ((est[:, None, :] == est[:, :, None])
                                         & (k[None, None, :] < k[None, :, None])))  # fmt: skip
            prev = jnp.max(jnp.where(below, est[:, None, :], -jnp.inf), axis=2)
            dup = jnp.any(below, axis=2) & (est <= 2.0 * prev)
            return (ok & ~dup).reshape(-1)

        e_ok = jnp.concatenate([unique(l_ok, est_l), unique(r_ok, est_r)])
        e_est = jnp.concatenate([est_l, est_r])
        # entries: a rate that passes one sign width from zero between the pair without
        # crossing it (it decays into the layer, as a steering rate on a final straight, or
        # leaves it): the layer is centred where |rate| = w (a pair with an end's layer has
        # that one instead)
        level = (jnp.abs(ga) - width) * (jnp.abs(gb) - width) < 0
        n_ok = flat(no_cross & level & ~(boundary[:-1, None] & near_a)
                    & ~(boundary[1:, None] & near_b))  # fmt: skip
        n_est = flat(width * (b - a)[:, None]
                     / jnp.maximum(jnp.abs(jnp.abs(gb) - jnp.abs(ga)), 1e-300))  # fmt: skip
        # One pool of slots, one side of one layer each: a crossing's two sides, the ends,
        # an entry's two sides; the narrowest layers get them (a crossing's and an entry's
        # width estimated from the chord)
        npj = ga.size
        c_est = flat(width * (b - a)[:, None] / jnp.maximum(jnp.abs(gb - ga), 1e-300))
        pool_ok = jnp.concatenate([c_ok, c_ok, e_ok, n_ok, n_ok])
        pool_est = jnp.concatenate([c_est, c_est, e_est, n_est, n_est])
        # (top_k, ties to the lower index: the order of a sort by (not ok, estimate, index),
        # without sorting the whole pool, which cost ~5% of a two-wheeled design sweep)
        pick = jax.lax.top_k(-jnp.where(pool_ok, pool_est, jnp.inf), LAYER_SLOTS)[1].astype(int)
        # 0, 1: a crossing's sides; 2, 3: left, right ends; 4, 5: an entry's sides
        group, fi = pick // npj, pick % npj
        ci = fi // J
        coord_s = coord[fi]
        g_lo, g_hi = flat(ga)[fi], flat(gb)[fi]
        is_end = (group == 2) | (group == 3)
        is_left = group == 2
        is_entry = group >= 4
        g_ev = jnp.where(is_left, g_lo, g_hi)  # the event side's rate (ends)
        g_far = jnp.where(is_left, g_hi, g_lo)
        sgn = jnp.where(is_end, jnp.sign(g_far), jnp.sign(g_hi))
        target = jnp.where(is_end, jnp.abs(g_ev) + width, jnp.where(is_entry, width, 0.0))
        xa, xb = a[ci], b[ci]
        ha, hb = sgn * g_lo - target, sgn * g_hi - target
        x0 = xa - ha * (xb - xa) / jnp.where(hb != ha, hb - ha, 1.0)

        def newton(_, carry):
            xa, xb, x, slope = carry
            mm = motion_at(f_robot, f_sc, f_geo, x, jnp.zeros_like(x, bool), -jnp.ones_like(ci))
            gx = jnp.take_along_axis(mm.qd, coord_s[:, None], axis=1)[:, 0]
            sx = jnp.take_along_axis(mm.qdd, coord_s[:, None], axis=1)[:, 0]
            hx, dh = sgn * gx - target, sgn * sx
            below = jnp.sign(hx) == jnp.sign(ha)
            xa, xb = jnp.where(below, x, xa), jnp.where(below, xb, x)
            xn = x - hx / jnp.where(dh != 0, dh, 1.0)
            # (inclusive: a converged step moves x by less than its ulp and lands on the
            # bracket's end that x became; a strict test took that for a step outside and
            # bisected away from the root: a start from rest got a layer 7x too wide)
            inside = (dh != 0) & (xn >= jnp.minimum(xa, xb)) & (xn <= jnp.maximum(xa, xb))
            return xa, xb, jnp.where(inside, xn, 0.5 * (xa + xb)), sx

        _, _, root, slope = jax.lax.fori_loop(0, CROSSING_STEPS, newton,
                                              (xa, xb, x0, 0.0 * x0))  # fmt: skip
        anchor = jnp.where(is_end, jnp.where(is_left, a[ci], b[ci]), root)
        wl = jnp.where(is_end, jnp.abs(root - anchor),
                       width / jnp.where(slope != 0, jnp.abs(slope), jnp.inf))  # fmt: skip
        span = (hi - lo)[ci]
        okl = pool_ok[pick] & jnp.isfinite(root) & (wl > 0) & (LAYER_MESH[1] * wl < span)
        sl = jnp.where(is_end, jnp.where(is_left, 1.0, -1.0),
                       jnp.where((group == 0) | (group == 4), -1.0, 1.0))  # fmt: skip
        # the anchors and the piece's ends with the events' derivatives: a mesh at an event
        # moves with it rigidly, and a cut clipped to an event is the event
        # (a crossing moves with the parameters as -g_theta / g_t: `_moving_root`)
        moved = _moving_root(root, slope, coord_s, (robot, scenario, geometry))
        tl = jnp.where(is_end, jnp.where(is_left, sc_tm[:-1][ci], sc_tm[1:][ci]), moved)
        lol, hil = e_tm[i_lo][ci], e_tm[i_hi][ci]
        used = jnp.sum(okl)
        missed = jnp.sum(pool_ok) - jnp.sum(pool_ok[pick])
        mesh = jnp.asarray((0.0,) + LAYER_MESH)
        cuts = tl[:, None] + sl[:, None] * wl[:, None] * mesh[None, :]
        cuts = jnp.clip(jnp.where(okl[:, None] & jnp.isfinite(cuts), cuts, f_t1),
                        lol[:, None], hil[:, None])  # fmt: skip
        cuts = jnp.where(okl[:, None], cuts, f_t1).reshape(-1)
    else:
        cuts = tl = wl = sl = jnp.zeros(0)
        okl = jnp.zeros(0, bool)
        used = missed = jnp.zeros((), int)
    # -- breakpoints: the events keep their derivatives --------------------------------------
    # (one per event: the two ends, then the knots' and the joins' left sides)
    nk, nj = profile.knots()[0].shape[0], geometry.joins.shape[0]
    one_side = np.r_[0:2 + nk, 2 + 2 * nk:2 + 2 * nk + nj]
    t_ev = jnp.where(ev.valid, ev.t, t1)[one_side]
    # spare layer cuts (slots left unused) refine the even splits instead
    if cuts.shape[0]:
        cuts = jnp.where(jnp.repeat(okl, len(LAYER_MESH) + 1), cuts, spare)
    bp = jnp.concatenate([t_ev, t_split, cuts])
    bp = jnp.sort(jnp.clip(bp, t0, t1))
    nodes, node_w = _mapped_nodes(bp[:-1], bp[1:], tl, wl, sl, okl)
    # (formed once: without the barrier XLA fuses the mapping, its gathers and transcendental
    # functions, into every consumer of the nodes in the point evaluation, and recomputes it
    # there: the two-wheeled design sweep ran ~20% slower)
    nodes, node_w = jax.lax.optimization_barrier((nodes, node_w))
    nn = nodes.shape[0]
    samples = Samples(
        t=jnp.concatenate([ev.t, nodes]),
        left=jnp.concatenate([ev.left, jnp.zeros(nn, bool)]),
        piece=jnp.concatenate([ev.piece, -jnp.ones(nn, int)]),
        rank=jnp.concatenate([ev.rank, jnp.full(nn, RANK_GRID)]),
        valid=jnp.concatenate([ev.valid, jnp.ones(nn, bool)]),
        num_grid=0,
    )
    weights = jnp.concatenate([jnp.zeros(ne), node_w])
    return Points(samples=samples, weights=weights, layers=used, layers_missed=missed,
                  layer_t=tl, layer_width=wl, layer_side=sl, layer_used=okl, num_events=ne)


def _even_splits(profile, t0, t1, fractions):
    r"""The instants t in [t0, t1] at which the measure $m(t) = ((t - t_0) / (t_1 - t_0) +
    (s(t) - s(t_0)) / (s(t_1) - s(t_0))) / 2$ (half time, half distance travelled) takes the
    values ``fractions``, by bisection (m is increasing): cuts n of them evenly apart leave no
    interval longer than 2 / (n + 1) of the run's time or of its distance. Without motion,
    the measure is time alone."""
    s0, s1 = profile.distance(t0), profile.distance(t1)
    moved = s1 > s0
    span_t = jnp.where(t1 > t0, t1 - t0, 1.0)
    span_s = jnp.where(moved, s1 - s0, 1.0)

    def measure(t):
        m_t = (t - t0) / span_t
        s = jax.vmap(profile.distance)(t)
        return jnp.where(moved, 0.5 * (m_t + (s - s0) / span_s), m_t)

    def body(_, carry):
        lo, hi = carry
        mid = 0.5 * (lo + hi)
        below = measure(mid) < fractions
        return jnp.where(below, mid, lo), jnp.where(below, hi, mid)

    lo = jnp.full(fractions.shape, t0)
    lo, hi = jax.lax.fori_loop(0, 52, body, (lo, jnp.full(fractions.shape, t1)))
    return 0.5 * (lo + hi)


def _mapped_nodes(lo, hi, anchor, width, side, used):
    r"""`GAUSS_NODES` Gauss-Legendre nodes and weights on each interval [lo, hi] (k,), flat
    (k * GAUSS_NODES,). An interval inside one side of a layer (between its anchor $t_c$ and
    $t_c \pm W$ `LAYER_MESH[-1]`, on the layer's ``side``) takes the rule in
    $x = \operatorname{asinh}((t - t_c) / (\pm W))$: $t = t_c \pm W \sinh x$ spreads the
    nodes geometrically away from the anchor, and the smooth sign's switch
    $\tanh(\sinh x)$ is analytic in a strip of half-width $\pi/2$ about the real axis in
    $x$, whatever $W$ is, where in $t$ it is $\pi W / 2$: a rule in $x$ converges as fast on
    the layer as on any smooth piece. Where layers overlap the narrowest is used."""
    xi, wi = _gauss_rule(GAUSS_NODES)
    xi, wi = jnp.asarray(xi), jnp.asarray(wi)
    h = hi - lo
    plain_t = lo[:, None] + h[:, None] * xi[None, :]
    plain_w = h[:, None] * wi[None, :]
    if anchor.shape[0] == 0:
        return plain_t.reshape(-1), plain_w.reshape(-1)
    w = jax.lax.stop_gradient(width)
    span = LAYER_MESH[-1] * w
    # (k, slots): the interval lies on the slot's side of its anchor, within its span
    da = side[None, :] * (lo[:, None] - anchor[None, :])
    db = side[None, :] * (hi[:, None] - anchor[None, :])
    slack = 1e-9 * span[None, :]
    inside = (used[None, :] & (jnp.minimum(da, db) >= -slack)
              & (jnp.maximum(da, db) <= span[None, :] + slack))  # fmt: skip
    j = jnp.argmin(jnp.where(inside, w[None, :], jnp.inf), axis=1)
    mapped = jnp.any(inside, axis=1) & (h > 0)
    # (finite stand-ins where the plain rule applies: a NaN in the branch not taken would
    # give NaN derivatives in reverse mode)
    c = jnp.where(mapped, anchor[j], lo)
    ww = jnp.where(mapped, w[j], 1.0)
    s = jnp.where(mapped, side[j], 1.0)
    xa, xb = jnp.arcsinh(s * (lo - c) / ww), jnp.arcsinh(s * (hi - c) / ww)
    x = xa[:, None] + (xb - xa)[:, None] * xi[None, :]
    map_t = c[:, None] + (s * ww)[:, None] * jnp.sinh(x)
    map_w = jnp.abs((xb - xa)[:, None] * ww[:, None] * jnp.cosh(x)) * wi[None, :]
    m = mapped[:, None]
    return (jnp.where(m, map_t, plain_t).reshape(-1), jnp.where(m, map_w, plain_w).reshape(-1))


def num_points(robot, scenario: Scenario, path_rows: int | None = None) -> int:
    """The number of points of `summary_points` for ``robot`` on ``scenario`` (static: from
    the profile's knots, the path's rows and the rule's constants). ``path_rows``: the rows
    of the path table the geometry is solved on (default: the path's segments)."""
    nk = int(np.shape(scenario.profile.knots()[0])[0])
    path = scenario.path
    nj = int(path_rows if path_rows is not None else (
        path.num_segments if hasattr(path, "num_segments") else len(path.segments)))
    ne = 2 + 2 * (nk + nj)
    slots = LAYER_SLOTS if robot.smooth_sign_coordinates else 0
    breakpoints = 2 + nk + nj + SPLITS + slots * (len(LAYER_MESH) + 1)
    return ne + GAUSS_NODES * (breakpoints - 1)
