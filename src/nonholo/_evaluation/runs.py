r"""A whole run, sampled by the one policy of `sampling`, and its summary.

    run(robot, scenario, t, settings)                   solve the geometry, then run_on_geometry
    run_on_geometry(robot, scenario, geometry, t)       no solve: a profile (or a dynamics
                                                        variant) on an already solved geometry

The kinematics is driftless, so a geometry (path + kinematic parameters) solved once serves
every speed profile, mass, gear ratio and friction coefficient: `run_on_geometry` is the
factored evaluation that sweeps and envelopes vmap over. Its results equal `run`'s.

Per run (`Summary`): the peak slip ratio of each contact with where and when it peaks and
which friction component dominates there, the peak moment of each actuator at the joint and
at the motor, RMS motor moments, the drive moment, energy and peak power of the actuators,
the travel time, the fraction of moving samples whose steering/rolling resistance sits in
the smooth sign's regularised band, and a status (`STATUS`).
"""

from __future__ import annotations

import dataclasses

import diffrax as dfx
import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np

from .._model.dynamics import lagrangian_terms
from .._model.geometry import Geometry, SolverSettings, solve_path_geometry
from .._model.loads import (
    Loads,
    loads_at,
    loads_from_solution,
    loads_series_specs,
    reaction_inverse,
    slip_ratio,
)
from .._model.motion import Motion, check_times, kinematics_at, motion_at, motion_series_specs
from .._model.scenario import Scenario
from .._types import Array, Bool, Float, Int
from .sampling import (
    RANK_LEFT,
    RANK_RIGHT,
    Points,
    Samples,
    event_samples,
    integrate,
    quadrature_nodes,
    refine_max,
    summary_points,
)

#: Status codes of a run (CF flag_values 0..3 in datasets).
STATUS = ("ok", "infeasible", "solver_failed", "non_finite")
OK, INFEASIBLE, SOLVER_FAILED, NON_FINITE = range(4)
#: Friction components, as `Summary.peak_slip_component` numbers them.
COMPONENTS = ("circumferential", "transverse")


class Summary(eqx.Module):
    """Per-run figures (SI units). Peaks are the largest absolute values over the run
    (grid, events and refinement, `sampling`); arrays follow the robot's
    declarations: ``nw`` contacts, ``nu`` actuators.

    - `peak_slip_ratio` (nw,): largest |friction| / (mu N) of each contact (slips at 1);
      `peak_slip_time` (s), `peak_slip_s_E` (m) where it peaks; `peak_slip_component`: the
      larger friction component there (index into `COMPONENTS`)
    - `peak_torque` (nu,) |moment| at the joint (N m), `peak_torque_time` (s);
      `peak_motor_torque` (nu,) the same over the gear ratio; `rms_motor_torque` (nu,)
    - `peak_drive_torque`, `peak_drive_motor_torque`, `rms_drive_motor_torque` (N m)
    - `energy` (J): integral of the actuators' power; `peak_power` (W): largest |power|
    - `travel_time` (s): time of the profile's last knot
    - `min_load_ratio` (nw,): smallest normal load of each contact over the run divided by
      its static value (`robot.normal_loads()`), refined inside smooth pieces as the peaks
      are, `min_load_time` (s) when; `tip_margin`: the smallest of them. 1 without load
      transfer (``h_z = 0``); a wheel lifts at 0 and the robot tips
    - `lifted` (nw,): the contact's load reached zero somewhere (min_load_ratio <= 0): the
      model's assumptions fail there as they do for a slipping wheel; its slip ratio is
      then +inf
    - `regularised_fraction`: share of the moving time (v_A > 0) during which a resisted rate
      lies within a few smooth-sign widths of zero (moments there depend on the width)
    - `status` (index into `STATUS`), `ok`, `num_steps` (ODE steps of the geometry);
      `stop_s_E` (m): where E was when an infeasible run's kinematics turned singular (NaN
      otherwise)
    - `num_layers`: the switching layers of a smoothed sign that the summary rule resolved
      (`sampling.summary_points`), `layers_missed`: those it had no slot for (their RMS and
      energy terms are then taken as smooth: accurate to ~1e-5 instead of ~1e-9)
    """

    peak_slip_ratio: Float[Array, " nw"]
    peak_slip_time: Float[Array, " nw"]
    peak_slip_s_E: Float[Array, " nw"]
    peak_slip_component: Int[Array, " nw"]
    peak_torque: Float[Array, " nu"]
    peak_torque_time: Float[Array, " nu"]
    peak_motor_torque: Float[Array, " nu"]
    rms_motor_torque: Float[Array, " nu"]
    peak_drive_torque: Array
    peak_drive_motor_torque: Array
    rms_drive_motor_torque: Array
    energy: Array
    peak_power: Array
    travel_time: Array
    min_load_ratio: Float[Array, " nw"]
    min_load_time: Float[Array, " nw"]
    lifted: Bool[Array, " nw"]
    tip_margin: Array
    regularised_fraction: Array
    status: Int[Array, ""]
    ok: Bool[Array, ""]
    num_steps: Array
    stop_s_E: Array
    num_layers: Array
    layers_missed: Array
    robot_type: type = eqx.field(static=True)

    @property
    def binding_contact(self) -> Array:
        """Index of the contact with the largest peak slip ratio."""
        return jnp.argmax(self.peak_slip_ratio)

    @property
    def slip_margin(self) -> Array:
        """1 - the largest peak slip ratio over the contacts (slips below 0)."""
        return 1.0 - jnp.max(self.peak_slip_ratio)


