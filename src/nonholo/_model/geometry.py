r"""The kinematic ODE, integrated with diffrax: the geometry as a function of the distance
$\sigma$ travelled by A.

Both robots' kinematics are driftless: every rate is proportional to the speed $v_A$. So
the geometry state $y$ (path parameter of E, pose, steering, wheel spins) is a function of
$\sigma$ alone and one solve serves every speed profile. Time enters only through
$\sigma(t)$ (`nonholo`). The solve itself runs in E's arc length, whose joins are
known in advance (`solve_path_geometry`); `Geometry.state` answers in $\sigma$.
`solve_time_domain` integrates the same model in time, $dy/dt = v(t)\,dy/d\sigma$, as an
independent check.
"""

from __future__ import annotations

import diffrax as dfx
import equinox as eqx
import jax
import jax.numpy as jnp
import optimistix as optx

from .._checks import as_float, check_value
from .._types import Array, Float
from .paths import Path
from .robots.base import AbstractRobot
from .scenario import Scenario

#: The default step budget per smooth piece of a solve (`SolverSettings.steps_for`). Dopri8
#: takes 7-30 steps per piece of a geometry solve at rtol 1e-8 to 1e-12 (the paper path's six
#: pieces: 59 and 136 steps; 21 arcs of 1.5 m: 142 and 324; a 1 km line and an arc: 33 and
#: 72; one arc of 30 rad: 45 and 61), so the budget leaves a margin of 2x or more at rtol
#: 1e-12 (3x or more on paths of several segments). The dense solution of each
#: geometry holds its budget's steps: the earlier fixed default of 16,384 (10 MB for the
#: C80) made a vmapped batch of 512 runs of the paper path 7-10x slower than this budget
#: (benchmarks/bench_loads.py --max-steps 16384).
STEPS_PER_PIECE = 64


class SolverSettings(eqx.Module):
    """ODE solver settings, all explicit: relative and absolute tolerances of the adaptive
    step-size controller, the step budget of each diffrax solve, the Runge-Kutta
    method (default Dopri8, whose 8th-order steps keep the step count low at tight
    tolerances) and how a solve is differentiated: `adjoint`, diffrax's
    `RecursiveCheckpointAdjoint` by default (reverse mode; a JVP through it raises), or
    `diffrax.ForwardMode()` for forward mode (`jax.jvp`, `jax.jacfwd`; then reverse mode
    raises). `nonholo.sensitivities` picks one per request.

    `max_steps` is the step budget of a solve (its dense solution holds that many steps);
    ``None`` (the default) sizes it from the path (`steps_for`): `STEPS_PER_PIECE` per
    smooth piece, a few times what Dopri8 takes at rtol 1e-12. A solve that runs out of steps
    is reported (`dfx.RESULTS.max_steps_reached`, a run's status ``solver_failed``), never
    truncated silently; set `max_steps` to give it more.

    `rtol` and `atol` are array leaves: a new tolerance does not retrace a compiled function
    (only `max_steps` and the solver's type are structure)."""

    rtol: Array = eqx.field(converter=as_float)
    atol: Array = eqx.field(converter=as_float)
    max_steps: int | None = eqx.field(static=True, default=None)
    solver: dfx.AbstractAdaptiveSolver = eqx.field(default_factory=dfx.Dopri8)
    adjoint: dfx.AbstractAdjoint = eqx.field(default_factory=dfx.RecursiveCheckpointAdjoint)

    def __check_init__(self):
        for name in ("rtol", "atol"):
            check_value("SolverSettings", name, getattr(self, name), low=0.0, high=1.0,
                        high_open=True)  # fmt: skip
        if self.max_steps is not None and self.max_steps < 1:
            raise ValueError(f"SolverSettings.max_steps must be >= 1, got {self.max_steps}")

    def steps_for(self, pieces: int) -> int:
        """The step budget of a solve across ``pieces`` smooth pieces (static): `max_steps`
        where set, else `STEPS_PER_PIECE` times ``pieces``."""
        if self.max_steps is not None:
            return self.max_steps
        return STEPS_PER_PIECE * int(pieces)


