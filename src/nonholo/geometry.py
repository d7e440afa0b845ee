r"""The kinematic ODE in the distance $\sigma$ travelled by A, integrated with diffrax.

Both robots' kinematics are driftless: every rate is proportional to the speed $v_A$. So
the geometry state $y$ (path parameter of E, pose, steering, wheel spins) is a function of
$\sigma$ alone and one solve serves every speed profile. Time enters only through
$\sigma(t)$ (`nonholo.motion`). `solve_time_domain` integrates the same model in time,
$dy/dt = v(t)\,dy/d\sigma$, as an independent check.
"""

from __future__ import annotations

import diffrax as dfx
import equinox as eqx
import jax
import jax.numpy as jnp
import optimistix as optx

from ._checks import as_float, check_value
from ._types import Array, Float
from .paths import Path
from .robots.base import AbstractRobot
from .scenario import Scenario


class SolverSettings(eqx.Module):
    """ODE solver settings, all explicit: relative and absolute tolerances of the adaptive
    step-size controller, the step budget of each diffrax solve, the Runge-Kutta
    method (default Dopri8, whose 8th-order steps keep the step count low at tight
    tolerances) and how a solve is differentiated: `adjoint`, diffrax's
    `RecursiveCheckpointAdjoint` by default (reverse mode; a JVP through it raises), or
    `diffrax.ForwardMode()` for forward mode (`jax.jvp`, `jax.jacfwd`; then reverse mode
    raises). `nonholo.sensitivities` picks one per request.

    `rtol` and `atol` are array leaves: a new tolerance does not retrace a compiled function
    (only `max_steps` and the solver's type are structure)."""

    rtol: Array = eqx.field(converter=as_float)
    atol: Array = eqx.field(converter=as_float)
    max_steps: int = eqx.field(static=True, default=16_384)
    solver: dfx.AbstractAdaptiveSolver = eqx.field(default_factory=dfx.Dopri8)
    adjoint: dfx.AbstractAdjoint = eqx.field(default_factory=dfx.RecursiveCheckpointAdjoint)

    def __check_init__(self):
        for name in ("rtol", "atol"):
            check_value("SolverSettings", name, getattr(self, name), low=0.0, high=1.0,
                        high_open=True)  # fmt: skip
        if self.max_steps < 1:
            raise ValueError(f"SolverSettings.max_steps must be >= 1, got {self.max_steps}")


#: Where E reaches a join, located to this many metres (bisection on the solve's dense output;
#: a join off by delta changes the geometry by O(delta^2): the heading is continuous there).
JOIN_TOL = 1e-10

#: Tight settings used by the command line and the tests: errors ~1e-10 along a 40 s run.
PRECISE = SolverSettings(rtol=1e-10, atol=1e-10)


class GeometrySolution(eqx.Module):
    """The geometry state sampled at the requested distances, with the solver's verdict."""

    sigma: Float[Array, " n"]
    y: Float[Array, "n ny"]
    result: dfx.RESULTS
    num_steps: Array


class Geometry(eqx.Module):
    r"""The kinematic solution $y(\sigma)$ of one (path, robot), as a dense interpolant:
    any speed profile samples it without another solve (`state`).

    - `joins`: distance $\sigma$ (m) at which E reaches the end of each path segment (the
      joins, then the path's end); ``sigma_end + 1`` for an end that E does not reach.
      Differentiable: a join moves with the path and robot parameters (implicit function
      theorem on $s_E(\sigma_j) = b_j$).
    - `sigma_end`: the distance solved to (m).
    - `feasible`: the kinematics stayed regular (`AbstractRobot.kinematic_margin` > 0) up to
      `sigma_end`; otherwise the solve stopped at `sigma_stop`, where E was at `s_E_stop`.
    - `result`: the ODE solver's verdict (`successful` also for an infeasible stop, which
      `feasible` reports), `num_steps` of both passes.
    """

    joins: Float[Array, " nj"]
    sigma_end: Array
    sigma_stop: Array
    s_E_stop: Array
    feasible: Array
    interpolation: dfx.DenseInterpolation
    result: dfx.RESULTS
    num_steps: Array

    def state(self, sigma) -> Array:
        """Geometry state at distance ``sigma`` (m), from the dense solution. The state is
        continuous across joins, so either side's step gives it (up to rounding); one-sided
        derivatives come from the piece's vector field (`nonholo.motion.motion_at`)."""
        return self.interpolation.evaluate(sigma)

    def piece(self, sigma, left=False) -> Array:
        """Index of the path piece that E is on after A travelled ``sigma``: the number of
        joins passed (right-continuous; ``left`` counts a join at ``sigma`` as not passed)."""
        sigma = jnp.asarray(sigma)[..., None]
        return jnp.where(
            left, jnp.sum(sigma > self.joins, axis=-1), jnp.sum(sigma >= self.joins, axis=-1)
        )


def _ok(result):
    return (result == dfx.RESULTS.successful) | (result == dfx.RESULTS.event_occurred)