class Run(eqx.Module):
    """A run: its samples (the user's grid first, then both sides of every event), the
    motion and loads at them, and the summary. `grid()` is the user's grid alone."""

    samples: Samples
    motion: Motion
    loads: Loads
    summary: Summary

    def grid(self) -> tuple[Motion, Loads]:
        n = self.samples.num_grid
        cut = lambda tree: jax.tree.map(
            lambda x: x[:n] if eqx.is_array(x) and x.ndim >= 1 and x.shape[0] == n + (
                self.samples.t.shape[0] - n) else x, tree)  # fmt: skip
        return cut(self.motion), cut(self.loads)

    def in_time_order(self) -> tuple[Motion, Loads]:
        """Grid and events merged in time order (each event twice: left, then right limit);
        unused event slots dropped only on the host (`valid`)."""
        order = self.samples.order()
        m = self.samples.t.shape[0]
        pick = lambda tree: jax.tree.map(
            lambda x: x[order] if eqx.is_array(x) and x.ndim >= 1 and x.shape[0] == m else x,
            tree,
        )
        return pick(self.motion), pick(self.loads)


def _point(robot, scenario, geometry: Geometry, tt):
    """One sample at time ``tt`` inside a smooth piece: the quantities whose peaks are
    refined (slip ratio of each contact, |u| of each actuator, |drive moment|, |power|), the
    friction components (nw, 2) and s_E. The state carries the exact sigma dependence as in
    `nonholo.motion_at`."""
    path = scenario.path
    v, a, sigma = scenario.profile.evaluate(tt)
    sig0 = jax.lax.stop_gradient(sigma)
    sig = jnp.clip(sig0, 0.0, jnp.minimum(geometry.sigma_end, geometry.sigma_stop))
    i = geometry.piece(sig)
    y0 = geometry.state(sig)
    pieces = path.pieces()
    y = y0 + robot.geometry_rhs(y0, pieces.heading(y0[0], i)) * (sigma - sig0)
    z, zd, zdd = kinematics_at(robot, scenario, y, v, a, i, pieces)
    q, qd, qdd = z[1:], zd[1:], zdd[1:]
    u, _, friction, normal, _ = loads_at(robot, q, qd, qdd)
    ratio = slip_ratio(friction, robot.mu * normal)
    power = jnp.sum(u * (robot.actuation().T @ qd))
    drive = robot.drive_torque(u)
    g = jnp.concatenate([ratio, jnp.abs(u), jnp.abs(drive)[None], jnp.abs(power)[None],
                         -normal / robot.normal_loads()])  # fmt: skip
    return g, friction, z[0]


