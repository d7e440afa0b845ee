r"""Design sensitivities: gradients and elasticities of a run's summary metrics, and Jacobians
of its time series, with respect to the dotted parameters of sweep configs.

For a metric $J(\theta)$ (a peak or RMS moment, the energy, a wheel's peak slip ratio, the
travel time; `metric_names`) and parameters $\theta_1, \dots, \theta_p$
(`nonholo.params`: ``robot.<field>``, ``path.segments.<i>.<field>``, ``profile.<field>``,
``profile.speed_scale``):

$$ g_j = \frac{\partial J}{\partial \theta_j}, \qquad
   \varepsilon_j = \frac{\partial \ln J}{\partial \ln \theta_j} = g_j\,\frac{\theta_j}{J}, $$

$g_j$ in units of J per unit of $\theta_j$; $\varepsilon_j$ dimensionless (a 1% change of
$\theta_j$ changes $J$ by about $\varepsilon_j$ %). A run is `nonholo.run` on
the sweep's sampling: $n = \max(2, \mathrm{round}(T_0 / dt) + 1)$ instants
$t = \mathrm{linspace}(0, T, n)$, $T$ the config's duration or else the run's own profile
duration (so $T$ moves with ``profile.speed_scale``, as in a sweep; `compute`).
Peaks are taken on the grid, the events and refined inside smooth pieces (`sampling`),
so their derivatives are those of a smooth maximum (the location drops out).

Which mode of automatic differentiation: forward mode (`jax.jacfwd`) costs one pass per
parameter, reverse mode (`jax.jacrev`) one per output. ``mode="auto"`` takes forward mode
when there are no more parameters than outputs (the usual table: a few parameters, many
metrics; always for a time series) and reverse mode otherwise. The kinematic ODE is solved by
diffrax, whose default adjoint (`RecursiveCheckpointAdjoint`) is reverse-only; forward mode
solves it with `diffrax.ForwardMode` instead (`SolverSettings.adjoint`, set here per mode).
Where no parameter changes the geometry (profile, dynamics and limit parameters only) the
geometry is solved once, outside the differentiated function, and the Jacobian is that of
`nonholo.run_on_geometry`. Both modes give the same numbers (to ~1e-10, tested).

The metric ``v_star`` is the slip-safe speed scale $c^*$ of `nonholo.envelope` (the largest
``profile.speed_scale`` of the run's profile at which no wheel slips or lifts; 1). It carries
its derivative by implicit differentiation at the root, $dc^*/d\theta = -(\partial m /
\partial\theta) / (\partial m / \partial c)$ (the search itself is not differentiated): in
forward mode on the geometry solved once, in reverse mode through the solve. NaN (value and
gradient) where there is no envelope speed in [0.05, 5] (it slips at the lower end or the path
is infeasible); where no wheel slips up to the upper end it is 5 with gradient 0.

The metric ``fastest_travel_time`` is the travel time $T^*$ (s) of the fastest slip-safe
profile along the run's path (`nonholo.fastest.fastest_solution` on 1001 knots, its
defaults otherwise), whatever the run's own profile is. Its bisections carry the implicit
derivatives of their roots as forward-mode tangents, so a table that asks for it is computed
in forward mode (``mode="reverse"`` is refused); NaN where no profile is found.
"""

from __future__ import annotations

import importlib
import math
from collections.abc import Callable, Sequence

import diffrax as dfx
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import xarray as xr

from .._errors import ConfigError
from .._evaluation import metrics as _metrics
from .._evaluation import runs as _runs
from .._evaluation.runs import STATUS, Summary, run_on_geometry
from .._model import params as P
from .._model.geometry import SolverSettings, solve_path_geometry

#: Metrics that are not in a run's `Summary`: ``name -> (module, function, units,
#: description)``. The function is called as ``fn(robot, scenario, t, settings, geometry)``
#: (``geometry``: the solved `Geometry`, or None to solve it) and returns a scalar.
EXTERNAL_METRICS = {
    "v_star": ("nonholo._analyses.envelope", "sensitivity_metric", "1",
               "slip-safe speed scale v* (largest profile.speed_scale at which no wheel slips "
               "or lifts)"),
    "fastest_travel_time": ("nonholo._analyses.fastest", "sensitivity_metric", "s",
                            "travel time T* of the fastest slip-safe profile along the path "
                            "(nonholo.fastest, 1001 knots)"),
}  # fmt: skip
#: Metrics whose derivatives exist in forward mode only (their searches carry implicit
#: derivatives as jvps inside loops that reverse mode cannot run through).
FORWARD_ONLY = frozenset({"fastest_travel_time"})


