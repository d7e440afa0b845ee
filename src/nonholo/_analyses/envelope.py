r"""Slip-safe speed envelopes: the largest speed scale at which no wheel slips.

For a robot, a scenario and a floor, the time-scaled family of the scenario's profile
$v_c(t) = c\,v(ct)$ (``profile.speed_scale`` = c: the same path, the same speeds' shape,
1/c of the time) has the slip margin

$$ m(c) = 1 - \max_{\text{samples},\ w} \frac{|F_w|}{\mu N_w}, $$

or, by default, the nearer of that and the tip margin (the smallest normal load over its
static value: a wheel lifts at 0; `limit_margin`),

taken on the sampling policy of every run (`sampling`: grid, both sides of every
event, refined peaks). The envelope speed $c^*$ is the largest $c$ in [lower, upper] with
$m \ge 0$ on all of [lower, c]. Along the family nothing but the loads changes: the geometry
is solved once and every evaluation of $m$ is a `nonholo.run_scaled` on one
`SpeedFamily` (a matrix-vector product per sample).

The search (`speed_envelope`, written for one case; vmap it over grids):

1. a scan of $m$ on ``SCAN_POINTS`` speeds spaced geometrically over [lower, upper] finds the
   first sign change (so a slip window between two safe speeds wider than the scan's
   spacing is found; a narrower one can be missed);
2. inside that bracket, Newton steps on $m(c)$ with $m'$ by forward-mode autodiff, each
   safeguarded by the bracket (a step that leaves it, or a non-decreasing margin, is a
   bisection), until the bracket is narrower than ``rtol`` c. The maximum over samples and
   wheels has kinks where the binding sample or wheel changes; there Newton steps may
   overshoot and the bisection carries the bracket down.

Status (`ENVELOPE_STATUS`): found; no_slip_up_to_upper ($c^*$ = upper, flagged: the
model claims no root below it); slips_at_lower ($c^*$ NaN: no safe speed in the range);
not_converged (the bracket's safe end is returned); and the run's own failures, never
turned into a physics verdict: infeasible (the path is too tight for the robot at any
speed), solver_failed, non_finite ($c^*$ NaN). A run that fails at some speed of the scan
before any unsafe one is reported with its failure, not as slipping.

Derivatives: $c^*$ carries $dc^*/d\theta = -(\partial m/\partial\theta)/(\partial m/\partial c)$
at the root (implicit differentiation) for any parameter that the robot, scenario or geometry
depend on, through ordinary `jax.grad` / `jax.jvp`; the search itself is not differentiated.
Only a found root has a derivative: for every other status it is NaN (at $c^*$ = upper the
bound is the caller's, not the model's).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp

from .._evaluation import runs as evaluate
from .._evaluation.runs import Run, SpeedFamily, run_scaled, speed_family
from .._model.geometry import SolverSettings, solve_path_geometry
from .._model.loads import loads
from .._model.scenario import Scenario
from .._types import Array

#: Envelope status codes (CF flag_values 0..7). not_affine: the closed form's loads are not
#: affine along the family (`closed_form_envelope`; the search never gives it).
ENVELOPE_STATUS = ("found", "no_slip_up_to_upper", "slips_at_lower", "not_converged",
                   "infeasible", "solver_failed", "non_finite", "not_affine")  # fmt: skip
(FOUND, NO_SLIP, SLIPS_AT_LOWER, NOT_CONVERGED, INFEASIBLE, SOLVER_FAILED, NON_FINITE,
 NOT_AFFINE) = range(8)  # fmt: skip
#: The envelope status of each run status (`nonholo.STATUS`) other than ok.
_RUN_FAILURE = {
    evaluate.INFEASIBLE: INFEASIBLE,
    evaluate.SOLVER_FAILED: SOLVER_FAILED,
    evaluate.NON_FINITE: NON_FINITE,
}
#: Largest relative departure from affinity along the family that the closed form accepts.
AFFINE_RTOL = 1e-9
#: A smooth sign tanh(rate / w) counts as saturated (constant in the speed scale to 2e-13)
#: where |rate| >= SATURATED_WIDTHS w at scale 1, hence at every larger scale.
SATURATED_WIDTHS = 15.0
#: An internal status of the scan: a run failed before any unsafe speed.
_FAILED = -1
#: Speeds of the initial scan (geometric spacing over [lower, upper]).
SCAN_POINTS = 24
#: Most safeguarded Newton iterations inside the bracket.
MAX_ITERATIONS = 60


class Envelope(eqx.Module):
    """The envelope of one case (scalars; SI units).

    - `v_star`: the envelope speed scale $c^*$ (1); `status` (index into `ENVELOPE_STATUS`);
      `iterations`: Newton/bisection steps after the scan
    - `margin`: $m(c^*)$ (0 at a found root, to the bracket's width)
    - `run`: the run at $c^*$ (its summary names the binding wheel, the friction component,
      where and when: `Summary.peak_slip_*`); at the bracket's safe end for a found root
    - `binding_cause`: index into `CAUSES`: slip, or tip (a wheel's load reaches zero first)
    """

    v_star: Array
    status: Array
    iterations: Array
    margin: Array
    binding_cause: Array
    run: Run


@jax.custom_jvp
def derivative_only_where(x, keep):
    """``x`` whose derivative (forward and reverse) is NaN where ``keep`` is false: a value
    such as v* = upper, or a not-converged bracket's end, is no root of the model and has no
    derivative; a 0 there would be a claim the model does not make."""
    del keep
    return x


@derivative_only_where.defjvp
def _derivative_only_where_jvp(primals, tangents):
    x, keep = primals
    # A product with a constant factor (not a select between dx and dx * nan): its transpose
    # is the same product, so reverse mode keeps the kept derivatives finite too.
    return x, tangents[0] * jnp.where(keep, 1.0, jnp.nan)


def slip_margin(run: Run) -> Array:
    """1 - the largest peak slip ratio over the contacts of ``run`` (slips below 0)."""
    return 1.0 - jnp.max(run.summary.peak_slip_ratio)


def limit_margin(run: Run) -> Array:
    """The nearer of the two limits: min(slip margin, tip margin), where the tip margin is
    the smallest normal load over its static value (a wheel lifts at 0; with the centre of
    gravity at ground height it never moves from 1)."""
    return jnp.minimum(slip_margin(run), run.summary.tip_margin)


def sampled_margin(run: Run) -> Array:
    """`limit_margin` on the run's samples alone (grid and both sides of every event, no
    refinement between them, for the slip and the tip margins alike): the margin whose
    first zero `closed_form_envelope` gives in closed form."""
    valid = run.samples.valid[:, None]
    ratio = jnp.where(valid, run.loads.slip_ratio, -jnp.inf)
    load = jnp.where(valid, run.loads.normal_load / run.loads.normal_load_static, jnp.inf)
    return jnp.minimum(1.0 - jnp.max(ratio), jnp.min(load))


#: What binds at the envelope (`Envelope.binding_cause`).
CAUSES = ("slip", "tip")


#: Growth of the steps of the ladder below the closed form's root (`_search_from`): the first
#: step is the search's ``rtol``, each next one this many times as long.
LADDER_GROWTH = 8.0
#: An internal outcome: a root is bracketed (the Newton steps decide found / not converged).
_SEARCH = -2
#: Phases of `_search_from`'s loop.
_LADDER, _SCAN, _NEWTON, _DONE = range(4)


def _newton_step(x, m, slope, lo, hi):
    """The safeguarded Newton step from ``x`` (margin ``m``, slope ``slope``) inside the
    bracket [lo, hi] updated by the sign of ``m``: (lo, hi, next x)."""
    safe = m >= 0
    lo2 = jnp.where(safe, x, lo)
    hi2 = jnp.where(safe, hi, x)
    newton = x - m / slope
    ok = jnp.isfinite(newton) & (newton > lo2) & (newton < hi2) & (slope < 0)
    # keep Newton from creeping: within a hair of the bracket's ends, step across it
    width = hi2 - lo2
    newton = jnp.clip(newton, lo2 + 1e-3 * width, hi2 - 1e-3 * width)
    return lo2, hi2, jnp.where(ok, newton, 0.5 * (lo2 + hi2))


def _secant(lo, hi, m_lo, m_hi):
    """The secant point of a bracket (its midpoint where the secant is undefined)."""
    x0 = jnp.where(m_lo > m_hi, lo + m_lo * (hi - lo) / (m_lo - m_hi), 0.5 * (lo + hi))
    return jnp.clip(jnp.nan_to_num(x0, nan=0.5 * (lo + hi)), lo, hi)


def _search(margin, lower, upper, rtol, max_iterations=MAX_ITERATIONS, start=None):
    """The first zero of ``margin`` in [lower, upper] (gradients stopped: values only):
    ``(c_star, status, iterations)``.

    Without ``start``: a scan of ``margin`` on `SCAN_POINTS` speeds spaced geometrically over
    the range, all at once (the first unsafe or failed one ends it), then safeguarded Newton
    steps inside the bracket it finds. With ``start``: `_search_from`."""
    if start is not None:
        return _search_from(margin, lower, upper, rtol, max_iterations, start)
    cs = jnp.geomspace(lower, upper, SCAN_POINTS)
    ms = jax.vmap(margin)(cs)
    bad = ~(ms >= 0)  # unsafe, or a failed run (NaN): the first of either ends the scan
    first = jnp.argmax(bad)
    k_prev = jnp.maximum(first - 1, 0)
    pre = jnp.where(~jnp.any(bad), NO_SLIP, jnp.where(jnp.isnan(ms[first]), _FAILED,
                    jnp.where(first == 0, SLIPS_AT_LOWER, _SEARCH)))  # fmt: skip
    lo, hi, m_lo, m_hi = cs[k_prev], cs[first], ms[k_prev], ms[first]
    searching = pre == _SEARCH

    def cond(carry):
        lo, hi, x, m_x, it = carry
        return searching & (hi - lo > rtol * hi) & (it < max_iterations) & (m_x != 0)

    def body(carry):
        lo, hi, x, _, it = carry
        m_x, slope = jax.jvp(margin, (x,), (jnp.ones_like(x),))
        lo2, hi2, x2 = _newton_step(x, m_x, slope, lo, hi)
        return lo2, hi2, x2, jnp.where(jnp.isfinite(m_x), m_x, -1.0), it + 1

    x0 = _secant(lo, hi, m_lo, m_hi)
    lo, hi, x, m_x, it = jax.lax.while_loop(cond, body, (lo, hi, x0, jnp.ones_like(lo), 0))
    converged = (hi - lo <= rtol * hi) | (m_x == 0)
    status = jnp.where(searching, jnp.where(converged, FOUND, NOT_CONVERGED), pre)
    c_star = jnp.where(status == NO_SLIP, upper, lo)  # the bracket's safe end
    c_star = jnp.where(status == _FAILED, hi, c_star)  # where the failure is
    return c_star, status, it


def _search_from(margin, lower, upper, rtol, max_iterations, start):
    """`_search` from ``start = (v, status)``, the closed form's envelope on the samples
    (`closed_form_envelope`), in one loop of one margin evaluation (value and slope) per step.

    Where the closed form found a root, or none up to ``upper``: the refined margin, which
    only adds peaks between the samples, crosses zero at or just below it. A ladder walks down
    from there, the first step ``rtol`` of the speed and each next one `LADDER_GROWTH` times
    as long, to the first safe speed (or ``lower``); that speed and the last unsafe one
    bracket the root, which Newton steps close as in `_search`. A few evaluations where the
    scan takes `SCAN_POINTS`. Where the closed form does not apply (not affine, a failed run,
    slipping at ``lower``) the loop walks the scan's speeds upwards, one at a time, with the
    scan's outcome. Under `jax.vmap` every point takes as many steps as the slowest of its
    batch, so a step is one evaluation whatever the phase."""
    cs = jnp.geomspace(lower, upper, SCAN_POINTS)
    last = SCAN_POINTS - 1
    max_iterations = jnp.asarray(max_iterations).astype(jnp.int32)
    v_cf, status_cf = start
    top = jnp.where(status_cf == FOUND, v_cf, upper)
    down = ((status_cf == FOUND) | (status_cf == NO_SLIP)) & jnp.isfinite(top)
    top = jnp.where(down, top, upper)
    nan = jnp.full_like(top, jnp.nan)

    def ladder(k):  # the k-th speed below the top, k >= 1
        steps = jnp.asarray(k).astype(top.dtype) - 1.0
        return jnp.maximum(top * (1.0 - rtol * LADDER_GROWTH**steps), lower)

    def body(carry):
        phase, k, x, lo, hi, m_lo, m_hi, m_x, it, outcome = carry
        m, slope = jax.jvp(margin, (x,), (jnp.ones_like(x),))
        safe, failed = m >= 0, jnp.isnan(m)
        # -- the ladder down: x is its k-th speed -------------------------------------------
        l_found = safe & (k == 0)  # the top itself is safe: the root (or no slip) is there
        l_next = ~safe & ~failed & (x > lower)
        l_phase = jnp.where(failed | l_found | (~safe & (x <= lower)), _DONE,
                            jnp.where(l_next, _LADDER, _NEWTON))  # fmt: skip
        l_outcome = jnp.where(failed, _FAILED, jnp.where(
            l_found & (status_cf == NO_SLIP), NO_SLIP, jnp.where(safe, _SEARCH, SLIPS_AT_LOWER)))
        l_lo, l_m_lo = jnp.where(safe, x, lo), jnp.where(safe, m, m_lo)
        l_hi = jnp.where(safe & (k > 0), hi, x)  # the last unsafe speed above it
        l_m_hi = jnp.where(safe & (k > 0), m_hi, m)
        l_x = jnp.where(l_next, ladder(k + 1), _secant(l_lo, l_hi, l_m_lo, l_m_hi))
        # -- the scan up: x is its k-th speed ------------------------------------------------
        s_next = safe & (k < last)
        s_phase = jnp.where(s_next, _SCAN, jnp.where(safe | failed | (k == 0), _DONE, _NEWTON))
        s_outcome = jnp.where(safe, NO_SLIP, jnp.where(failed, _FAILED,
                              jnp.where(k == 0, SLIPS_AT_LOWER, _SEARCH)))  # fmt: skip
        s_lo, s_m_lo = jnp.where(safe | (k == 0), x, lo), jnp.where(safe | (k == 0), m, m_lo)
        s_hi, s_m_hi = jnp.where(safe, hi, x), jnp.where(safe, m_hi, m)
        s_x = jnp.where(s_next, cs[jnp.minimum(k + 1, last)],
                        _secant(s_lo, s_hi, s_m_lo, s_m_hi))  # fmt: skip
        # -- Newton inside the bracket --------------------------------------------------------
        n_lo, n_hi, n_x = _newton_step(x, m, slope, lo, hi)
        n_m = jnp.where(jnp.isfinite(m), m, -1.0)
        n_done = (n_hi - n_lo <= rtol * n_hi) | (n_m == 0) | (it + 1 >= max_iterations)
        # -- the phase's own update -----------------------------------------------------------
        pick = lambda a, b, c: jnp.where(phase == _LADDER, a, jnp.where(phase == _SCAN, b, c))
        lo2, hi2 = pick(l_lo, s_lo, n_lo), pick(l_hi, s_hi, n_hi)
        bracketed = pick(l_phase, s_phase, _NEWTON) == _NEWTON
        # a bracket already within rtol needs no Newton step
        tight = bracketed & (phase != _NEWTON) & (hi2 - lo2 <= rtol * hi2)
        phase2 = pick(l_phase, s_phase, jnp.where(n_done, _DONE, _NEWTON))
        phase2 = jnp.where(tight, _DONE, phase2)
        i32 = lambda a: jnp.asarray(a).astype(jnp.int32)
        return (
            i32(phase2),
            i32(jnp.where(phase == _NEWTON, k, k + 1)),
            pick(l_x, s_x, n_x),
            lo2,
            hi2,
            pick(l_m_lo, s_m_lo, jnp.where(m >= 0, m, m_lo)),
            pick(l_m_hi, s_m_hi, jnp.where(m >= 0, m_hi, m)),
            pick(m_x, m_x, n_m),
            i32(jnp.where(phase == _NEWTON, it + 1, it)),
            i32(pick(l_outcome, s_outcome, _SEARCH)),
        )

    int32 = lambda a: jnp.asarray(a, dtype=jnp.int32)
    phase0 = int32(jnp.where(down, _LADDER, _SCAN))
    x0 = jnp.where(down, top, cs[0])
    carry = (phase0, int32(0), x0, nan, nan, nan, nan, jnp.ones_like(top), int32(0),
             int32(_SEARCH))  # fmt: skip
    _, _, _, lo, hi, _, _, m_x, it, outcome = jax.lax.while_loop(
        lambda c: c[0] != _DONE, body, carry
    )
    searching = outcome == _SEARCH
    converged = (hi - lo <= rtol * hi) | (m_x == 0)
    status = jnp.where(searching, jnp.where(converged, FOUND, NOT_CONVERGED), outcome)
    c_star = jnp.where(status == NO_SLIP, upper, lo)  # the bracket's safe end
    c_star = jnp.where(status == _FAILED, hi, c_star)  # where the failure is
    return c_star, status, it


def speed_envelope(robot, scenario: Scenario, settings: SolverSettings, t, lower=0.05,
                   upper=5.0, rtol=1e-8, *, margin_of=limit_margin,
                   max_iterations: int = MAX_ITERATIONS) -> Envelope:  # fmt: skip
    """The envelope speed scale of ``robot`` on ``scenario`` (its profile at scale 1 sampled
    on the grid ``t`` over its duration; the variant at scale c on ``t / c``). Solves the
    geometry once. Pure, jittable, vmappable, differentiable in any parameter of ``robot``
    and ``scenario`` (implicit differentiation at the root).

    ``margin_of(run)``: the margin whose first zero is sought (default: `limit_margin`, the
    nearer of slip and tip; `slip_margin` for slip alone). ``max_iterations``: the most
    Newton / bisection steps after the scan (then status not_converged)."""
    sigma_end = scenario.profile.distance(scenario.profile.duration) * (1.0 + 1e-12)
    geometry = solve_path_geometry(robot, scenario.path, sigma_end, settings)
    family = speed_family(robot, scenario, geometry, t)
    return envelope_on_family(robot, scenario, geometry, family, lower, upper, rtol,
                              margin_of=margin_of, max_iterations=max_iterations)  # fmt: skip


def envelope_on_family(robot, scenario, geometry, family: SpeedFamily, lower, upper, rtol,
                       *, margin_of=limit_margin, max_iterations: int = MAX_ITERATIONS,
                       start=None, differentiable: bool = True) -> Envelope:  # fmt: skip
    """`speed_envelope` on an already solved geometry and its `SpeedFamily`; ``robot`` may
    differ from the family's in dynamic parameters and friction.

    ``start``: ``(v_star, status)`` of `closed_form_envelope` for this robot and family (of
    the default margin, `limit_margin`, whose sampled form the closed form solves): the
    search then brackets the root by a short ladder below the closed form's instead of the
    scan (`_search_from`); where the closed form does not apply, the scan's speeds are walked
    one at a time. `closed_form_start` gives it.

    ``differentiable=False``: v_star without its implicit derivative (no slope at the root is
    formed: a smaller program for callers that differentiate otherwise, `nonholo envelope`)."""
    lower = jnp.asarray(lower, float)
    upper = jnp.asarray(upper, float)
    frozen = jax.lax.stop_gradient((robot, scenario, geometry, family))

    def margin_frozen(c):
        r, sc, g, f = frozen
        return margin_of(run_scaled(r, sc, g, f, c))

    c_star, status, iterations = _search(margin_frozen, lower, upper, rtol, max_iterations,
                                         start)
    c_star = jax.lax.stop_gradient(c_star)
    run = run_scaled(robot, scenario, geometry, family, c_star)
    m = margin_of(run)
    if differentiable:  # implicit differentiation: zero in value, -dm/dtheta / (dm/dc)
        slope = jax.jvp(margin_frozen, (c_star,), (jnp.ones_like(c_star),))[1]
        slope = jax.lax.stop_gradient(jnp.where(slope < 0, slope, -jnp.inf))
    # A failed run is reported as its failure (at the scan's failing speed, or at c*).
    failure = jnp.full((), FOUND)
    for code, env_code in _RUN_FAILURE.items():
        failure = jnp.where(run.summary.status == code, env_code, failure)
    status = jnp.where(run.summary.status != evaluate.OK, failure, status)
    status = jnp.where(status == _FAILED, NON_FINITE, status)  # a NaN margin of an ok run
    root = status == FOUND
    v = c_star
    if differentiable:
        v = c_star - jnp.where(root, (m - jax.lax.stop_gradient(m)) / slope, 0.0)
    no_value = (status == SLIPS_AT_LOWER) | (status == INFEASIBLE) | (status == SOLVER_FAILED)
    v = jnp.where(no_value | (status == NON_FINITE), jnp.nan, v)
    v = derivative_only_where(v, root)
    cause = (run.summary.tip_margin < slip_margin(run)).astype(jnp.int8)
    return Envelope(v_star=v, status=status, iterations=iterations, margin=m,
                    binding_cause=cause, run=run)  # fmt: skip


def sensitivity_metric(robot, scenario: Scenario, t, settings: SolverSettings,
                       geometry=None) -> Array:  # fmt: skip
    """The envelope speed scale $c^*$ of one run, as the metric ``v_star`` of
    `nonholo.sensitivities`: `speed_envelope` with its defaults (speeds 0.05 .. 5, rtol 1e-8,
    the nearer of slip and tip), on ``geometry`` if given (solved for ``robot`` and
    ``scenario``; then forward-mode autodiff works too), else solving it."""
    if geometry is None:
        return speed_envelope(robot, scenario, settings, t).v_star
    family = speed_family(robot, scenario, geometry, t)
    return envelope_on_family(robot, scenario, geometry, family, 0.05, 5.0, 1e-8).v_star


def closed_form_start(robot, family: SpeedFamily, lower, upper):
    """The ``start`` of `envelope_on_family` (``(v_star, status)`` of `closed_form_envelope`
    on ``family`` for ``robot``, its own mu), or None where the robot's cones are not affine
    in its parameters (`AbstractRobot.friction_cones_problem`): then the search scans."""
    if robot.friction_cones_problem() is not None:
        return None
    cf = closed_form_envelope(affine_loads(robot, family), robot.mu, lower, upper)
    return jax.lax.stop_gradient((cf.v_star, cf.status))


# -- the closed form along the time-scaled family --------------------------------------------


class AffineLoads(eqx.Module):
    r"""Each sample's friction cones and normal loads along the time-scaled family as affine
    functions of $x = c^2$: with $\dot q_c = c\,\dot q$ and $\ddot q_c = c^2 \ddot q$ at a fixed
    distance, and the passive forces constant once their smooth signs saturate,

        F_c(x) = F0 + x F1,   N_c(x) = N0 + x N1,   N_w(x) = T0 + x T1

    per sample (leading axis n, the family's samples only): the force F (last axis:
    circumferential, transverse) and load N of each of the robot's friction cones
    (`AbstractRobot.friction_cones`, axis nc: one per wheel contact under the default axle
    split), and every wheel's normal load T (axis nw) for the tip condition. `valid`: the
    samples that count. `residual`: the largest relative departure from affinity at
    $x = 9$ (c = 3) over the samples outside the switching layers of the smooth signs,
    cones and wheels; rounding-sized when the model is affine along the family.
    `closed_form_envelope` refuses (status not_affine) above `AFFINE_RTOL`. Inside a layer
    (a rate within `SATURATED_WIDTHS` sign widths of zero) the passive forces are not
    constant in the scale: the `layer_points` whose departure exceeds `AFFINE_RTOL` are not
    `valid` (the closed form leaves them to the search that starts from it)."""

    F0: Array
    F1: Array
    N0: Array
    N1: Array
    T0: Array
    T1: Array
    valid: Array
    residual: Array
    layer_points: Array


def affine_loads(robot, family: SpeedFamily) -> AffineLoads:
    """The `AffineLoads` of ``robot`` along ``family`` from its cones at c = 1 and c = 2
    (checked at c = 3). ``robot`` may differ from the family's in its dynamic parameters.
    Raises ValueError where the robot's cones are not affine for its parameters
    (`AbstractRobot.friction_cones_problem`)."""
    problem = robot.friction_cones_problem()
    if problem is not None:
        raise ValueError(f"affine_loads: {problem}")
    ns = family.samples.t.shape[0]
    head = lambda tree: jax.tree.map(
        lambda x: x[:ns] if eqx.is_array(x) and x.ndim >= 1 and x.shape[0] > ns else x, tree
    )
    inverse = head(family.inverse)

    def at(c):
        m = head(family.scaled_motion(c))
        L = loads(robot, m, inverse)
        return jax.vmap(robot.friction_cones)(m.q, m.qd, m.qdd, L.lam)

    g1, g4, g9 = at(1.0), at(2.0), at(3.0)
    per_x = [(b - a) / 3.0 for a, b in zip(g1, g4, strict=True)]
    const = [a - p for a, p in zip(g1, per_x, strict=True)]
    (F0, N0, T0), (F1, N1, T1) = const, per_x
    scale = jnp.max(jnp.stack([jnp.max(jnp.abs(g)) for g in g9]))
    off = [jnp.abs(c + 9.0 * p - g) for c, p, g in zip(const, per_x, g9, strict=True)]
    off = jnp.maximum(jnp.maximum(jnp.max(off[0], axis=(1, 2)), jnp.max(off[1], axis=1)),
                      jnp.max(off[2], axis=1)) / scale  # fmt: skip
    # A point inside a switching layer of a smooth sign (a rate within SATURATED_WIDTHS
    # widths of zero) has passive forces that move with the scale: where that shows, the
    # point is left to the search (`envelope_on_family` refines from the closed form).
    idx = [robot.coordinate_names.index(c) for c in robot.smooth_sign_coordinates]
    qd = head(family.motion).qd
    in_layer = jnp.any(jnp.abs(qd[:, idx]) < SATURATED_WIDTHS * robot.sign_width, axis=1)
    valid = family.samples.valid
    layer_left = valid & in_layer & (off > AFFINE_RTOL)
    residual = jnp.max(jnp.where(valid & ~in_layer, off, 0.0))
    return AffineLoads(F0=F0, F1=F1, N0=N0, N1=N1, T0=T0, T1=T1, valid=valid & ~layer_left,
                       residual=residual, layer_points=jnp.sum(layer_left))  # fmt: skip


class ClosedForm(eqx.Module):
    """`closed_form_envelope`'s result (scalars): `v_star`, `status` (found,
    no_slip_up_to_upper, slips_at_lower or not_affine), `binding_cause` (index into
    `CAUSES`), and the binding `sample` (index into the family's samples) and `wheel` (the
    binding cone's index, `AbstractRobot.friction_cones`: the contact under the default
    axle split; for a tip, the wheel that lifts)."""

    v_star: Array
    status: Array
    binding_cause: Array
    sample: Array
    wheel: Array


def closed_form_envelope(affine: AffineLoads, mu, lower=0.05, upper=5.0) -> ClosedForm:
    r"""The envelope speed scale on the family's samples in closed form: the first $x = c^2$
    above ``lower``^2 at which a sample's friction leaves its cone, $q(x) = |F0 + x F1|^2 -
    \mu^2 (N0 + x N1)^2$ crossing zero upwards (a quadratic in x), or a wheel's load reaches
    zero ($T0 + x T1 = 0$, tip), minimised over the `valid` samples, cones and wheels. Equal
    to `speed_envelope` with ``margin_of=sampled_margin`` (no refinement between samples) to
    the search's tolerance, unless a point inside a smooth sign's switching layer that it
    leaves out (`AffineLoads.layer_points`) binds first: it is an upper bound then, and the
    search started from it (`closed_form_start`) gives the root. Where ``affine`` is not
    affine to `AFFINE_RTOL`, status not_affine and v* NaN: the closed form does not apply.
    ``mu`` only moves the limit: vmap this over friction coefficients on one `AffineLoads`.
    Differentiable in ``mu`` and through ``affine`` in every parameter."""
    mu = jnp.asarray(mu, float)
    x_lo = jnp.asarray(lower, float) ** 2
    x_hi = jnp.asarray(upper, float) ** 2
    F0, F1, N0, N1 = affine.F0, affine.F1, affine.N0, affine.N1
    m2 = mu**2
    A = jnp.sum(F1 * F1, -1) - m2 * N1**2
    B = jnp.sum(F0 * F1, -1) - m2 * N0 * N1
    C = jnp.sum(F0 * F0, -1) - m2 * N0**2
    disc = B**2 - A * C
    real = disc >= 0
    root = jnp.sqrt(jnp.where(real, disc, 0.0))
    qq = -(B + jnp.where(B >= 0, root, -root))  # the roots are qq / A and C / qq
    safe_div = lambda a, b: jnp.where(b != 0, a / jnp.where(b != 0, b, 1.0), jnp.inf)
    inf = jnp.full_like(A, jnp.inf)

    def upward(r):  # a crossing into slip above the range's lower end
        return real & jnp.isfinite(r) & (r > x_lo) & (A * r + B > 0)

    r1, r2 = safe_div(qq, A), safe_div(C, qq)
    x_slip = jnp.minimum(jnp.where(upward(r1), r1, inf), jnp.where(upward(r2), r2, inf))
    valid = affine.valid[:, None]
    x_slip = jnp.where(valid, x_slip, jnp.inf)
    r_tip = safe_div(-affine.T0, affine.T1)
    x_tip = jnp.where(valid & (affine.T1 < 0) & (r_tip > x_lo), r_tip, jnp.inf)
    unsafe_lo = (jnp.any(valid & (A * x_lo**2 + 2 * B * x_lo + C > 0))
                 | jnp.any(valid & (affine.T0 + affine.T1 * x_lo <= 0)))  # fmt: skip
    slip_flat = jnp.argmin(jax.lax.stop_gradient(x_slip))
    tip_flat = jnp.argmin(jax.lax.stop_gradient(x_tip))
    x_s, x_t = x_slip.reshape(-1)[slip_flat], x_tip.reshape(-1)[tip_flat]
    tip = x_t < x_s
    s_slip, w_slip = jnp.unravel_index(slip_flat, x_slip.shape)
    s_tip, w_tip = jnp.unravel_index(tip_flat, x_tip.shape)
    sample, wheel = jnp.where(tip, s_tip, s_slip), jnp.where(tip, w_tip, w_slip)
    x_star = jnp.where(tip, x_t, x_s)
    cause = tip.astype(jnp.int8)
    status = jnp.where(unsafe_lo, SLIPS_AT_LOWER, jnp.where(x_star >= x_hi, NO_SLIP, FOUND))
    status = jnp.where(affine.residual <= AFFINE_RTOL, status, NOT_AFFINE)
    v = jnp.sqrt(jnp.where(status == FOUND, x_star, 1.0))
    v = jnp.where(status == FOUND, v, jnp.where(status == NO_SLIP, upper, jnp.nan))
    v = derivative_only_where(v, status == FOUND)
    return ClosedForm(v_star=v, status=status, binding_cause=cause, sample=sample, wheel=wheel)
