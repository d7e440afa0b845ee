r"""A small gradient-based design optimisation on top of the differentiable run.

Design variables $\theta$ (dotted parameter names, `nonholo.params`), optimised in log
space, $u_j = \ln(\theta_j / \theta_{j,0})$, so that every variable stays positive and the
steps are relative. The problem:

$$ \min_\theta\; J(\theta) = \frac{1}{K}\sum_{k=1}^{K} \frac{J_k(\theta)}{J_k(\theta_0)}
   \quad\text{s.t.}\quad
   g_w(\theta) = \rho_w / \rho_{\max} - 1 \le 0 \;\;\text{(every wheel contact } w),\quad
   \tau_a / \tau_{\max} - 1 \le 0,\quad \omega_m / \omega_{\max} - 1 \le 0,\quad
   \theta_{j,\min} \le \theta_j \le \theta_{j,\max}, $$

with $J_k$ the objective's metrics (`DesignProblem.objective`, names of
`nonholo.sensitivities.metric_names`: by default the travel time $T$; e.g. the RMS moments
of both wheel motors for the two-wheeled robot), each relative to its start value;
$\rho_w$ the peak slip ratio |friction| / (mu N) of wheel $w$ ($\rho_{\max}$ = 0.9 by
default: a 10% margin to slipping), $\tau_a$ the peak moment of each limited motor
(`Summary.peak_motor_torque`) and $\omega_m = \max_{j,k} |i_j\,\dot q_j(t_k)|$ the largest
drive motor speed over the grid samples: each drive actuator's coordinate rate times its gear
ratio (`DesignProblem.speed_motors`; the C80's one motor turns at $i_N \dot\psi$, the input of
its differential, the Pioneer's two at $i_N \dot\alpha_{2,3}$). Without the speed limit a
larger gear ratio would lower the motor torque for free;
with it, torque and speed bound the design from both sides.

It is solved with a logarithmic barrier, $\Phi(u) = J - \mu_b \sum_i \ln(-g_i)$, minimised
by `optimistix.BFGS`. The gradients come by forward mode through the whole run, the geometry
ODE solve included, by `diffrax.ForwardMode` (the wheel radius, a track or a path radius
change the geometry; a few design variables make forward mode the cheaper one): one
compiled program per problem structure returns the figures and their Jacobians
(`_figures_and_jacobian`), and the optimiser reads $\Phi$ and its gradient from it through a
host callback, so that its own loop is a small program (the whole run inside the optimiser's
loop compiled for a minute; this way the run compiles once, in about 25 s on 2 cores, for
the start, every step, the optimum and `check`). The start must be feasible; the barrier is
$+\infty$ outside, so the line search refuses any step that would leave the feasible set, and
the optimum keeps a margin of order $\mu_b$ to its active constraints.

The result is checked by a fresh `nonholo.run` of the optimum (`check`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from .._evaluation.runs import run
from .._model import params as P
from .._model.geometry import SolverSettings
from .sensitivities import base_values, jacobian, num_samples, settings_for, summary_metrics


class DesignProblem(eqx.Module):
    r"""The problem's data: the base robot and scenario, the design variables (dotted names),
    the limits, the sampling (``dt`` s over the profile's own duration) and the solver.

    - `slip_limit`: largest admissible peak slip ratio of every wheel contact (1);
    - `torque_limits`: ``motor series name -> limit`` (N m), e.g.
      ``{"drive_motor_torque": 4.5}`` (`Actuator.motor_series` of the robot);
    - `motor_speed_limit`: largest motor speed (rad/s) of the motors `speed_motors` (motor
      series names; default: every motor that drives the robot, i.e. whose actuator enters
      `AbstractRobot.drive_torque`): the gear ratio times the rate of the actuator's
      coordinate; None: no limit;
    - `objective`: metric names (`nonholo.sensitivities` summary metrics) whose mean, each
      over its start value, is minimised; default the travel time;
    - `bounds`: ``parameter -> (low, high)`` box bounds on design variables (each side may
      be None), enforced as constraints like the others;
    - `barrier`: the barrier weight $\mu_b$."""

    robot: object
    scenario: object
    params: tuple[str, ...] = eqx.field(static=True, converter=tuple)
    slip_limit: float = eqx.field(static=True)
    torque_limits: Mapping[str, float] = eqx.field(
        static=True, converter=lambda d: tuple((str(k), float(v)) for k, v in dict(d).items())
    )
    motor_speed_limit: float | None = eqx.field(static=True)
    dt: float = eqx.field(static=True)
    settings: SolverSettings
    speed_motors: tuple[str, ...] | None = eqx.field(
        static=True, default=None, converter=lambda x: None if x is None else tuple(x)
    )
    objective: tuple[str, ...] = eqx.field(static=True, default=("travel_time",),
                                           converter=tuple)  # fmt: skip
    bounds: Mapping[str, tuple[float | None, float | None]] = eqx.field(
        static=True,
        default=(),
        converter=lambda d: tuple((str(k), tuple(v)) for k, v in dict(d).items()),
    )
    barrier: float = eqx.field(static=True, default=1e-2)

    def __check_init__(self):
        P.validate_names(self.params, self.robot, self.scenario)
        table = summary_metrics(self.robot)
        if not self.objective:
            raise ValueError("objective: no metric named")
        for m in self.objective:
            if m not in table:
                raise ValueError(f"objective: unknown metric {m!r}; accepted: "
                                 f"{', '.join(table)}")  # fmt: skip
        for name, (low, high) in self.bounds:
            if name not in self.params:
                raise ValueError(f"bounds: {name!r} is not a design variable; variables: "
                                 f"{list(self.params)}")  # fmt: skip
            if low is not None and high is not None and not low < high:
                raise ValueError(f"bounds: {name} needs low < high, got ({low}, {high})")
        motors = [a.motor_series for a in self.robot.actuators if a.motor_series]
        for name, _ in self.torque_limits:
            if name not in motors:
                raise ValueError(f"torque_limits: unknown motor {name!r}; accepted: {motors}")
        for name in self.speed_motors or ():
            if name not in motors:
                raise ValueError(f"speed_motors: unknown motor {name!r}; accepted: {motors}")


def speed_actuators(robot, motors: Sequence[str] | None = None) -> list[int]:
    """Indices of the actuators whose motor speeds the speed limit bounds: those of the
    motor series ``motors``, or (None) every actuator with a motor of its own that enters
    the robot's drive moment (`AbstractRobot.drive_actuators`, read off `drive_torque`)."""
    if motors is not None:
        names = [a.motor_series for a in robot.actuators]
        return [names.index(m) for m in motors]
    return [j for j in robot.drive_actuators if robot.actuators[j].motor_series is not None]


def _num_samples(problem: DesignProblem) -> int:
    """Grid instants (host side): the base profile's duration over dt, plus one."""
    return num_samples(float(problem.scenario.profile.duration), problem.dt)


def _figures(problem: DesignProblem, theta, n: int):
    """The objective's metrics, the travel time (s) and the constraint values g (<= 0
    feasible) at ``theta``, on ``n`` instants over the run's own duration."""
    robot, scenario = P.apply(problem.robot, problem.scenario,
                              dict(zip(problem.params, theta, strict=True)))  # fmt: skip
    t = jnp.linspace(0.0, scenario.profile.duration, n)
    res = run(robot, scenario, t, problem.settings)
    s = res.summary
    g = [s.peak_slip_ratio / problem.slip_limit - 1.0]
    motors = [a.motor_series for a in robot.actuators]
    for name, limit in problem.torque_limits:
        g.append((s.peak_motor_torque[motors.index(name)] / limit - 1.0)[None])
    if problem.motor_speed_limit is not None:
        idx = jnp.asarray(speed_actuators(robot, problem.speed_motors))
        qd = res.motion.qd[: res.samples.num_grid]
        speeds = (qd @ robot.actuation()) * robot.gear_ratios()  # each motor (rad/s)
        omega = jnp.max(jnp.abs(speeds[:, idx]))
        g.append((omega / problem.motor_speed_limit - 1.0)[None])
    for name, (low, high) in problem.bounds:
        x = theta[problem.params.index(name)]
        if low is not None:
            g.append((1.0 - x / low)[None])
        if high is not None:
            g.append((x / high - 1.0)[None])
    table = summary_metrics(robot)
    J = jnp.stack([table[m][0](s) for m in problem.objective])
    return J, s.travel_time, jnp.concatenate(g), s.ok


def _forward(problem: DesignProblem) -> DesignProblem:
    """The problem with the geometry solved by `diffrax.ForwardMode` (forward-mode autodiff:
    a handful of design variables, one scalar objective)."""
    return eqx.tree_at(lambda p: p.settings, problem, settings_for(problem.settings, "forward"))


def constraint_names(problem: DesignProblem) -> list[str]:
    out = [f"peak_slip_ratio_{w} <= {problem.slip_limit:g}" for w in problem.robot.wheel_contacts]
    out += [f"peak_{m} <= {v:g} N m" for m, v in problem.torque_limits]
    if problem.motor_speed_limit is not None:
        out.append(f"motor speed <= {problem.motor_speed_limit:g} rad/s")
    for name, (low, high) in problem.bounds:
        unit = P.units(name, problem.robot, problem.scenario)
        if low is not None:
            out.append(f"{name} >= {low:g} {unit}")
        if high is not None:
            out.append(f"{name} <= {high:g} {unit}")
    return out


class DesignResult(eqx.Module):
    """Start and optimum: variables, the objective's metrics (`DesignProblem.objective`, in
    their units), the travel time, constraint values (<= 0 feasible), the number of BFGS
    steps and the verdict ("converged", "stopped after N steps" or "failed: ...")."""

    theta0: np.ndarray
    theta: np.ndarray
    objective0: np.ndarray
    objective: np.ndarray
    travel_time0: float
    travel_time: float
    g0: np.ndarray
    g: np.ndarray
    num_steps: int
    result: str


@eqx.filter_jit
def _figures_and_jacobian(problem: DesignProblem, theta0, u, n: int):
    """The figures at ``theta0 exp(u)`` and the Jacobians of the objective's metrics and of
    the constraints with respect to ``u`` (forward mode: one tangent per design variable,
    `nonholo.sensitivities.jacobian`). One compile per problem structure: it serves the
    start, every BFGS step, the optimum and `check`."""
    K = len(problem.objective)

    def f(u, geometry):
        J, T, g, ok = _figures(problem, theta0 * jnp.exp(u), n)
        return jnp.concatenate([J, g]), (T, ok)

    value, jac, (T, ok) = jacobian(f, u, None, "forward")
    return value[:K], T, value[K:], ok, jac[:K], jac[K:]


class _Barrier:
    """The barrier objective Phi(u) and its gradient, evaluated on the host from one call of
    the compiled `_figures_and_jacobian` (the last point is cached: BFGS asks for the value
    and the gradient at the same u)."""

    def __init__(self, problem: DesignProblem, theta0, n: int):
        self.problem, self.theta0, self.n = problem, theta0, n
        self._last: tuple[bytes, tuple] | None = None
        # The executable itself, not the jitted function: called from inside the optimiser's
        # callback, a jitted function was seen to trace and compile again (another 30 s).
        u0 = jnp.zeros(len(problem.params))
        self._compiled = _figures_and_jacobian.lower(problem, theta0, u0, n).compile()

    def figures(self, u):
        u = np.asarray(u, dtype=float)
        if self._last is None or self._last[0] != u.tobytes():
            out = self._compiled(self.problem, self.theta0, jnp.asarray(u), self.n)
            self._last = (u.tobytes(), tuple(np.asarray(x) for x in out))
        return self._last[1]

    def __call__(self, u):
        J, _, g, ok, dJ, dg = self.figures(u)
        if not (bool(ok) and np.all(g < 0)):
            # Outside the feasible set (or a failed run): +inf, so the line search refuses
            # the step; the gradient there is never used.
            return np.float64(np.inf), np.zeros_like(np.asarray(u, dtype=float))
        mu, J0 = self.problem.barrier, self.J0
        phi = np.mean(J / J0) - mu * np.sum(np.log(-g))
        grad = np.mean(dJ / J0[:, None], axis=0) - mu * np.sum(dg / g[:, None], axis=0)
        return np.float64(phi), grad


def _objective(barrier: _Barrier):
    """Phi as a JAX function for optimistix: its value and gradient come from the host
    (`jax.pure_callback`), its derivative is the gradient's dot product (a custom JVP)."""

    def host(u):
        return barrier(u)

    def call(u):
        shapes = (jax.ShapeDtypeStruct((), u.dtype), jax.ShapeDtypeStruct(u.shape, u.dtype))
        return jax.pure_callback(host, shapes, u, vmap_method="sequential")

    @jax.custom_jvp
    def phi(u):
        return call(u)[0]

    @phi.defjvp
    def phi_jvp(primals, tangents):
        (u,), (du,) = primals, tangents
        value, grad = call(u)
        return value, jnp.dot(grad, du)

    return lambda u, args: phi(u)


def _minimise(barrier: _Barrier, num: int, max_steps: int, rtol: float, atol: float):
    """BFGS from u = 0 on the host-evaluated barrier objective: the optimiser's own program
    is small (compiled per call in about a second); the run and its Jacobian are compiled
    once per problem structure (`_figures_and_jacobian`)."""
    solver = optx.BFGS(rtol=rtol, atol=atol)
    fn = _objective(barrier)
    solve = eqx.filter_jit(lambda y0: optx.minimise(fn, solver, y0, max_steps=max_steps,
                                                    throw=False))  # fmt: skip
    return solve(jnp.zeros(num))


def optimise(problem: DesignProblem, *, max_steps: int = 30, rtol: float = 1e-6,
             atol: float = 1e-6) -> DesignResult:  # fmt: skip
    """Minimise the objective under the constraints (module docstring). The start (the
    base robot and scenario) must be feasible; raises `ValueError` if it is not."""
    theta0 = jnp.asarray(base_values(problem.robot, problem.scenario, problem.params))
    n = _num_samples(problem)
    problem = _forward(problem)
    barrier = _Barrier(problem, theta0, n)
    J0, T0, g0, ok0, _, _ = barrier.figures(np.zeros(len(problem.params)))
    barrier.J0 = J0  # each metric of the objective relative to its start value
    if not bool(ok0) or not bool(jnp.all(g0 < 0)):
        bad = [n for n, v in zip(constraint_names(problem), np.asarray(g0), strict=True)
               if not v < 0]  # fmt: skip
        raise ValueError(f"the start is not feasible (run ok: {bool(ok0)}); violated: {bad}")

    sol = _minimise(barrier, len(problem.params), max_steps, rtol, atol)
    theta = theta0 * jnp.exp(sol.value)
    J, T, g, _, _, _ = barrier.figures(np.asarray(sol.value))
    return DesignResult(
        theta0=np.asarray(theta0), theta=np.asarray(theta), objective0=np.asarray(J0),
        objective=np.asarray(J), travel_time0=float(T0),
        travel_time=float(T), g0=np.asarray(g0), g=np.asarray(g),
        num_steps=int(sol.stats["num_steps"]),
        result="converged" if sol.result == optx.RESULTS.successful else (
            f"stopped after {max_steps} steps" if int(sol.stats["num_steps"]) >= max_steps
            else "failed: " + str(sol.result)),
    )  # fmt: skip


def check(problem: DesignProblem,
          theta: Sequence[float]) -> tuple[np.ndarray, float, np.ndarray, bool]:  # fmt: skip
    """A fresh evaluation of a design: `nonholo.run` of the robot and scenario
    with ``theta`` applied (concrete values, checked by the models' constructors), returning
    (objective metrics, travel time, constraint values, run ok)."""
    values = {p: float(v) for p, v in zip(problem.params, theta, strict=True)}
    P.check_values(problem.robot, problem.scenario, values)
    n = _num_samples(problem)
    theta = jnp.asarray(list(values.values()))
    J, T, g, ok, _, _ = _figures_and_jacobian(_forward(problem), theta, jnp.zeros_like(theta), n)
    return np.asarray(J), float(T), np.asarray(g), bool(ok)


# -- design for time ----------------------------------------------------------------------------
class TimeDesignResult(eqx.Module):
    """`optimise_travel_time`'s start and optimum: the design variables, the travel time T*
    of the fastest slip-safe profile (s) and its gradient dT*/dtheta there (s per unit of
    each variable), the steps taken, each step's (theta, T*) in `history`, and the verdict
    ("converged", "stopped after N steps")."""

    theta0: np.ndarray
    theta: np.ndarray
    travel_time0: float
    travel_time: float
    gradient: np.ndarray
    num_steps: int
    history: list
    result: str


def _time_program(robot, scenario, params, settings, n, margin, torque, speed):
    """theta -> (T*, dT*/dtheta, status): the fastest profile with ``theta`` applied, its
    derivatives in forward mode (one tangent per variable), compiled once."""
    from .._programs import path_rows
    from .fastest import fastest_solution

    rows = path_rows(len(scenario.path.segments))
    settings = settings_for(settings, "forward")
    torque = None if torque is None else jnp.asarray(torque, dtype=float)
    speed = None if speed is None else jnp.asarray(speed, dtype=float)

    def T(theta):
        r, sc = P.apply(robot, scenario, dict(zip(params, theta, strict=True)))
        sol = fastest_solution(r, type(sc)(sc.path.table(rows), sc.profile), settings, n,
                               jnp.asarray(margin), None, jnp.asarray(5.0), torque,
                               speed)  # fmt: skip
        return sol.travel_time, sol.status

    @jax.jit
    def program(theta):
        def column(e):
            (value, status), (tangent, _) = jax.jvp(T, (theta,), (e,))
            return value, tangent, status

        values, tangents, status = jax.lax.map(column, jnp.eye(theta.shape[0]))
        return values[0], tangents, status[0]

    return program


def optimise_travel_time(
    robot,
    scenario,
    params: Sequence[str],
    bounds: Mapping[str, tuple[float, float]],
    *,
    settings: SolverSettings,
    n: int = 401,
    margin: float = 1e-3,
    motor_torque_limits=None,
    motor_speed_limits=None,
    max_steps: int = 30,
    rtol: float = 1e-6,
) -> TimeDesignResult:
    r"""Design for time: the design variables ``params`` (dotted names) within ``bounds``
    (``name -> (low, high)``, each variable's, around its base value) that minimise the
    travel time T* of the fastest slip-safe profile along ``scenario``'s path
    (`nonholo.fastest.fastest_solution` on ``n`` knots, with ``margin`` and the motors'
    torque and speed limits, each per actuator in the order of ``robot.actuator_names``, N m
    and rad/s, inf for none). The limits live inside the search (every profile it returns
    keeps them), so the outer problem has box bounds only: projected gradient steps in
    $u = \ln(\theta/\theta_0)$ with Barzilai-Borwein step lengths and a backtracking line
    search, from the base values, until a step moves every variable by less than ``rtol``
    relative (or ``max_steps``). dT*/dtheta comes in forward mode through the search (its
    bisections' implicit derivatives, docs/models.md), one compiled program for the start,
    every step and the optimum. T* is piecewise smooth; the optimum is a local one."""
    params = tuple(params)
    P.validate_names(params, robot, scenario)
    theta0 = np.asarray(base_values(robot, scenario, params), dtype=float)
    missing = [p for p in params if p not in bounds]
    if missing:
        raise ValueError(f"bounds: every design variable needs (low, high); missing {missing}")
    extra = [p for p in bounds if p not in params]
    if extra:
        raise ValueError(f"bounds: {extra} are not design variables; variables: {list(params)}")
    lo, hi = np.empty(len(params)), np.empty(len(params))
    for j, p in enumerate(params):
        low, high = (float(x) for x in bounds[p])
        if not 0 < low <= theta0[j] <= high:
            raise ValueError(f"bounds: {p} needs 0 < low <= {theta0[j]:g} (its base value) "
                             f"<= high, got ({low:g}, {high:g})")  # fmt: skip
        lo[j], hi[j] = np.log(low / theta0[j]), np.log(high / theta0[j])
    program = _time_program(robot, scenario, params, settings, n, margin,
                            motor_torque_limits, motor_speed_limits)  # fmt: skip

    def evaluate(u):
        theta = theta0 * np.exp(u)
        T, dT, status = program(jnp.asarray(theta))
        T = float(T)
        if int(status) != 0 or not np.isfinite(T):
            return np.inf, np.zeros_like(u)
        return T, np.asarray(dT) * theta  # dT/du = theta dT/dtheta

    u = np.zeros(len(params))
    T0, g = evaluate(u)
    if not np.isfinite(T0):
        raise ValueError("no fastest profile at the base values (check the limits and mu)")
    T, history, step = T0, [(theta0.copy(), T0)], 0.1 / max(np.max(np.abs(g)), 1e-12)
    result = f"stopped after {max_steps} steps"
    prev = None
    for _ in range(max_steps):
        if prev is not None:  # Barzilai-Borwein: the secant's step length
            s, y = u - prev[0], g - prev[1]
            sy = float(s @ y)
            step = float(s @ s) / sy if sy > 0 else step
        t = step
        for _ in range(30):  # backtracking (Armijo) along the projected path
            trial = np.clip(u - t * g, lo, hi)
            T_new, g_new = evaluate(trial)
            if T_new <= T - 1e-4 * float(g @ (u - trial)):
                break
            t *= 0.5
        else:
            result = "converged"  # no descent along the projected gradient
            break
        prev = (u, g)
        moved = np.max(np.abs(trial - u))
        u, T, g = trial, T_new, g_new
        history.append((theta0 * np.exp(u), T))
        if moved < rtol:
            result = "converged"
            break
    theta = theta0 * np.exp(u)
    return TimeDesignResult(theta0=theta0, theta=theta, travel_time0=T0, travel_time=T,
                            gradient=g / theta, num_steps=len(history) - 1, history=history,
                            result=result)  # fmt: skip