def summary_metrics(robot) -> dict[str, tuple[Callable[[Summary], jax.Array], str, str]]:
    """``name -> (extract from a Summary, units, description)``: the differentiable metrics of
    the robot's metric table (`metrics.summary_metrics`, as a sweep's result variables)."""
    return {name: (lambda s, m=m: m.extract(s, 1.0), m.units, m.long_name)
            for name, m in _metrics.summary_metrics(robot).items() if m.differentiable}  # fmt: skip


def metric_names(robot) -> tuple[str, ...]:
    """Every metric name for this robot (``v_star`` included: see `EXTERNAL_METRICS`)."""
    return (*summary_metrics(robot), *EXTERNAL_METRICS)


def metric_units(name: str, robot) -> str:
    if name in EXTERNAL_METRICS:
        return EXTERNAL_METRICS[name][2]
    return summary_metrics(robot)[name][1]


def _external(name: str):
    module, fn, _, _ = EXTERNAL_METRICS[name]
    return getattr(importlib.import_module(module), fn)


def validate(robot, scenario, metrics: Sequence[str], params: Sequence[str]) -> None:
    """Host side, before anything is compiled: `ConfigError` naming the first unknown metric
    or parameter, with the accepted names."""
    known = metric_names(robot)
    for m in metrics:
        if m not in known:
            raise ConfigError(
                f"unknown metric {m!r} for {robot.kind}; accepted: {', '.join(known)}"
            )
    if not params:
        raise ConfigError("no parameters to differentiate with respect to")
    if len(set(params)) != len(params):
        raise ConfigError(f"parameters repeated: {list(params)}")
    P.validate_names(params, robot, scenario)
    if not metrics:
        raise ConfigError("no metrics asked for")
    problem = robot.friction_cones_problem()
    if "fastest_travel_time" in metrics and problem is not None:
        raise ConfigError(f"metric 'fastest_travel_time': {problem}")


def base_values(robot, scenario, params: Sequence[str]) -> np.ndarray:
    """The current value of each parameter; ``profile.speed_scale`` is 1 (a new scale on top
    of the scenario's profile, as `nonholo.params.apply` wraps it)."""
    return np.asarray([P.current_value(robot, scenario, name) for name in params], dtype=float)


def num_samples(duration: float, dt: float) -> int:
    """Grid instants of a run: its base duration over dt, plus one (as a sweep)."""
    return max(2, int(round(duration / dt)) + 1)


def _grid(scenario, n: int, duration: float | None):
    T = scenario.profile.duration if duration is None else jnp.asarray(duration, dtype=float)
    return jnp.linspace(0.0, T, n)


def choose_mode(robot, params: Sequence[str], mode: str = "auto", num_outputs: int = 1) -> str:
    """``"forward"`` if there are no more parameters than outputs, else ``"reverse"`` (see
    above); ``"forward"`` or ``"reverse"`` as asked."""
    del robot
    if mode == "auto":
        return "forward" if len(params) <= num_outputs else "reverse"
    if mode not in ("forward", "reverse"):
        raise ValueError(f"mode must be auto, forward or reverse, got {mode!r}")
    return mode


def settings_for(settings: SolverSettings, mode: str) -> SolverSettings:
    """The solver settings with the adjoint that ``mode`` differentiates through."""
    adjoint = dfx.ForwardMode() if mode == "forward" else dfx.RecursiveCheckpointAdjoint()
    return eqx.tree_at(lambda s: s.adjoint, settings, adjoint)


def _geometry_params(robot, params) -> bool:
    return any(P.classify(p, robot) == "geometry" for p in params)