#: Where the solve stops (the requested distance, or where the kinematics turns singular),
#: located to this many metres of E's arc length by bisection on the solve's dense output.
JOIN_TOL = 1e-10
#: Newton steps that invert the distance sigma(s) inside one step of the dense solution
#: (`Geometry.state`), from a linear guess between the step's ends, before the last step that
#: carries the derivatives (itself a Newton step): the guess is within ~1e-8 m on the paper
#: path at rtol 1e-8, and one step plus the last leave |sigma(s) - sigma| at rounding
#: (5e-14 m over 22.5 m, as with three steps).
INVERT_STEPS = 1

_DOPRI8_INTERPOLATION = dfx.Dopri8.interpolation_cls

#: Tight settings used by the command line and the tests: errors ~1e-10 along a 40 s run.
PRECISE = SolverSettings(rtol=1e-10, atol=1e-10)


class GeometrySolution(eqx.Module):
    """The geometry state sampled at the requested distances, with the solver's verdict."""

    sigma: Float[Array, " n"]
    y: Float[Array, "n ny"]
    result: dfx.RESULTS
    num_steps: Array


class Geometry(eqx.Module):
    r"""The kinematic solution of one (path, robot), as a dense interpolant: any speed profile
    samples it without another solve (`state`, in the distance $\sigma$ travelled by A).

    - `joins`: distance $\sigma$ (m) at which E reaches the end of each path segment (the
      joins, then the path's end); ``sigma_end + 1`` for an end that E does not reach.
      Differentiable: a join moves with the path and robot parameters.
    - `sigma_end`: the distance solved to (m).
    - `feasible`: the kinematics stayed regular (`AbstractRobot.kinematic_margin` > 0) up to
      `sigma_end`; otherwise the solve stopped at `sigma_stop`, where E was at `s_E_stop`.
    - `interpolation`: the dense solution in E's arc length $s$ (`solve_path_geometry`), of
      the state with its first component replaced by $\sigma(s)$.
    - `polynomials`: ``None`` as solved; `with_polynomials` forms it (Dopri8, the default
      solver): each step's dense polynomial in the step fraction $u$ as monomial
      coefficients (steps, 7, ny), highest power first, the step's start state last. A
      query (`state`) then gathers 49 numbers and evaluates one polynomial, instead of
      gathering the step's 14 stages and two end states and forming the polynomial again.
    - `result`: the ODE solver's verdict (`successful` also for an infeasible stop, which
      `feasible` reports), `num_steps` its steps.
    """

    joins: Float[Array, " nj"]
    sigma_end: Array
    sigma_stop: Array
    s_E_stop: Array
    feasible: Array
    interpolation: dfx.DenseInterpolation
    result: dfx.RESULTS
    num_steps: Array
    polynomials: Array | None = None

    def with_polynomials(self) -> Geometry:
        """This geometry with `polynomials` formed (itself where they are, or where the
        solver is not Dopri8). The evaluations that query many states (`motion_at`, the
        summary rule, the fastest profile's knots) call it once at their start: the table
        covers the whole step budget, so forming it costs about as much as 200 queries (2.7
        ms for 64 paper-path geometries of 384 steps each), and it holds 7 / 16 of the
        dense solution's memory beside it."""
        if self.polynomials is not None or not keeps_polynomials(self.interpolation):
            return self
        return eqx.tree_at(lambda g: g.polynomials, self, dense_polynomials(self.interpolation),
                           is_leaf=lambda x: x is None)  # fmt: skip

    def state(self, sigma) -> Array:
        r"""Geometry state at distance ``sigma`` (m): the dense solution at the arc length
        $s$ of E where $\sigma(s)$ = ``sigma`` ($\sigma$ increases with $s$). The step that
        holds it is found among the steps' starting distances, then Newton steps
        (`INVERT_STEPS`) solve $\sigma(s) = $ ``sigma`` on that step's polynomial. The state is
        continuous across joins, so either side's step gives it (up to rounding); one-sided
        derivatives come from the piece's vector field (`nonholo.motion_at`).

        Differentiable: the Newton steps run on stopped values and one more step, zero in
        value, carries $ds/d\theta = (d\sigma_{query} - \partial_\theta \sigma(s)) / \sigma'(s)$
        (the implicit function theorem), so the state moves with the solution and the query."""
        interp = self.interpolation
        last = jnp.maximum(interp.ts_size - 2, 0)
        target = jax.lax.stop_gradient(sigma)
        if self.polynomials is not None:  # one gather of the step's polynomial
            table = self.polynomials
            starts = jax.lax.stop_gradient(table[:, -1, 0])  # sigma at each step's start
            i = jnp.clip(jnp.searchsorted(starts, sigma, side="right") - 1, 0, last)
            rows = table[i]  # (7, ny): highest power first
            first = rows[:, 0]
            sigma_at = evaluate = _horner
            lo = jax.lax.stop_gradient(first[-1])
            hi = jax.lax.stop_gradient(jnp.sum(first))
        else:  # the solver's dense information of the step
            infos = interp.infos
            starts = jax.lax.stop_gradient(infos["y0"][:, 0])
            i = jnp.clip(jnp.searchsorted(starts, sigma, side="right") - 1, 0, last)
            rows = jax.tree.map(lambda x: x[i], infos)
            # sigma alone: the step's interpolation restricted to the first component
            # (diffrax's Runge-Kutta dense infos hold the state along their last axis)
            first = jax.tree.map(lambda x: x[..., 0], rows)
            lo, hi = jax.lax.stop_gradient((first["y0"], first["y1"]))
            if keeps_polynomials(interp):  # y(u) = y0 + sum_j k_j u p_j(u)
                coeffs = jnp.asarray(_DOPRI8_INTERPOLATION.eval_coeffs)

                def sigma_at(u, first):
                    poly = jnp.concatenate([coeffs.T @ first["k"], jnp.zeros(1)])
                    return first["y0"] + jnp.polyval(poly, u)
            else:  # any other solver: through its own interpolation of the first component

                def sigma_at(u, first):
                    part = interp.interpolation_cls(t0=t0, t1=t1, **jax.tree.map(
                        lambda x: x[..., None], first))  # fmt: skip
                    return part.evaluate(t0 + u * (t1 - t0))[0]

            def evaluate(u, step):
                local = interp.interpolation_cls(t0=t0, t1=t1, **step)
                return local.evaluate(t0 + u * (t1 - t0))

        t0, t1 = jax.lax.stop_gradient((interp.ts[i], interp.ts[i + 1]))
        fixed = jax.lax.stop_gradient(first)

        def value_and_slope(u):
            return jax.jvp(lambda u: sigma_at(u, fixed), (u,), (jnp.ones_like(u),))

        u = jnp.clip((target - lo) / jnp.where(hi > lo, hi - lo, 1.0), 0.0, 1.0)
        for _ in range(INVERT_STEPS):
            value, slope = value_and_slope(u)
            u = u - (value - target) / slope
        _, slope = value_and_slope(u)
        u = u + (sigma - sigma_at(u, first)) / slope  # zero in value; carries du/dtheta
        s = t0 + u * (t1 - t0)
        return evaluate(u, rows).at[0].set(s)

    def piece(self, sigma, left=False) -> Array:
        """Index of the path piece that E is on after A travelled ``sigma``: the number of
        joins passed (right-continuous; ``left`` counts a join at ``sigma`` as not passed)."""
        sigma = jnp.asarray(sigma)[..., None]
        return jnp.where(
            left, jnp.sum(sigma > self.joins, axis=-1), jnp.sum(sigma >= self.joins, axis=-1)
        )