def _metrics(robot, L: Loads) -> Array:
    """The refined metrics at each sample, in `_point`'s order: each contact's slip ratio,
    each actuator's |moment|, |drive moment|, |power|, and each contact's normal load over
    its static value, negated (its smallest value is the largest of these)."""
    return jnp.concatenate([L.slip_ratio, jnp.abs(L.u), jnp.abs(L.drive)[:, None],
                            jnp.abs(L.power)[:, None],
                            -L.normal_load / robot.normal_loads()], axis=1)  # fmt: skip


def _solve_at(robot, motion: Motion):
    """The reaction systems' solutions (u, lambda) and verdicts at every sample of ``motion``."""
    one = lambda q, qd, qdd: loads_at(robot, q, qd, qdd)
    u, lam, _, _, results = jax.vmap(one)(motion.q, motion.qd, motion.qdd)
    return jnp.concatenate([u, lam], axis=1), results


def _series(robot, scenario: Scenario, geometry: Geometry, t: Float[Array, " n"],
            points: Points):  # fmt: skip
    """The run's series: samples on the grid ``t`` plus both sides of every event, the motion
    and the loads there, with the energy since ``t[0]`` by Gauss-Lobatto quadrature on every
    interval between consecutive samples (`sampling.quadrature_nodes`); and the motion and the
    reaction systems' solutions at the summary rule's ``points`` (`sampling.summary_points`),
    evaluated in the same batch (one motion and one solve in the program)."""
    samples = event_samples(scenario, geometry, t)
    nodes, node_w, end_w, order = quadrature_nodes(samples)
    nq, ns = nodes.shape[0], samples.t.shape[0]
    p = points.samples
    motion_all = motion_at(
        robot, scenario, geometry, jnp.concatenate([samples.t, nodes, p.t]),
        jnp.concatenate([samples.left, jnp.zeros(nq, bool), p.left]),
        jnp.concatenate([samples.piece, -jnp.ones(nq, int), p.piece]),
    )  # fmt: skip
    x_all, results_all = _solve_at(robot, motion_all)
    n_all = motion_all.t.shape[0]
    split = lambda tree, sl: jax.tree.map(
        lambda a: a[sl] if eqx.is_array(a) and a.ndim >= 1 and a.shape[0] == n_all else a, tree
    )
    at_points = split((motion_all, (x_all, results_all)), slice(ns + nq, None))
    motion = split(motion_all, slice(0, ns))
    x, results = split((x_all, results_all), slice(0, ns + nq))
    qd = motion_all.qd[: ns + nq]
    B = robot.actuation()
    nu = B.shape[1]
    power = jnp.sum(x[:, :nu] * (qd @ B), axis=-1)
    per_interval = integrate(power[:ns], power[ns:], node_w, end_w, order)
    cum = jnp.concatenate([jnp.zeros(1), jnp.cumsum(per_interval)])
    position = jnp.zeros_like(order).at[order].set(jnp.arange(order.shape[0]))
    head, tail = (lambda tree: jax.tree.map(lambda r: r[:ns], tree),
                  lambda tree: jax.tree.map(lambda r: r[ns:], tree))  # fmt: skip
    nodes_ok = jnp.all(tail(results) == lx.RESULTS.successful) & jnp.all(jnp.isfinite(x[ns:]))
    L = loads_from_solution(robot, motion, x[:ns], head(results), also_ok=nodes_ok,
                            energy=cum[position])  # fmt: skip
    return (samples, motion, L), at_points


def _points_run(robot, scenario, geometry, t0, t1):
    """The summary rule's points (`sampling.summary_points`), the motion there and the
    reaction systems' solutions."""
    points = summary_points(robot, scenario, geometry, t0, t1)
    s = points.samples
    motion = motion_at(robot, scenario, geometry, s.t, s.left, s.piece)
    return points, motion, _solve_at(robot, motion)


