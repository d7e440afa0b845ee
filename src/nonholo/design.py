r"""A small gradient-based design optimisation on top of the differentiable run.

Design variables $\theta$ (dotted parameter names, `nonholo.sweep.params`), optimised in log
space, $u_j = \ln(\theta_j / \theta_{j,0})$, so that every variable stays positive and the
steps are relative. The problem:

$$ \min_\theta\; J(\theta) = T(\theta) / T(\theta_0)
   \quad\text{s.t.}\quad
   g_w(\theta) = \rho_w / \rho_{\max} - 1 \le 0 \;\;\text{(every wheel contact } w),\quad
   \tau_a / \tau_{\max} - 1 \le 0,\quad \omega_m / \omega_{\max} - 1 \le 0, $$

with $T$ the travel time, $\rho_w$ the peak slip ratio |friction| / (mu N) of wheel $w$
($\rho_{\max}$ = 0.9 by default: a 10% margin to slipping), $\tau_a$ the peak moment of each
limited motor (`Summary.peak_motor_torque`) and $\omega_m = i_N \max_k |\omega_{2,3}(t_k)|$
the largest drive motor speed over the grid samples (wheel speeds times the drive gear
ratio). Without the speed limit a larger gear ratio would lower the motor torque for free;
with it, torque and speed bound the design from both sides.

It is solved with a logarithmic barrier, $\Phi(u) = J - \mu_b \sum_i \ln(-g_i)$, minimised
by `optimistix.BFGS` (gradients by reverse mode through the whole run, the geometry ODE
solve included: the wheel radius, a track or a path radius change the geometry). The start
must be feasible; the barrier is $+\infty$ (NaN) outside, so the line search refuses any step
that would leave the feasible set, and the optimum keeps a margin of order $\mu_b$ to its
active constraints. (optimistix's quasi-Newton solvers differentiate by `jax.linearize`
and a transpose, autodiff_mode "bwd", which works through diffrax's checkpointed adjoint.)

The result is checked by a fresh `nonholo.evaluate.run` of the optimum (`check`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from .evaluate import run
from .geometry import SolverSettings
from .sensitivities import base_values, num_samples
from .sweep import params as P


@dataclasses.dataclass(frozen=True)
class DesignProblem:
    r"""The problem's data: the base robot and scenario, the design variables (dotted names),
    the limits, the sampling (``dt`` s over the profile's own duration) and the solver.

    - `slip_limit`: largest admissible peak slip ratio of every wheel contact (1);
    - `torque_limits`: ``motor series name -> limit`` (N m), e.g.
      ``{"drive_motor_torque": 4.5}`` (`Actuator.motor_series` of the robot);
    - `motor_speed_limit`: largest drive motor speed (rad/s), i_N times the largest wheel
      speed of `speed_wheels`; None: no limit;
    - `barrier`: the barrier weight $\mu_b$."""

    robot: object
    scenario: object
    params: tuple[str, ...]
    slip_limit: float
    torque_limits: Mapping[str, float]
    motor_speed_limit: float | None
    dt: float
    settings: SolverSettings
    speed_wheels: tuple[str, ...] = ("2", "3")
    barrier: float = 1e-2

    def __post_init__(self):
        P.validate_names(self.params, self.robot, self.scenario)
        motors = [a.motor_series for a in self.robot.actuators if a.motor_series]
        for name in self.torque_limits:
            if name not in motors:
                raise ValueError(f"torque_limits: unknown motor {name!r}; accepted: {motors}")
        for w in self.speed_wheels:
            if w not in self.robot.wheel_names:
                raise ValueError(f"speed_wheels: unknown wheel {w!r}; accepted: "
                                 f"{self.robot.wheel_names}")  # fmt: skip


def _num_samples(problem: DesignProblem) -> int:
    """Grid instants (host side): the base profile's duration over dt, plus one."""
    return num_samples(float(problem.scenario.profile.duration), problem.dt)


def _figures(problem: DesignProblem, theta, n: int):
    """Travel time (s) and the constraint values g (<= 0 feasible) at ``theta``, on ``n``
    instants over the run's own duration."""
    robot, scenario = P.apply(problem.robot, problem.scenario,
                              dict(zip(problem.params, theta, strict=True)))  # fmt: skip
    t = jnp.linspace(0.0, scenario.profile.duration, n)
    res = run(robot, scenario, t, problem.settings)
    s = res.summary
    g = [s.peak_slip_ratio / problem.slip_limit - 1.0]
    motors = [a.motor_series for a in robot.actuators]
    for name, limit in problem.torque_limits.items():
        g.append((s.peak_motor_torque[motors.index(name)] / limit - 1.0)[None])
    if problem.motor_speed_limit is not None:
        idx = jnp.asarray([robot.wheel_names.index(w) for w in problem.speed_wheels])
        omega = jnp.max(jnp.abs(res.motion.omega[: res.samples.num_grid][:, idx]))
        g.append((robot.i_N * omega / problem.motor_speed_limit - 1.0)[None])
    return s.travel_time, jnp.concatenate(g), s.ok


def constraint_names(problem: DesignProblem) -> list[str]:
    out = [f"peak_slip_ratio_{w} <= {problem.slip_limit:g}" for w in problem.robot.wheel_contacts]
    out += [f"peak_{m} <= {v:g} N m" for m, v in problem.torque_limits.items()]
    if problem.motor_speed_limit is not None:
        out.append(f"motor speed <= {problem.motor_speed_limit:g} rad/s")
    return out


class DesignResult(eqx.Module):
    """Start and optimum: variables, travel time, constraint values (<= 0 feasible), the
    number of BFGS steps and optimistix's verdict."""

    theta0: np.ndarray
    theta: np.ndarray
    travel_time0: float
    travel_time: float
    g0: np.ndarray
    g: np.ndarray
    num_steps: int
    result: str


def optimise(problem: DesignProblem, *, max_steps: int = 30, rtol: float = 1e-6,
             atol: float = 1e-6) -> DesignResult:  # fmt: skip
    """Minimise the travel time under the constraints (module docstring). The start (the
    base robot and scenario) must be feasible; raises `ValueError` if it is not."""
    theta0 = jnp.asarray(base_values(problem.robot, problem.scenario, problem.params))
    n = _num_samples(problem)
    figures = eqx.filter_jit(lambda th: _figures(problem, th, n))
    T0, g0, ok0 = figures(theta0)
    if not bool(ok0) or not bool(jnp.all(g0 < 0)):
        bad = [n for n, v in zip(constraint_names(problem), np.asarray(g0), strict=True)
               if not v < 0]  # fmt: skip
        raise ValueError(f"the start is not feasible (run ok: {bool(ok0)}); violated: {bad}")

    def objective(u, args):
        T, g, ok = _figures(problem, theta0 * jnp.exp(u), n)
        feasible = ok & jnp.all(g < 0)
        # Outside the feasible set (or for a failed run) the objective is +inf, so the line
        # search refuses the step; the log sees a safe value there, so that no NaN leaks
        # into the gradient of the branch that is taken.
        safe = jnp.where(feasible, g, -1.0)
        barrier = -problem.barrier * jnp.sum(jnp.log(-safe))
        return jnp.where(feasible, T / T0 + barrier, jnp.inf)

    solver = optx.BFGS(rtol=rtol, atol=atol)
    sol = eqx.filter_jit(
        lambda u0: optx.minimise(objective, solver, u0, max_steps=max_steps, throw=False,
                                 options={"autodiff_mode": "bwd"})  # fmt: skip
    )(jnp.zeros_like(theta0))
    theta = theta0 * jnp.exp(sol.value)
    T, g, _ = figures(theta)
    return DesignResult(
        theta0=np.asarray(theta0), theta=np.asarray(theta), travel_time0=float(T0),
        travel_time=float(T), g0=np.asarray(g0), g=np.asarray(g),
        num_steps=int(sol.stats["num_steps"]), result=str(sol.result),
    )  # fmt: skip


def check(problem: DesignProblem, theta: Sequence[float]) -> tuple[float, np.ndarray, bool]:
    """A fresh, independent evaluation of a design: `nonholo.evaluate.run` of the robot and
    scenario with ``theta`` applied (concrete values, checked by the models' constructors),
    returning (travel time, constraint values, run ok)."""
    values = {p: float(v) for p, v in zip(problem.params, theta, strict=True)}
    P.check_values(problem.robot, problem.scenario, values)
    n = _num_samples(problem)
    T, g, ok = jax.jit(lambda th: _figures(problem, th, n))(jnp.asarray(list(values.values())))
    return float(T), np.asarray(g), bool(ok)


__all__ = ["DesignProblem", "DesignResult", "check", "constraint_names", "optimise"]