class _Problem(eqx.Module):
    """The differentiated function ``x -> outputs`` of one (robot, scenario, sampling)."""

    robot: object
    scenario: object
    settings: SolverSettings
    params: tuple[str, ...] = eqx.field(static=True)
    n: int = eqx.field(static=True)
    duration: float | None = eqx.field(static=True)

    def run(self, x, geometry=None):
        """The parameters applied, the grid, the run, and the geometry it was run on."""
        robot, scenario = P.apply(self.robot, self.scenario, dict(zip(self.params, x,
                                                                       strict=True)))  # fmt: skip
        t = _grid(scenario, self.n, self.duration)
        if geometry is None:
            geometry = solve_path_geometry(robot, scenario.path, scenario.profile.distance(t[-1]),
                                           self.settings)  # fmt: skip
        return robot, scenario, t, run_on_geometry(robot, scenario, geometry, t), geometry

    def geometry(self, x):
        robot, scenario = P.apply(self.robot, self.scenario, dict(zip(self.params, x,
                                                                       strict=True)))  # fmt: skip
        t = _grid(scenario, self.n, self.duration)
        sigma_end = scenario.profile.distance(t[-1])
        return jax.lax.stop_gradient(solve_path_geometry(robot, scenario.path, sigma_end,
                                                         self.settings))  # fmt: skip


def jacobian(f, x, geometry, mode: str):
    """Value, Jacobian in ``x`` and aux of ``f(x, geometry) -> (vector, aux)``, the run
    traced once. Forward mode takes one `jax.jvp` per parameter in a `jax.lax.map`
    (sequential), not `jax.jacfwd` (a vmap): batching the tangents would batch the
    envelope's search loops (such programs once hung XLA:CPU, a LAPACK deadlock since
    replaced by plain XLA operations), and the sequential map keeps the memory of one tangent."""
    fx = lambda x: f(x, geometry)
    if mode == "reverse":
        value, pullback, aux = jax.vjp(fx, x, has_aux=True)
        J = jax.vmap(lambda c: pullback(c)[0])(jnp.eye(value.shape[0], dtype=value.dtype))
        return value, J, aux

    def column(e):
        value, tangent, aux = jax.jvp(fx, (x,), (e,), has_aux=True)
        return value, tangent, aux

    values, tangents, aux = jax.lax.map(column, jnp.eye(x.shape[0], dtype=x.dtype))
    return values[0], tangents.T, jax.tree.map(lambda a: a[0], aux)


@eqx.filter_jit
def _metric_jacobian(problem: _Problem, x, metrics: tuple[str, ...], mode: str):
    table = summary_metrics(problem.robot)

    def f(x, geometry):
        robot, scenario, t, result, geo = problem.run(x, geometry)
        s = result.summary
        vals = []
        for m in metrics:
            if m in EXTERNAL_METRICS:
                fn = _external(m)
                vals.append(jnp.asarray(fn(robot, scenario, t, problem.settings, geo)))
            else:
                vals.append(jnp.asarray(table[m][0](s), dtype=float))
        return jnp.stack(vals), (s.status, s.ok)

    geometry = None if _geometry_params(problem.robot, problem.params) else problem.geometry(x)
    value, J, (status, ok) = jacobian(f, x, geometry, mode)
    return value, J, status, ok


def _kept_metric_jacobian(problem: _Problem, x, metrics: tuple[str, ...], mode: str):
    """`_metric_jacobian` as a program kept in the persistent cache folder
    (`programs.cached_program`): the robot's, scenario's and settings' numbers and ``x`` are
    its inputs, so the same question of another run of the same structure (other values,
    ``--set``) neither traces nor compiles."""
    from .._programs import cached_program, program_key, structure_key

    arrays, static = eqx.partition(problem, eqx.is_array)
    leaves, treedef = jax.tree.flatten(arrays)

    def program(leaves, x):
        pr = eqx.combine(jax.tree.unflatten(treedef, leaves), static)
        return _metric_jacobian(pr, x, metrics, mode)

    key = program_key("sensitivities", structure_key(problem), structure_key(x),
                      repr((problem.params, problem.n, problem.duration, metrics, mode)))  # fmt: skip
    cache = jax.config.jax_compilation_cache_dir
    if (key, cache) not in _KEPT:
        _KEPT[key, cache] = cached_program(program, (leaves, x), key)[0]
    return _KEPT[key, cache](leaves, x)


#: The sensitivity programs this process has built or read, by key and cache folder.
_KEPT: dict = {}