def summarise_on_geometry(robot, scenario: Scenario, geometry: Geometry, t0, t1, *,
                          polish: bool = True) -> Summary:  # fmt: skip
    """The `Summary` of the run over ``[t0, t1]`` on a solved `Geometry`, by the summary rule
    alone (`sampling.summary_points`): what `run_on_geometry` returns as its summary,
    without the series on a grid."""
    geometry = geometry.with_polynomials()
    points, motion, at = _points_run(robot, scenario, geometry, t0, t1)
    return _summarise(robot, scenario, geometry, t0, t1, points, motion, at, polish).summary


def run_on_geometry(robot, scenario: Scenario, geometry: Geometry, t: Float[Array, " n"], *,
                    polish: bool = True) -> Run:  # fmt: skip
    """Evaluate ``robot`` on ``scenario``'s profile over a `Geometry` already solved for its
    path (and the robot's kinematic parameters): the series on the grid ``t`` plus both
    sides of every event, and the summary over ``[t[0], t[-1]]`` by the summary rule
    (`sampling.summary_points`), which does not depend on the grid's step.
    Pure; vmap it over profiles and dynamic parameters that share a geometry.

    ``polish=False``: the refined peaks without the polish that their derivatives need
    (`sampling.refine_max`): the same values to about 1e-10 (the instants within 1e-7
    of their brackets, any instant of a plateau) from a smaller program (what sweeps
    compute); differentiating such a run raises."""
    geometry = geometry.with_polynomials()
    points = summary_points(robot, scenario, geometry, t[0], t[-1])
    (samples, motion, L), (p_motion, at) = _series(robot, scenario, geometry, t, points)
    summary = _summarise(robot, scenario, geometry, t[0], t[-1], points, p_motion, at,
                         polish).summary  # fmt: skip
    return Run(samples=samples, motion=motion, loads=L, summary=summary)


class SpeedFamily(eqx.Module):
    r"""What the runs of one geometry and one base profile share along the time-scaled family
    $v_c(t) = c\,v(ct)$ (``profile.speed_scale`` = c): the summary rule's points in distance
    (`sampling.summary_points` at scale 1), the motion there at scale 1 and the inverse of
    every point's reaction matrix (`nonholo.reaction_inverse`).

    Because the kinematics is driftless, the variant at scale c sits at the same distances at
    the times $t/c$, with $\dot q_c = c\,\dot q$ and $\ddot q_c = c^2 \ddot q$; the reaction
    matrix depends on q alone. So a variant costs no geometry lookup and no linear solve:
    one matrix-vector product per point (`run_scaled`), for any c and any dynamic parameters
    (masses, inertias, resistances, gear ratios, friction), with results equal to
    `run_on_geometry`'s summary on the scaled profile to the rule's accuracy (the points
    are placed for scale 1: the layers of a smoothed sign narrow as 1/c^2 in time while the
    points move as 1/c, which the graded cuts absorb over scales of about 1/4 to 4)."""

    t: Float[Array, " 2"]  # the span [t0, t1] at scale 1
    points: Points
    motion: Motion
    inverse: tuple

    @property
    def samples(self) -> Samples:
        return self.points.samples

    def scaled_motion(self, scale) -> Motion:
        """The motion at the points of the variant at speed scale ``scale``."""
        m, inv = self.motion, 1.0 / scale
        return eqx.tree_at(
            lambda x: (x.t, x.v_A, x.a_A, x.s_E_d, x.qd, x.qdd, x.omega),
            m, (m.t * inv, m.v_A * scale, m.a_A * scale**2, m.s_E_d * scale, m.qd * scale,
                m.qdd * scale**2, m.omega * scale),
        )  # fmt: skip


def speed_family(robot, scenario: Scenario, geometry: Geometry,
                 t: Float[Array, " n"]) -> SpeedFamily:  # fmt: skip
    """The `SpeedFamily` of ``scenario``'s profile (scale 1) over ``[t[0], t[-1]]`` (only the
    span of ``t`` matters), on a solved `Geometry`. Only the robot's kinematic parameters
    matter here."""
    t0, t1 = t[0], t[-1]
    geometry = geometry.with_polynomials()
    points = summary_points(robot, scenario, geometry, t0, t1)
    s = points.samples
    motion = motion_at(robot, scenario, geometry, s.t, s.left, s.piece)
    return SpeedFamily(t=jnp.stack([t0, t1]), points=points, motion=motion,
                       inverse=reaction_inverse(robot, motion.q))  # fmt: skip


