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
import jax.numpy as jnp

from ._types import Array, Float
from .robots.base import AbstractRobot
from .scenario import Scenario


class SolverSettings(eqx.Module):
    """ODE solver settings, all explicit: relative and absolute tolerances of the adaptive
    step-size controller, the step budget, and the Runge-Kutta method (default Dopri8, whose
    8th-order steps keep the step count low at tight tolerances)."""

    rtol: float
    atol: float
    max_steps: int = eqx.field(static=True, default=16_384)
    solver: dfx.AbstractAdaptiveSolver = eqx.field(default_factory=dfx.Dopri8)

    def __check_init__(self):
        for name in ("rtol", "atol"):
            value = getattr(self, name)
            if isinstance(value, float | int) and not (0.0 < value < 1.0):
                raise ValueError(f"SolverSettings.{name} must lie in (0, 1), got {value!r}")
        if self.max_steps < 1:
            raise ValueError(f"SolverSettings.max_steps must be >= 1, got {self.max_steps}")


#: Tight settings used by the command line and the tests: errors ~1e-10 along a 40 s run.
PRECISE = SolverSettings(rtol=1e-10, atol=1e-10)


class GeometrySolution(eqx.Module):
    """The geometry state sampled at the requested distances, with the solver's verdict."""

    sigma: Float[Array, " n"]
    y: Float[Array, "n ny"]
    result: dfx.RESULTS
    num_steps: Array


def solve_geometry(
    robot: AbstractRobot, scenario: Scenario, sigma: Float[Array, " n"], settings: SolverSettings
) -> GeometrySolution:
    r"""Integrate $dy/d\sigma$ from $\sigma = 0$ (E at the path start, robot aligned) and
    sample at the non-decreasing distances ``sigma`` (m). ``throw=False``: a failed solve is
    reported in ``result``, never raised, so one bad run cannot sink a batch."""
    path = scenario.path
    y0 = robot.initial_state(path, 0.0)
    term = dfx.ODETerm(lambda s, y, args: robot.geometry_rhs(y, path))
    # A solve of zero length is ill-posed for diffrax; stretch it to a micrometre.
    t1 = jnp.maximum(sigma[-1], 1e-6)
    sol = dfx.diffeqsolve(
        term,
        settings.solver,
        t0=0.0,
        t1=t1,
        dt0=None,
        y0=y0,
        saveat=dfx.SaveAt(ts=sigma),
        stepsize_controller=dfx.PIDController(rtol=settings.rtol, atol=settings.atol),
        max_steps=settings.max_steps,
        throw=False,
    )
    return GeometrySolution(sigma, sol.ys, sol.result, sol.stats["num_steps"])


def solve_time_domain(
    robot: AbstractRobot, scenario: Scenario, ts: Float[Array, " n"], settings: SolverSettings
) -> GeometrySolution:
    r"""The same model integrated in time: $dy/dt = v_A(t)\, dy/d\sigma$, with the profile's
    knots declared as jumps of the acceleration. Returns the state at times ``ts``."""
    path, profile = scenario.path, scenario.profile
    y0 = robot.initial_state(path, 0.0)
    term = dfx.ODETerm(lambda t, y, args: profile.speed(t) * robot.geometry_rhs(y, path))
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
        throw=False,
    )
    return GeometrySolution(profile.distance(ts), sol.ys, sol.result, sol.stats["num_steps"])