def sensitivities(
    robot,
    scenario,
    metrics: Sequence[str],
    params: Sequence[str],
    *,
    dt: float,
    settings: SolverSettings,
    duration: float | None = None,
    mode: str = "auto",
) -> xr.Dataset:
    r"""Value, gradient and elasticity of each metric with respect to each parameter, for
    one run of ``robot`` on ``scenario`` sampled at ``dt`` (s) over ``duration`` (s; None: the
    profile's own). Returns a dataset on dimensions ``metric`` and ``parameter``:

    - ``value`` (metric): the metric; ``parameter_value`` (parameter): $\theta_j$;
    - ``gradient`` (metric, parameter): $\partial J / \partial \theta_j$, its units per
      element in the coordinate ``gradient_units`` ("<metric units> / <parameter units>");
    - ``elasticity`` (metric, parameter): $\theta_j\,\partial J/\partial\theta_j / J$ (1;
      NaN where $J = 0$);
    - coordinates ``metric_units``, ``parameter_units``, ``kind`` (what each parameter
      changes); attributes ``robot``, ``status``, ``mode``, ``dt``, ``num_samples``.

    A run that fails (status other than ok) gives NaN values and gradients."""
    metrics, params = tuple(metrics), tuple(params)
    validate(robot, scenario, metrics, params)
    forward_only = sorted(FORWARD_ONLY.intersection(metrics))
    if forward_only and mode == "reverse":
        raise ConfigError(f"metric {forward_only[0]!r} differentiates in forward mode only; "
                          f"accepted modes for it: auto, forward")  # fmt: skip
    mode = "forward" if forward_only else choose_mode(robot, params, mode, len(metrics))
    x0 = base_values(robot, scenario, params)
    n = num_samples(duration if duration is not None else float(scenario.profile.duration), dt)
    problem = _Problem(robot, scenario, settings_for(settings, mode), params, n, duration)
    value, J, status, ok = _kept_metric_jacobian(problem, jnp.asarray(x0), metrics, mode)
    value, J = np.asarray(value), np.asarray(J)
    ok = bool(ok)
    if not ok:
        value, J = np.full_like(value, np.nan), np.full_like(J, np.nan)
    with np.errstate(divide="ignore", invalid="ignore"):
        elasticity = np.where(value[:, None] != 0, J * x0[None, :] / value[:, None], np.nan)
    m_units = [metric_units(m, robot) for m in metrics]
    p_units = [P.units(p, robot, scenario) for p in params]
    g_units = np.array([[f"{mu} / {pu}" for pu in p_units] for mu in m_units], dtype=object)
    ds = xr.Dataset(
        {
            "value": ("metric", value, {"long_name": "metric value", "units": "see metric_units"}),
            "parameter_value": ("parameter", x0, {"long_name": "parameter value",
                                                  "units": "see parameter_units"}),
            "gradient": (("metric", "parameter"), J, {
                "long_name": "d metric / d parameter", "units": "see gradient_units"}),
            "elasticity": (("metric", "parameter"), elasticity, {
                "long_name": "d ln(metric) / d ln(parameter)", "units": "1"}),
        },
        coords={
            "metric": list(metrics),
            "parameter": list(params),
            "metric_units": ("metric", m_units),
            "parameter_units": ("parameter", p_units),
            "gradient_units": (("metric", "parameter"), g_units.astype(str)),
            "kind": ("parameter", [P.classify(p, robot) for p in params]),
        },
        attrs={"robot": robot.kind, "status": STATUS[int(status)], "mode": mode,
               "dt": float(dt), "num_samples": n},
    )  # fmt: skip
    return ds


def default_params(plan) -> list[str]:
    """The parameters of a sweep plan: its axes' parameters, else a few design parameters of
    its robot (every kinematic field, then the gear ratios and the frame mass)."""
    if plan.axes:
        return [a.param for a in plan.axes]
    robot = plan.robot
    fields = [f"robot.{f}" for f in type(robot).kinematic_fields]
    extra = [f"robot.{f}" for f in ("m1", "i_N", "i_s", "M_o") if f in P.robot_fields(robot)]
    return fields + extra


def default_metrics(robot) -> list[str]:
    """Every summary metric of the robot (not the external ones)."""
    return list(summary_metrics(robot))