def run_scaled(robot, scenario: Scenario, geometry: Geometry, family: SpeedFamily,
               scale, *, polish: bool = True) -> Run:  # fmt: skip
    """The run of ``robot`` on ``scenario``'s profile played ``scale`` times as fast
    (`nonholo.TimeScaledProfile`) over 1/scale of the family's span: its summary equals
    ``run_on_geometry(robot, scaled scenario, geometry, family.t / scale).summary`` to the
    summary rule's accuracy; its samples, motion and loads are those of the family's points
    (events and Gauss nodes, no grid).
    ``robot`` may differ from the family's robot in its dynamic parameters, not in its
    kinematic ones. Pure; vmap it over scales and dynamic parameters. ``polish`` as in
    `run_on_geometry`."""
    from .._model.profiles import TimeScaledProfile

    scale = jnp.asarray(scale, float)
    geometry = geometry.with_polynomials()
    inv = 1.0 / scale
    sc = eqx.tree_at(lambda x: x.profile, scenario, TimeScaledProfile(scenario.profile, scale))
    points = eqx.tree_at(lambda p: (p.samples.t, p.weights), family.points,
                         (family.points.samples.t * inv, family.points.weights * inv))  # fmt: skip
    motion = family.scaled_motion(scale)
    # Lagrange's left side at scale c is c^2 times its value at scale 1 (T is a quadratic
    # form in the rates: rates scale by c, accelerations by c^2) less the passive forces at
    # the scaled rates. So the inertial part of the solution is the family's at scale 1,
    # times c^2: computed once for every scale (vmap leaves it unbatched while the robot's
    # dynamic parameters are the same), and each scale adds one product with the passive
    # forces (`nonholo.dynamics_lhs` is the same sum, term for term).
    m1 = family.motion
    A_inv, results = family.inverse
    terms = lambda q, qd, qdd: lagrangian_terms(robot.kinetic_energy, q, qd, qdd)
    x1 = jnp.einsum("nij,nj->ni", A_inv, jax.vmap(terms)(m1.q, m1.qd, m1.qdd))
    passive = jax.vmap(robot.passive_forces)(motion.q, motion.qd)
    x = scale**2 * x1 - jnp.einsum("nij,nj->ni", A_inv, passive)
    nu = len(robot.actuator_names)
    # The normal loads are affine in the accelerations (`AbstractRobot.dynamic_normal_loads`),
    # which scale by c^2: static + c^2 (scale 1's - static), with scale 1's formed once.
    N_static = robot.normal_loads()
    N1 = jax.vmap(robot.dynamic_normal_loads)(m1.q, m1.qd, m1.qdd)
    normal = N_static + scale**2 * (N1 - N_static)
    friction = jax.vmap(robot.friction_forces)(m1.q, scale**2 * m1.qdd, x[:, nu:], normal)
    t0, t1 = family.t[0] * inv, family.t[1] * inv
    return _summarise(robot, sc, geometry, t0, t1, points, motion, (x, results), polish,
                      wheel=(friction, normal))  # fmt: skip


@jax.custom_jvp
def _no_derivatives(values, inputs):
    """``values``, refused to differentiation with respect to ``inputs`` (the run's robot,
    scenario and geometry): peaks found without the polish have no usable derivative (their
    search runs on stopped copies, so its derivative would silently be zero)."""
    del inputs
    return values


@_no_derivatives.defjvp
def _no_derivatives_jvp(primals, tangents):
    raise TypeError(
        "a run evaluated with polish=False has no derivatives: evaluate it with polish=True "
        "(the default) to differentiate its peaks"
    )