def _horner(u, rows):
    """The polynomial with coefficients ``rows`` (highest power first, along the first axis)
    at ``u``."""
    out = rows[0]
    for r in rows[1:]:
        out = out * u + r
    return out


def keeps_polynomials(interp: dfx.DenseInterpolation) -> bool:
    """Whether `Geometry.with_polynomials` forms a table for this dense solution (Dopri8's)."""
    return interp.interpolation_cls is _DOPRI8_INTERPOLATION


def dense_polynomials(interp: dfx.DenseInterpolation) -> Array:
    """Each step's Dopri8 dense polynomial in the step fraction u as monomial coefficients,
    (steps, 7, ny), highest power first and the step's start state last (diffrax's form:
    y(u) = y0 + u sum_j k_j p_j(u), one degree-5 polynomial p_j per stage)."""
    coeffs = _DOPRI8_INTERPOLATION.eval_coeffs  # (stages, 6), constants
    k = interp.infos["k"]  # (steps, stages, ny)
    # stage by stage: one elementwise pass over k in its own layout (a contraction made XLA
    # copy k into another layout first)
    powers = sum(jnp.asarray(coeffs[j])[None, :, None] * k[:, j, None, :]
                 for j in range(coeffs.shape[0]))  # (steps, 6, ny): u^6 .. u^1
    return jnp.concatenate([powers, interp.infos["y0"][:, None, :]], axis=1)