def from_plan(plan, metrics: Sequence[str] | None = None, params: Sequence[str] | None = None,
              mode: str = "auto") -> xr.Dataset:  # fmt: skip
    """`sensitivities` of a sweep plan's base run (its robot, scenario, dt, duration, solver);
    parameters default to the plan's axes (`default_params`), metrics to all of them."""
    metrics = list(metrics) if metrics else default_metrics(plan.robot)
    params = list(params) if params else default_params(plan)
    return sensitivities(plan.robot, plan.scenario, metrics, params, dt=plan.dt,
                         settings=plan.settings, duration=plan.duration, mode=mode)  # fmt: skip


# -- Jacobians of time series -------------------------------------------------------------------
@eqx.filter_jit
def _series_jacobian(problem: _Problem, x, series: str, mode: str):
    def f(x, geometry):
        _, _, t, result, _ = problem.run(x, geometry)
        motion, L = result.grid()
        table = {**motion.series(), **L.series()}
        return table[series][0], (t, result.summary.ok)

    geometry = None if _geometry_params(problem.robot, problem.params) else problem.geometry(x)
    value, J, (t, ok) = jacobian(f, x, geometry, mode)
    return t, value, J, ok


def series_names(robot, scenario) -> tuple[str, ...]:
    """The time-series names of a run (as ``timeseries.nc``), traced abstractly."""
    return _runs.series_names(robot)


def series_jacobian(
    robot,
    scenario,
    series: str,
    params: Sequence[str],
    *,
    dt: float,
    settings: SolverSettings,
    duration: float | None = None,
    mode: str = "auto",
) -> xr.DataArray:
    r"""$\partial y(t_k) / \partial \theta_j$ of one time series $y$ (e.g.
    ``drive_motor_torque``) on the grid $t_k$ (the sweep's sampling, as `sensitivities`), as
    a DataArray on dimensions ``t`` and ``parameter`` with the series itself as the
    coordinate ``value`` (t) and units per parameter in ``units`` ("<series> / <param>").
    Profile parameters move the samples in time with the run ($t_k = k T / (n - 1)$): the
    derivative is taken at fixed k. With ``duration`` given the grid stays put."""
    params = tuple(params)
    P.validate_names(params, robot, scenario)
    names = series_names(robot, scenario)
    if series not in names:
        raise ConfigError(f"unknown series {series!r} for {robot.kind}; accepted: "
                          f"{', '.join(names)}")  # fmt: skip
    base_T = float(scenario.profile.duration) if duration is None else duration
    n = num_samples(base_T, dt)
    mode = choose_mode(robot, params, mode, n)
    x0 = base_values(robot, scenario, params)
    problem = _Problem(robot, scenario, settings_for(settings, mode), params, n, duration)
    t, value, J, ok = _series_jacobian(problem, jnp.asarray(x0), series, mode)
    J = np.asarray(J)
    if not bool(ok):
        J = np.full_like(J, np.nan)
    p_units = [P.units(p, robot, scenario) for p in params]
    return xr.DataArray(
        J, dims=("t", "parameter"),
        coords={"t": ("t", np.asarray(t), {"units": "s"}), "parameter": list(params),
                "value": ("t", np.asarray(value)), "parameter_units": ("parameter", p_units),
                "parameter_value": ("parameter", x0)},
        name=f"d_{series}", attrs={"long_name": f"d {series} / d parameter", "mode": mode},
    )  # fmt: skip


# -- printing -------------------------------------------------------------------------------------
def table_rows(ds: xr.Dataset) -> list[list[str]]:
    """One row per (metric, parameter): metric, value, units, parameter, its value, units,
    gradient, elasticity (formatted to 4 significant digits)."""
    fmt = lambda x: "nan" if not math.isfinite(x) else f"{x:.4g}"
    rows = []
    for m in ds.metric.values:
        for p in ds.parameter.values:
            rows.append([
                str(m), fmt(float(ds.value.sel(metric=m))),
                str(ds.metric_units.sel(metric=m).item()),
                str(p), fmt(float(ds.parameter_value.sel(parameter=p))),
                fmt(float(ds.gradient.sel(metric=m, parameter=p))),
                str(ds.gradient_units.sel(metric=m, parameter=p).item()),
                fmt(float(ds.elasticity.sel(metric=m, parameter=p))),
            ])  # fmt: skip
    return rows


TABLE_COLUMNS = ("metric", "value", "units", "parameter", "theta", "gradient", "gradient units",
                 "elasticity")  # fmt: skip