def _summarise(robot, scenario: Scenario, geometry: Geometry, t0, t1, points: Points,
               motion: Motion, at_points, polish: bool = True, wheel=None) -> Run:  # fmt: skip
    """Integrals, refined peaks and status of a run from the solution of its reaction
    systems at the summary rule's points (`sampling.summary_points`): ``at_points`` = (x =
    (u, lambda) per point, the solves' verdicts); ``wheel``: (friction, normal loads) at the
    points where the caller formed them. Returns the `Run` of the points (its samples,
    motion and loads are the points') with the summary."""
    profile = scenario.profile
    samples = points.samples
    nw, nu = len(robot.wheel_contacts), len(robot.actuator_names)
    ratios = robot.gear_ratios()
    valid = samples.valid
    weights = points.weights
    order, position = points.time_order()

    # -- integrals: the Gauss nodes' weighted sums -------------------------------------------
    B = robot.actuation()
    x = at_points[0]
    u_s = x[:, :nu]  # unmasked (a failed run's summary is NaN anyway)
    power = jnp.sum(u_s * (motion.qd @ B), axis=-1)
    energy = weights @ power
    duration = t1 - t0
    span = jnp.where(duration > 0, duration, 1.0)
    rms_motor = jnp.sqrt(weights @ ((u_s / ratios) ** 2) / span)
    drive_ratio = robot.drive_gear_ratio()
    if robot.drive_actuator is not None:  # the drive moment is that actuator's moment
        k = robot.drive_actuator
        rms_drive_motor = rms_motor[k] * (ratios[k] / drive_ratio)
    else:
        drive = jax.vmap(robot.drive_torque)(u_s) / drive_ratio
        rms_drive_motor = jnp.sqrt(weights @ drive**2 / span)
    # Energy since t0 at each point, in time order (exact at the ends of the rule's intervals).
    cum = jnp.cumsum((weights * power)[order])
    L = loads_from_solution(robot, motion, *at_points, wheel=wheel, energy=cum[position])
    t = jnp.stack([t0, t1])

    # -- peaks: largest sampled value, refined inside its smooth piece ---------------------
    g = jnp.where(valid[:, None], _metrics(robot, L), -jnp.inf)  # (n, M)
    best = jnp.argmax(jax.lax.stop_gradient(g), axis=0)  # (M,)
    g_best = jnp.take_along_axis(g, best[None, :], axis=0)[0]
    pos = position[best]
    t_sorted = jnp.where(samples.valid, samples.t, t[-1])[order]
    prev_t = t_sorted[jnp.maximum(pos - 1, 0)]
    next_t = t_sorted[jnp.minimum(pos + 1, order.shape[0] - 1)]
    t_best = samples.t[best]
    rank = samples.rank[best]
    lo = jnp.where(rank == RANK_RIGHT, t_best, prev_t)  # a right limit starts its piece
    hi = jnp.where(rank == RANK_LEFT, t_best, next_t)  # a left limit ends it
    lo, hi = jax.lax.stop_gradient(lo), jax.lax.stop_gradient(hi)
    # The values at the bracket's ends (the neighbouring samples, one-sided limits of the
    # same smooth piece): the search starts from them and the best sample.
    g_s = jax.lax.stop_gradient(g)
    cols = jnp.arange(g.shape[1])
    g_prev = g_s[order[jnp.maximum(pos - 1, 0)], cols]
    g_next = g_s[order[jnp.minimum(pos + 1, order.shape[0] - 1)], cols]
    g_lo = jnp.where(lo == t_best, g_next, g_prev)  # one neighbour: it is w and v
    g_hi = jnp.where(hi == t_best, g_prev, g_next)
    t_lo = jnp.where(lo == t_best, hi, lo)
    t_hi = jnp.where(hi == t_best, lo, hi)
    lo_better = g_lo >= g_hi
    t_w, g_w = jnp.where(lo_better, t_lo, t_hi), jnp.where(lo_better, g_lo, g_hi)
    t_v, g_v = jnp.where(lo_better, t_hi, t_lo), jnp.where(lo_better, g_hi, g_lo)
    start = (jax.lax.stop_gradient(t_best), jax.lax.stop_gradient(g_best), t_w, g_w, t_v, g_v)

    # The search only places the instants: it runs on stopped copies, so that a derivative
    # of the run does not carry tangents through its loop (half the compile and work).
    frozen = jax.lax.stop_gradient((robot, scenario, geometry))

    # Each metric is searched, except the drive moment where it is one actuator's moment
    # (`AbstractRobot.drive_actuator`, derived from the robot's `drive_torque`): the same
    # values, so the same peak at the same instant.
    M = g.shape[1]
    drive_k = nw + nu
    alias = {drive_k: nw + robot.drive_actuator} if robot.drive_actuator is not None else {}
    searched = [k for k in range(M) if k not in alias]
    where = np.array([searched.index(alias.get(k, k)) for k in range(M)])
    idx = np.array(searched)
    usable = hi > lo
    if polish:

        def refine(k, lo, hi, start):
            return refine_max(lambda tt: _point(*frozen, tt)[0][k], lo, hi, start=start)

        sel = lambda tree: jax.tree.map(lambda x: x[idx], tree)
        t_ref = jax.vmap(refine)(jnp.asarray(idx), lo[idx], hi[idx], sel(start))[where]
        # The refined values, with their gradients (at a smooth maximum its location drops
        # out).
        g_ref, fr_ref, s_ref = jax.vmap(lambda tt: _point(robot, scenario, geometry, tt))(t_ref)
        g_ref = jnp.diagonal(g_ref)
    else:  # the values where the search ended, from its own evaluations

        def refine(k, lo, hi, start):
            def value(tt):
                gk, fr, s_E = _point(*frozen, tt)
                return gk[k], (fr, s_E)

            return refine_max(value, lo, hi, polish=False, start=start)

        sel = lambda tree: jax.tree.map(lambda x: x[idx], tree)
        t_ref, g_ref, (fr_ref, s_ref) = jax.tree.map(
            lambda x: x[where], jax.vmap(refine)(jnp.asarray(idx), lo[idx], hi[idx], sel(start))
        )
        inputs = eqx.filter((robot, scenario, geometry), eqx.is_inexact_array)
        g_ref, s_ref = _no_derivatives((g_ref, s_ref), inputs)
    take_ref = usable & (jax.lax.stop_gradient(g_ref) > jax.lax.stop_gradient(g_best))
    peak = jnp.where(take_ref, g_ref, g_best)
    peak_t = jnp.where(take_ref, t_ref, t_best)
    peak_s_E = jnp.where(take_ref, s_ref, motion.s_E[best])
    fr_ref = jnp.abs(fr_ref[jnp.arange(nw), jnp.arange(nw)])  # (nw, 2)
    fr_best = jnp.abs(L.friction[best[:nw], jnp.arange(nw)])
    component = jnp.argmax(jnp.where(take_ref[:nw, None], fr_ref, fr_best), axis=-1)

    # -- status ------------------------------------------------------------------------------
    # the share of the moving time (v_A > 0) in the smooth sign's band
    moving = jnp.where((motion.v_A > 0) & valid, weights, 0.0)
    in_band = jnp.sum(jnp.where(L.regularised, moving, 0.0))
    frac = in_band / jnp.where(jnp.sum(moving) > 0, jnp.sum(moving), 1.0)
    geo_ok = geometry.result == dfx.RESULTS.successful
    lin_ok = L.result == lx.RESULTS.successful
    status = jnp.where(
        ~geometry.feasible, INFEASIBLE,
        jnp.where(~(geo_ok & lin_ok), SOLVER_FAILED, jnp.where(L.ok & motion.ok, OK, NON_FINITE)),
    )  # fmt: skip
    ok = status == OK
    nan = lambda x: jnp.where(ok, x, jnp.nan)
    # The smallest load ratios, refined inside their pieces as the peaks are.
    lr = slice(nw + nu + 2, nw + nu + 2 + nw)
    min_load_ratio = -peak[lr]
    lifted = ok & (min_load_ratio <= 0.0)  # a failed run says nothing about its wheels
    summary = Summary(
        peak_slip_ratio=nan(peak[:nw]), peak_slip_time=nan(peak_t[:nw]),
        peak_slip_s_E=nan(peak_s_E[:nw]), peak_slip_component=component,
        peak_torque=nan(peak[nw:nw + nu]), peak_torque_time=nan(peak_t[nw:nw + nu]),
        peak_motor_torque=nan(peak[nw:nw + nu] / ratios), rms_motor_torque=nan(rms_motor),
        peak_drive_torque=nan(peak[nw + nu]),
        peak_drive_motor_torque=nan(peak[nw + nu] / drive_ratio),
        rms_drive_motor_torque=nan(rms_drive_motor), energy=nan(energy),
        peak_power=nan(peak[nw + nu + 1]), travel_time=profile.duration,
        min_load_ratio=nan(min_load_ratio), min_load_time=nan(peak_t[lr]),
        lifted=lifted, tip_margin=nan(jnp.min(min_load_ratio)),
        regularised_fraction=nan(frac), status=status, ok=ok, num_steps=geometry.num_steps,
        stop_s_E=geometry.s_E_stop, num_layers=points.layers, layers_missed=points.layers_missed,
        robot_type=type(robot),
    )  # fmt: skip
    return Run(samples=samples, motion=motion, loads=L, summary=summary)