def join_distances(
    robot: AbstractRobot, path: Path, sigma_end, settings: SolverSettings
) -> tuple[Float[Array, " npieces"], Array, dfx.RESULTS, Array]:
    r"""Distances $\sigma$ travelled by A when E reaches the end of each piece of the path
    (each segment, then the straight extension), by chained solves: piece ``i`` uses only
    segment ``i``'s heading formula (smooth, continued past its end) and stops on the event
    $s_E$ = end of segment ``i`` (bisection on the dense output, to `JOIN_TOL`). A piece
    that E does not reach before ``sigma_end`` gets ``sigma_end + 1`` and takes no step.

    The same event stops the chain where the kinematics turns singular
    (`AbstractRobot.kinematic_margin` reaches 0: a path too tight for the robot), so such a
    run ends early instead of spending the step budget. Returns the distances, the distance
    where the chain stopped (``sigma_end`` if it did not), the worst solver result and the
    number of steps."""
    y0 = robot.initial_state(path, 0.0)
    # The last piece (the straight extension) has no end: its event level lies out of reach.
    ends = jnp.concatenate([path.boundaries[1:], (path.length + 1e12)[None]])
    controller = dfx.PIDController(rtol=settings.rtol, atol=settings.atol)
    # Bisection on one scalar event function: no linear algebra in the root find (two event
    # functions under Newton made a 2x1 least-squares solve, a LAPACK QR custom call, which
    # XLA:CPU runs on its thread pool; see `nonholo._linalg`). Decreasing through the root.
    finder = optx.Bisection(rtol=JOIN_TOL, atol=JOIN_TOL, flip=True)

    def piece(carry, xs):
        y, t0, stop, result, num_steps = carry
        i, s_end = xs
        heading = lambda y: path.piece_heading(i, y[0])
        term = dfx.ODETerm(lambda t, y, args: robot.geometry_rhs(y, heading(y)))
        # E reaches the piece's end, or the kinematics turns singular: whichever comes first.
        gap = lambda y: (s_end - y[0], robot.kinematic_margin(y, heading(y)))
        event = dfx.Event(lambda t, y, args, **kw: jnp.minimum(*gap(y)), root_finder=finder)
        # A piece that E does not reach gets t1 = t0, where diffrax takes no step (its heading
        # formula may be singular where the robot stands).
        t1 = jnp.where(stop < sigma_end, t0, jnp.maximum(sigma_end, t0))
        sol = dfx.diffeqsolve(
            term, settings.solver, t0=t0, t1=t1, dt0=None, y0=y, saveat=dfx.SaveAt(t1=True),
            stepsize_controller=controller, event=event, max_steps=settings.max_steps,
            throw=False, adjoint=settings.adjoint,
        )  # fmt: skip
        t_stop = sol.ts[-1]
        fired = sol.result == dfx.RESULTS.event_occurred
        to_end, margin = gap(sol.ys[-1])
        reached = fired & (to_end <= margin)
        singular = fired & ~reached
        stop = jnp.where(singular, t_stop, stop)
        result = dfx.RESULTS.where(_ok(result) & ~_ok(sol.result), sol.result, result)
        out = jnp.where(reached, t_stop, sigma_end + 1.0)
        return (sol.ys[-1], t_stop, stop, result, num_steps + sol.stats["num_steps"]), out

    init = (y0, jnp.zeros(()), sigma_end, dfx.RESULTS.successful, jnp.zeros((), dtype=int))
    (_, _, stop, result, num_steps), stops = jax.lax.scan(
        piece, init, (jnp.arange(path.num_pieces), ends)
    )
    return stops, stop, result, num_steps