def _ok(result):
    return (result == dfx.RESULTS.successful) | (result == dfx.RESULTS.event_occurred)


def solve_path_geometry(
    robot: AbstractRobot, path: Path, sigma_end, settings: SolverSettings
) -> Geometry:
    r"""Integrate the geometry from E at the path start (robot aligned) until A has travelled
    ``sigma_end`` (m), and keep the dense solution. ``throw=False``: a failed solve is
    reported in ``result``, never raised, so one bad run cannot sink a batch.

    The independent variable is E's arc length $s$, not $\sigma$: E's rate $ds/d\sigma$ is
    the state's first rate $f_0 > 0$ (the kinematics stays regular while it is), so the
    state $Y$, with its first component $s$ replaced by $\sigma$, obeys
    $dY/ds = (1/f_0,\ f_1/f_0,\ \dots)$. The vector field has a kink wherever E crosses a
    join of segments (the curvature jumps). In $s$ the joins are known before the solve
    (the path's boundaries): they are declared as ``jump_ts``, so no step straddles one, and
    inside each step the heading comes from that piece's own smooth formula. (In $\sigma$ the
    joins would first have to be located: a first pass of chained event solves, which took
    as many steps as the solve itself; a single solve in $\sigma$ across the kinks took more
    steps than both together.) A Runge-Kutta step across a kink would be accurate in value,
    but not its derivative with respect to parameters that move the join (an arc's radius),
    because diffrax stops gradients through the step-size choice; with the joins as step
    ends, a join displaced by $\epsilon$ changes the solution by $O(\epsilon^2)$ (the heading
    is continuous there), and the join distances $\sigma_j = \sigma(s = b_j)$ carry their
    derivatives through the dense output.

    The solve stops by an event where A reaches ``sigma_end`` or where the kinematics turns
    singular (`AbstractRobot.kinematic_margin` reaches 0: a path too tight for the robot),
    so such a run ends early instead of spending the step budget.

    Dense output stores every step: memory grows with the step budget
    (``settings.steps_for(path.num_pieces)``).
    """
    y0 = robot.initial_state(path, 0.0)
    # A solve of zero length is ill-posed for diffrax; stretch it to a micrometre.
    sigma_end = jnp.maximum(jnp.asarray(sigma_end, dtype=float), 1e-6)
    ends = path.boundaries[1:]  # E's arc length at each segment's end (the joins, the end)
    pieces = path.pieces()  # (formed once, outside the solve)

    def heading(s):
        return pieces.heading(s, jnp.sum(s >= ends))

    def rhs(s, Y, args):
        f = robot.geometry_rhs(Y.at[0].set(s), heading(s))
        return (f / f[0]).at[0].set(1.0 / f[0])

    def gaps(s, Y):  # A reaches sigma_end, or the kinematics turns singular
        return sigma_end - Y[0], robot.kinematic_margin(Y.at[0].set(s), heading(s))

    # Bisection on one scalar event function: no linear algebra in the root find (two event
    # functions under Newton made a 2x1 least-squares solve, a LAPACK QR custom call, which
    # XLA:CPU runs on its thread pool; see `linalg`). Decreasing through the root.
    finder = optx.Bisection(rtol=JOIN_TOL, atol=JOIN_TOL, flip=True)
    event = dfx.Event(lambda t, y, args, **kw: jnp.minimum(*gaps(t, y)), root_finder=finder)
    # The step grid carries no derivatives (diffrax stops them through the step-size choice):
    # nor may the joins that end its steps, else the stages' step lengths would carry the
    # joins' motion that the grid itself does not. A join displaced by epsilon changes the
    # solution at a fixed s by O(epsilon^2) only; `joins` below carry their derivatives.
    controller = dfx.ClipStepSizeController(
        dfx.PIDController(rtol=settings.rtol, atol=settings.atol),
        jump_ts=jax.lax.stop_gradient(ends),
    )
    # E runs at least as far as A does, never more than a few times as far while the
    # kinematics is regular: the event stops the solve long before this bound.
    s_bound = jax.lax.stop_gradient(path.length + 1e3 * (sigma_end + 1.0))
    sol = dfx.diffeqsolve(
        dfx.ODETerm(rhs), settings.solver, t0=0.0, t1=s_bound, dt0=None,
        y0=y0.at[0].set(0.0), saveat=dfx.SaveAt(dense=True, t1=True),
        stepsize_controller=controller, event=event,
        max_steps=settings.steps_for(path.num_pieces),
        throw=False, adjoint=settings.adjoint,
    )  # fmt: skip
    s_stop, Y_stop = jax.lax.stop_gradient((sol.ts[-1], sol.ys[-1]))
    to_end, margin = gaps(s_stop, Y_stop)
    singular = (sol.result == dfx.RESULTS.event_occurred) & (to_end > margin)
    sigma_stop = jnp.where(singular, Y_stop[0], sigma_end)
    feasible = ~singular
    result = dfx.RESULTS.where(_ok(sol.result), dfx.RESULTS.successful, sol.result)
    # Joins: sigma at each segment end that E passed before the stop (a step ends on each).
    reached = (ends < s_stop) & path.segment_valid  # (a table's padding is never reached)
    sigma_j = jax.vmap(lambda b: sol.interpolation.evaluate(b)[0])(jnp.where(reached, ends, 0.0))
    return Geometry(
        joins=jnp.where(reached, sigma_j, sigma_end + 1.0), sigma_end=sigma_end,
        sigma_stop=sigma_stop, s_E_stop=jnp.where(feasible, jnp.nan, s_stop),
        feasible=feasible, interpolation=sol.interpolation, result=result,
        num_steps=sol.stats["num_steps"],
    )  # fmt: skip


def solve_geometry(
    robot: AbstractRobot, scenario: Scenario, sigma: Float[Array, " n"], settings: SolverSettings
) -> GeometrySolution:
    """The geometry (`solve_path_geometry`) sampled at the non-decreasing distances ``sigma``
    (m). A run that turns infeasible reports ``RESULTS.event_occurred`` and NaN beyond the
    stop."""
    geo = solve_path_geometry(robot, scenario.path, sigma[-1], settings).with_polynomials()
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
        max_steps=settings.steps_for(path.num_pieces + profile.jump_times.shape[0]),
        adjoint=settings.adjoint,
        throw=False,
    )
    return GeometrySolution(
        jax.vmap(profile.distance)(ts), sol.ys, sol.result, sol.stats["num_steps"]
    )