def run(robot, scenario: Scenario, t: Float[Array, " n"], settings: SolverSettings, *,
        polish: bool = True) -> Run:  # fmt: skip
    """Solve the geometry of ``scenario`` for ``robot`` and evaluate the run on the grid
    ``t`` (s) plus events (`run_on_geometry`). Pure, jittable, vmappable. ``polish=False``:
    the peaks without the polish their derivatives need, from a smaller program
    (`run_on_geometry`)."""
    t = check_times(t, "run")
    geometry = solve_path_geometry(robot, scenario.path, scenario.profile.distance(t[-1]),
                                   settings)  # fmt: skip
    return run_on_geometry(robot, scenario, geometry, t, polish=polish)


def _num_multipliers(robot) -> int:
    """The number of the robot's multipliers, from the shape of its load constraints (traced
    abstractly, nothing compiled)."""
    q = jax.ShapeDtypeStruct((len(type(robot).coordinate_parts),), float)
    return jax.eval_shape(robot.load_constraints, q).shape[0]


def series_info(robot) -> dict[str, tuple[str, str]]:
    """``name -> (units, description)`` of every series of ``timeseries.nc`` (`Motion.series`
    and `Loads.series`, in that order), from the robot's declarations: known without
    computing a run."""
    specs = motion_series_specs(type(robot)) + loads_series_specs(
        type(robot), _num_multipliers(robot)
    )
    return {name: (units, what) for name, _, units, what in specs}