def solve_path_geometry(
    robot: AbstractRobot, path: Path, sigma_end, settings: SolverSettings
) -> Geometry:
    r"""Integrate $dy/d\sigma$ from $\sigma = 0$ (E at the path start, robot aligned) to
    ``sigma_end`` (m) and keep the dense solution. ``throw=False``: a failed solve is
    reported in ``result``, never raised, so one bad run cannot sink a batch.

    The vector field has a kink wherever E crosses a join of segments (the curvature jumps).
    A Runge-Kutta step across a kink is accurate (the controller shrinks it), but not its
    derivative with respect to parameters that move the join (an arc's radius), because
    diffrax stops gradients through the step-size choice. So a first pass finds where E
    reaches each join (`join_distances`), and the solve declares those distances as
    ``jump_ts``: no step straddles a join, and on each side the heading comes from that
    piece's own smooth formula (chosen by $\sigma$, not by $s_E$, so a stage that lands on
    the join takes the formula of its own step). The solve does not differentiate the join
    distances: a join displaced by $\epsilon$ changes the solution by $O(\epsilon^2)$, since
    the heading is continuous. The joins themselves are returned with their derivatives
    (one Newton correction, zero in value, carries $d\sigma_j/d\theta$), because an event
    sample placed on a join moves with it.

    The first pass is not overhead to be saved: a single solve that crosses the kinks (the
    heading chosen by $s_E$, as `solve_time_domain` does) spends its steps shrinking around
    them and took 154-197 steps on the paper path at rtol 1e-8, against 115-151 for both
    passes together, ending 2.5e-7 off; a first pass solved in $s_E$ (joins known in
    advance) cost as much as the chained event solves (18.6 against 18.0 ms for 25
    geometries on a 2-core CPU).

    Dense output stores every step: memory grows with ``settings.max_steps``.
    """
    y0 = robot.initial_state(path, 0.0)
    # A solve of zero length is ill-posed for diffrax; stretch it to a micrometre.
    sigma_end = jnp.maximum(jnp.asarray(sigma_end, dtype=float), 1e-6)
    # The first pass only locates the joins: on stopped copies, so that a derivative does not
    # carry tangents through its event solves (their derivatives are attached below).
    stops, sigma_stop, result1, steps1 = join_distances(
        *jax.lax.stop_gradient((robot, path, sigma_end)), settings)
    joins = jax.lax.stop_gradient(stops[:-1])
    sigma_stop = jax.lax.stop_gradient(sigma_stop)
    feasible = sigma_stop >= sigma_end

    def rhs(s, y, args):
        piece = jnp.sum(s >= joins)
        return robot.geometry_rhs(y, path.piece_heading(piece, y[0]))

    controller = dfx.ClipStepSizeController(
        dfx.PIDController(rtol=settings.rtol, atol=settings.atol), jump_ts=joins
    )
    sol = dfx.diffeqsolve(
        dfx.ODETerm(rhs), settings.solver, t0=0.0, t1=jnp.minimum(sigma_end, sigma_stop),
        dt0=None, y0=y0, saveat=dfx.SaveAt(dense=True, t1=True),
        stepsize_controller=controller, max_steps=settings.max_steps, throw=False,
        adjoint=settings.adjoint,
    )  # fmt: skip
    result = dfx.RESULTS.where(_ok(result1), sol.result, result1)
    result = dfx.RESULTS.where(_ok(result), dfx.RESULTS.successful, result)
    s_E_stop = jnp.where(feasible, jnp.nan, sol.ys[-1, 0])

    # Joins with their derivatives: s_E(sigma_j) = b_j, so d sigma_j = (d b_j - d s_E) / s_E'.
    ends = path.boundaries[1:]
    reached = joins < jnp.minimum(sigma_end, sigma_stop)

    def attach(sigma_j, b_j, j):
        y = sol.interpolation.evaluate(jnp.where(reached[j], sigma_j, 0.0))
        s_rate = jax.lax.stop_gradient(robot.geometry_rhs(y, path.piece_heading(j, y[0]))[0])
        return sigma_j + jnp.where(reached[j], (b_j - y[0]) / s_rate, 0.0)

    joins_d = jax.vmap(attach)(joins, ends, jnp.arange(joins.shape[0]))
    return Geometry(
        joins=joins_d, sigma_end=sigma_end, sigma_stop=sigma_stop, s_E_stop=s_E_stop,
        feasible=feasible, interpolation=sol.interpolation, result=result,
        num_steps=steps1 + sol.stats["num_steps"],
    )  # fmt: skip


def solve_geometry(
    robot: AbstractRobot, scenario: Scenario, sigma: Float[Array, " n"], settings: SolverSettings
) -> GeometrySolution:
    """The geometry (`solve_path_geometry`) sampled at the non-decreasing distances ``sigma``
    (m). A run that turns infeasible reports ``RESULTS.event_occurred`` and NaN beyond the
    stop."""
    geo = solve_path_geometry(robot, scenario.path, sigma[-1], settings)
    y = jax.vmap(geo.state)(jnp.minimum(sigma, geo.sigma_stop))
    y = jnp.where((sigma <= geo.sigma_stop)[:, None], y, jnp.nan)
    result = dfx.RESULTS.where(geo.feasible, geo.result, dfx.RESULTS.event_occurred)
    return GeometrySolution(sigma, y, result, geo.num_steps)


def solve_time_domain(
    robot: AbstractRobot, scenario: Scenario, ts: Float[Array, " n"], settings: SolverSettings
) -> GeometrySolution:
    r"""The same model integrated in time: $dy/dt = v_A(t)\, dy/d\sigma$, with the profile's
    knots declared as jumps of the acceleration. Returns the state at times ``ts``."""
    path, profile = scenario.path, scenario.profile
    y0 = robot.initial_state(path, 0.0)
    term = dfx.ODETerm(
        lambda t, y, args: profile.speed(t) * robot.geometry_rhs(y, path.heading(y[0]))
    )
    sol = dfx.diffeqsolve(
        term,
        settings.solver,
        t0=ts[0],
        t1=ts[-1],
        dt0=None,
        y0=y0,
        saveat=dfx.SaveAt(ts=ts),
        stepsize_controller=dfx.ClipStepSizeController(
            dfx.PIDController(rtol=settings.rtol, atol=settings.atol),
            jump_ts=profile.jump_times,
        ),
        max_steps=settings.max_steps,
        adjoint=settings.adjoint,
        throw=False,
    )
    return GeometrySolution(
        jax.vmap(profile.distance)(ts), sol.ys, sol.result, sol.stats["num_steps"]
    )
