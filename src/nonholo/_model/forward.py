r"""Open-loop forward simulation: apply the inverse-dynamics torques to the forward dynamics.

A check of the whole chain (kinematics -> inverse dynamics -> forward dynamics). The state is
$(y_{ref}, q, \dot q)$: the reference geometry integrated in time,
$dy_{ref}/dt = v(t)\, dy/d\sigma$, gives at each instant the kinematic $q, \dot q, \ddot q$ and
from them the torques $u(t)$ (evaluated exactly, never interpolated between samples); the
robot's own $(q, \dot q)$ follow $\ddot q$ = forward dynamics$(q, \dot q, u(t))$. No feedback:
the distance between the robot's E and the reference E is the open-loop drift.

The resistances' smooth sign makes the forward dynamics stiff near zero rates (slope
M_o / (sign_width I) ~ 4e3 1/s for the C80's steering), hence the implicit Kvaerno5 solver.
"""

from __future__ import annotations

import diffrax as dfx
import equinox as eqx
import jax
import jax.numpy as jnp

from .._types import Array, Bool, Float
from .dynamics import forward_dynamics, inverse_dynamics
from .geometry import SolverSettings
from .motion import kinematics_at
from .scenario import Scenario


class ForwardRun(eqx.Module):
    """Result of `simulate_forward` at times ``t`` (leading axis ``n``; SI units).

    - `t` (s); `q`, `qd`: the robot's generalised coordinates and their rates
    - `p_E`, `p_E_ref`: the robot's E and the reference E (m), shape (n, 2)
    - `drift`: their distance (m); `constraint_residual`: max |A(q) qd| per sample (m/s)
    - `result`: the ODE solver's verdict; `num_steps`; `ok`: solver succeeded and all finite.
      When `ok` is false every float output is NaN (as in `Motion`): diffrax fills the
      samples after a failure with inf, which would read as a plausible divergence.
    """

    t: Float[Array, " n"]
    q: Float[Array, "n nq"]
    qd: Float[Array, "n nq"]
    p_E: Float[Array, "n 2"]
    p_E_ref: Float[Array, "n 2"]
    drift: Float[Array, " n"]
    constraint_residual: Float[Array, " n"]
    result: dfx.RESULTS
    num_steps: Array
    ok: Bool[Array, ""]


#: The step budget of the forward solve where `SolverSettings.max_steps` is not set: a stiff
#: solve in time, whose step count grows with the run's duration, not with the path's pieces
#: (it saves only the requested times: the budget costs no memory).
FORWARD_STEPS = 16_384


def simulate_forward(
    robot,
    scenario: Scenario,
    t: Float[Array, " n"],
    settings: SolverSettings,
    kp: Float[Array, " nu"] | None = None,
    kd: Float[Array, " nu"] | None = None,
) -> ForwardRun:
    """Integrate the forward dynamics from rest with the inverse-dynamics torques.

    ``kp``, ``kd`` (one gain per actuator, N m/rad and N m s/rad), if given, add a PD term on
    the actuated coordinates, u = u_ff + kp (q_ref - q)_a + kd (qd_ref - qd)_a, where
    ``(.)_a = B^T (.)``; without them the run is open loop."""
    path, profile = scenario.path, scenario.profile
    B = robot.actuation()
    y0 = robot.initial_state(path, 0.0)
    nq = len(robot.coordinate_names)

    def rhs(time, state, args):
        y_ref, q, qd = state
        v, a, _ = profile.evaluate(time)
        z, zd, zdd = kinematics_at(robot, scenario, y_ref, v, a)
        u, _, _ = inverse_dynamics(robot.kinetic_energy, robot.load_constraints,
                                robot.passive_forces, B, z[1:], zd[1:], zdd[1:],
                                robot.actuated_coordinates)  # fmt: skip
        if kp is not None:
            u = u + kp * (B.T @ (z[1:] - q))
        if kd is not None:
            u = u + kd * (B.T @ (zd[1:] - qd))
        qdd, _, _ = forward_dynamics(robot.kinetic_energy, robot.load_constraints,
                                  robot.passive_forces, B, q, qd, u)  # fmt: skip
        return v * robot.geometry_rhs(y_ref, path.heading(y_ref[0])), qd, qdd

    q0 = robot.coordinates(y0, path.heading(y0[0]))
    state0 = (y0, q0, jnp.zeros(nq))
    sol = dfx.diffeqsolve(
        dfx.ODETerm(rhs), dfx.Kvaerno5(), t0=t[0], t1=t[-1], dt0=None, y0=state0,
        saveat=dfx.SaveAt(ts=t),
        stepsize_controller=dfx.ClipStepSizeController(
            dfx.PIDController(rtol=settings.rtol, atol=settings.atol), jump_ts=profile.jump_times
        ),
        max_steps=settings.max_steps if settings.max_steps is not None else FORWARD_STEPS,
        throw=False,
    )  # fmt: skip
    y_ref, q, qd = sol.ys
    q_ref = jax.vmap(lambda y: robot.coordinates(y, path.heading(y[0])))(y_ref)
    p_E = jax.vmap(lambda q: robot.points(q)["E"])(q)
    p_E_ref = jax.vmap(lambda q: robot.points(q)["E"])(q_ref)
    residual = jax.vmap(lambda q, qd: jnp.max(jnp.abs(robot.constraints(q) @ qd)))(q, qd)
    floats = dict(
        t=t, q=q, qd=qd, p_E=p_E, p_E_ref=p_E_ref,
        drift=jnp.linalg.norm(p_E - p_E_ref, axis=1), constraint_residual=residual,
    )  # fmt: skip
    finite = jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in floats.values()]))
    ok = (sol.result == dfx.RESULTS.successful) & finite
    floats = {k: jnp.where(ok, x, jnp.nan) for k, x in floats.items()}
    return ForwardRun(**floats, result=sol.result, num_steps=sol.stats["num_steps"], ok=ok)