def series_names(robot) -> tuple[str, ...]:
    """The names of ``timeseries.nc`` (`series_info`)."""
    return tuple(series_info(robot))


#: The arrays of a `Summary` (its fields but the robot's class).
SUMMARY_ARRAYS = tuple(f.name for f in dataclasses.fields(Summary)
                       if not f.metadata.get("static", False))  # fmt: skip


def run_record(result: Run) -> dict[str, Array]:
    """A run as flat named arrays, every sample (the grid and both sides of every event) in
    time order: each series of `series_info` by its name, ``t``, ``sample_kind`` (the
    samples' `RANK_*`), ``valid`` (unused event slots are false), ``motion_ok``; and each
    array of the summary as ``summary.<field>``. Pure: what a program kept on disk returns
    (`nonholo simulate`), from which the host writes its files without the model
    (`datasets.record_dataset`, `summary_from_record`)."""
    motion, loads = result.in_time_order()
    order = result.samples.order()
    out = {name: value for name, (value, _, _) in {**motion.series(), **loads.series()}.items()}
    out.update(t=motion.t, sample_kind=result.samples.rank[order],
               valid=result.samples.valid[order], motion_ok=motion.ok)  # fmt: skip
    for name in SUMMARY_ARRAYS:
        out[f"summary.{name}"] = getattr(result.summary, name)
    return out


def summary_from_record(record, robot) -> Summary:
    """The `Summary` of a `run_record` (of a run of ``robot``), with the record's arrays."""
    return Summary(**{name: record[f"summary.{name}"] for name in SUMMARY_ARRAYS},
                   robot_type=type(robot))  # fmt: skip
