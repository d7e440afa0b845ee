r"""Envelopes over a sweep config's grid: ``nonholo envelope CONFIG --out DIR``.

The config is a sweep config (robot, scenario, sampling, solver, axes) plus an
``[envelope]`` table (sweeps/README.md):

    [envelope]
    speed = "profile.speed_scale"     # the speed parameter (the time-scaled family)
    lower = 0.05                      # search range of the speed scale
    upper = 5.0
    rtol = 1e-8                       # relative width of the final bracket
    max_iterations = 60               # Newton / bisection steps after the bracket
    derivatives = ["robot.mu", "path.segments.1.radius"]   # d v_star / d(parameter)

Each distinct geometry of the grid is solved once and all of its points are searched on it
together (`compute_envelopes`, `Layout`), from the closed form's envelope on the samples; the
derivatives by implicit differentiation at the root, in forward mode through the geometry
solve. Output: ``DIR/envelope.zarr``, an xarray Dataset with one dimension per axis (grid
mode) or a ``run`` dimension (zip, lhs).
"""

from __future__ import annotations

import math
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._analyses.envelope import ENVELOPE_STATUS, FOUND, MAX_ITERATIONS
from .._errors import ConfigError
from .._evaluation.runs import COMPONENTS
from .._model.params import SPEED_SCALE, apply, classify, current_value, units, validate_names

ENVELOPE_DEFAULTS = {"speed": SPEED_SCALE, "lower": 0.05, "upper": 5.0, "rtol": 1e-8,
                     "max_iterations": MAX_ITERATIONS, "derivatives": [], "fastest": False,
                     "fastest_points": 2001, "fastest_margin": 1e-3,
                     "fastest_scenarios": False, "fastest_motor_torque_limits": None,
                     "fastest_motor_speed_limits": None}  # fmt: skip


def envelope_options(plan) -> dict:
    """The ``[envelope]`` table with defaults, validated (`ConfigError` naming the key)."""
    src = f"config {plan.source}"
    if plan.envelope is None:
        raise ConfigError(f"invalid sweep {src}:\n  envelope: the table [envelope] is missing "
                          "(nonholo envelope needs it; see sweeps/README.md)")  # fmt: skip
    opts = {**ENVELOPE_DEFAULTS, **plan.envelope}

    def bad(key, msg):
        return ConfigError(f"invalid sweep {src}:\n  envelope.{key}: {msg}")

    if opts["speed"] != SPEED_SCALE:
        raise bad("speed", f"only {SPEED_SCALE!r} (the time-scaled family) is supported, got "
                  f"{opts['speed']!r}")  # fmt: skip
    for key in ("lower", "upper", "rtol"):
        v = opts[key]
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise bad(key, f"must be a number, got {v!r}")
    if not 0 < opts["lower"] < opts["upper"] <= 1e3:
        raise bad("lower", f"need 0 < lower < upper <= 1000, got lower = {opts['lower']}, "
                  f"upper = {opts['upper']}")  # fmt: skip
    if not 1e-14 <= opts["rtol"] <= 1e-2:
        raise bad("rtol", f"must lie in [1e-14, 1e-2], got {opts['rtol']}")
    it = opts["max_iterations"]
    if isinstance(it, bool) or not isinstance(it, int) or not 1 <= it <= 1000:
        raise bad("max_iterations", f"must be an integer in [1, 1000], got {it!r}")
    ders = opts["derivatives"]
    if not isinstance(ders, list) or not all(isinstance(d, str) for d in ders):
        raise bad("derivatives", f"must be a list of parameter names, got {ders!r}")
    try:
        validate_names(ders, plan.robot, plan.scenario)
    except ConfigError as e:
        raise bad("derivatives", str(e).split("\n")[-1].strip()) from None
    if SPEED_SCALE in ders:
        raise bad("derivatives", f"{SPEED_SCALE} is the searched speed itself")
    if any(a.param == SPEED_SCALE for a in plan.axes):
        raise bad("speed", f"{SPEED_SCALE} is searched: it cannot also be an axis")
    if not isinstance(opts["fastest"], bool):
        raise bad("fastest", f"must be true or false, got {opts['fastest']!r}")
    if not isinstance(opts["fastest_scenarios"], bool):
        raise bad("fastest_scenarios",
                  f"must be true or false, got {opts['fastest_scenarios']!r}")  # fmt: skip
    pts = opts["fastest_points"]
    if isinstance(pts, bool) or not isinstance(pts, int) or not 3 <= pts <= 200_001:
        raise bad("fastest_points", f"must be an integer in [3, 200001], got {pts!r}")
    mg = opts["fastest_margin"]
    if isinstance(mg, bool) or not isinstance(mg, int | float) or not 0 <= mg < 0.5:
        raise bad("fastest_margin", f"must be a number in [0, 0.5), got {mg!r}")
    for key, unit in (("fastest_motor_torque_limits", "N m"),
                      ("fastest_motor_speed_limits", "rad/s")):  # fmt: skip
        lim = opts[key]
        if lim is None:
            continue
        names = plan.robot.actuator_names
        number = lambda x: not isinstance(x, bool) and isinstance(x, int | float)  # noqa: E731
        ok = isinstance(lim, list) and len(lim) == len(names)
        ok = ok and all(number(x) and x > 0 for x in lim)
        if not ok:
            raise bad(key, f"must be {len(names)} numbers > 0 ({unit} at each motor; inf: "
                      f"none), one per actuator {list(names)}, got {lim!r}")  # fmt: skip
    return opts


def _label(name: str) -> str:
    return name.replace(".", "_")


def parameter_columns(plan, names) -> np.ndarray:
    """Each run's value of each named parameter, ``(num_runs, len(names))`` float64 (runs in
    C order of ``plan.shape``): an axis's value where the name is an axis, else the base
    robot's or scenario's (`nonholo.params.current_value`)."""
    values = plan.run_values() if plan.axes else {}
    cols = [
        values[n]
        if n in values
        else np.full(plan.num_runs, current_value(plan.robot, plan.scenario, n))
        for n in names
    ]
    return np.stack(cols, -1) if cols else np.zeros((plan.num_runs, 0))  # fmt: skip


#: Most points (runs of one geometry) evaluated in one call: a call's batch of searches.
POINTS_PER_CALL = 64


class Layout:
    """How `compute_envelopes` factors a config's runs. Each run's parameters split three
    ways (`nonholo.params.classify`):

    - outer: the geometry and profile parameters (axes, and differentiated parameters that
      are not axes). Runs of the same outer values share one geometry solve and one
      `SpeedFamily`; these are set on the host (`nonholo.params.apply`), and the programs
      take the robot, the path's table and the profile as arrays;
    - inner: the dynamic parameters (axes and differentiated ones), set in the program, one
      row per point;
    - mu: each point's friction coefficient (an axis's, else the base robot's).

    A group's points are evaluated `points` at a time, a power of two up to
    `POINTS_PER_CALL` (the last block padded with copies of its last point)."""

    def __init__(self, plan, opts):
        robot = plan.robot
        values = plan.run_values() if plan.axes else {}
        R = plan.num_runs
        ders = list(opts["derivatives"])
        axis_names = [a.param for a in plan.axes]
        names = axis_names + [d for d in ders if d not in axis_names]
        kind = {n: classify(n, robot) for n in names}
        self.outer = [n for n in names if kind[n] in ("geometry", "profile")]
        self.inner = [n for n in names if kind[n] == "dynamics"]
        self.derivatives = ders
        cols = parameter_columns(plan, names)  # (R, len(names))
        col = {n: cols[:, i] for i, n in enumerate(names)}
        outer = np.stack([col[n] for n in self.outer], -1) if self.outer else np.zeros((R, 0))
        self.inner_values = (np.stack([col[n] for n in self.inner], -1) if self.inner
                             else np.zeros((R, 0)))  # fmt: skip
        self.mu = col["robot.mu"] if "robot.mu" in col else np.full(R, float(robot.mu))
        # runs of equal outer values share a geometry (grid or not)
        self.outer_values, self.group = np.unique(outer, axis=0, return_inverse=True)
        self.group = self.group.reshape(-1)
        self.members = [np.flatnonzero(self.group == g) for g in range(len(self.outer_values))]
        # a power of two (at most POINTS_PER_CALL): configs of similar sizes share programs
        most = max(len(m) for m in self.members)
        self.points = min(POINTS_PER_CALL, 1 << (most - 1).bit_length())
        self.blocks = [(g, m[i : i + self.points]) for g, m in enumerate(self.members)
                       for i in range(0, len(m), self.points)]  # fmt: skip
        self.num_runs = R


def _float_leaves(leaves):
    return [i for i, x in enumerate(leaves) if jnp.issubdtype(x.dtype, jnp.inexact)]


def compute_envelopes(plan, opts, *, progress=None, info: dict | None = None):
    """Envelopes of every run of ``plan``: a dict of numpy arrays over runs (C order of
    ``plan.shape``) and the compile and compute seconds. ``info``, if given, receives the
    number of distinct geometries, the points per call and where each program came from
    (`programs.cached_program`).

    Each distinct geometry (`Layout`) is solved once, with its `SpeedFamily`; all of its runs
    (dynamic parameters, friction) are searched at once on top of it, each from the closed
    form's envelope on the samples (`nonholo.envelope.closed_form_envelope`), refined between
    samples by a few evaluations (`envelope_on_family`'s ``start``). The derivative columns
    are the implicit derivatives of the found roots, d v*/d theta = -(dm/d theta) / (dm/dc),
    by forward mode through the geometry solve, all columns of a block in one program. Both
    programs take every value as an input and are kept in the persistent cache
    (`programs.cached_program`)."""
    import diffrax as dfx

    from .._analyses.envelope import closed_form_start, envelope_on_family, limit_margin
    from .._evaluation.runs import run_scaled, speed_family
    from .._model.geometry import solve_path_geometry
    from .._model.scenario import Scenario
    from .programs import cached_program, compile_together, path_rows, program_key, structure_key

    lay = Layout(plan, opts)
    robot0, scenario0, settings = plan.robot, plan.scenario, plan.settings
    base = float(plan.duration if plan.duration is not None else scenario0.profile.duration)
    n = max(2, int(round(base / plan.dt)) + 1)
    rows = path_rows(len(scenario0.path.segments))
    ders = lay.derivatives
    P = lay.points

    def canonical(values):
        """A geometry's robot, path table and profile as array leaves (host side)."""
        robot, sc = apply(robot0, scenario0, dict(zip(lay.outer, values, strict=True)))
        tree = (robot, sc.path.table(rows), sc.profile)
        return jax.tree.leaves(eqx.filter(tree, eqx.is_array))

    arrays0, outer_static = eqx.partition(
        (robot0, scenario0.path.table(rows), scenario0.profile), eqx.is_array)  # fmt: skip
    outer_def = jax.tree.structure(arrays0)
    set_arrays, set_static = eqx.partition(settings, eqx.is_array)
    set_leaves, set_def = jax.tree.flatten(set_arrays)
    limits = [jnp.asarray(opts["lower"], float), jnp.asarray(opts["upper"], float),
              jnp.asarray(opts["rtol"], float), jnp.asarray(opts["max_iterations"])]  # fmt: skip

    def geometry_of(outer_leaves, settings_leaves, forward_mode=False):
        robot_g, table, profile = eqx.combine(jax.tree.unflatten(outer_def, outer_leaves),
                                              outer_static)  # fmt: skip
        st = eqx.combine(jax.tree.unflatten(set_def, settings_leaves), set_static)
        if forward_mode:  # forward-mode autodiff through the solve (`SolverSettings`)
            st = eqx.tree_at(lambda s: s.adjoint, st, dfx.ForwardMode())
        sc = Scenario(table, profile)
        sigma_end = sc.profile.distance(sc.profile.duration) * (1.0 + 1e-12)
        geometry = solve_path_geometry(robot_g, sc.path, sigma_end, st)
        family = speed_family(robot_g, sc, geometry, jnp.linspace(0.0, sc.profile.duration, n))
        return robot_g, sc, geometry, family

    def at_point(robot_g, sc, ev, mu):
        robot, _ = apply(robot_g, sc, dict(zip(lay.inner, ev, strict=True)))
        return apply(robot, sc, {"robot.mu": mu})[0]

    def values_program(outer_leaves, ev, mu, settings_leaves, limits):
        lower, upper, rtol, max_it = limits
        robot_g, sc, geometry, family = geometry_of(outer_leaves, settings_leaves)
        v_peak = jnp.max(sc.profile.knots()[1])

        def point(ev, mu):
            robot = at_point(robot_g, sc, ev, mu)
            start = closed_form_start(robot, family, lower, upper)
            env = envelope_on_family(robot, sc, geometry, family, lower, upper, rtol,
                                     max_iterations=max_it, start=start,
                                     differentiable=False)  # fmt: skip
            s = env.run.summary
            b = jnp.argmax(s.peak_slip_ratio)
            return {
                "v_star": env.v_star,
                # the peak of the profile this point evaluates, played v_star times as fast
                "v_A_peak": env.v_star * v_peak,
                "status": env.status.astype(jnp.int8),
                "binding_wheel": b.astype(jnp.int8),
                "binding_component": s.peak_slip_component[b].astype(jnp.int8),
                "binding_s_E": s.peak_slip_s_E[b],
                "binding_time": s.peak_slip_time[b],
                "iterations": env.iterations.astype(jnp.int32),
                "binding_cause": env.binding_cause,
                "tip_margin": s.tip_margin,
            }

        return jax.vmap(point)(ev, mu)

    def derivative_program(outer_leaves, ev, mu, settings_leaves, c_star, tangents):
        """The implicit derivative of each point's root in each direction of ``tangents``
        (the outer leaves' float parts, the inner rows, mu; each (p, ...))."""
        fl = _float_leaves(outer_leaves)

        def margins(float_leaves, ev, mu, c):
            leaves = list(outer_leaves)
            for i, x in zip(fl, float_leaves, strict=True):
                leaves[i] = x
            robot_g, sc, geometry, family = geometry_of(leaves, settings_leaves, True)

            def point(ev, mu, c):
                robot = at_point(robot_g, sc, ev, mu)
                return limit_margin(run_scaled(robot, sc, geometry, family, c))

            return jax.vmap(point)(ev, mu, c)

        primal = ([outer_leaves[i] for i in fl], ev, mu, c_star)
        # the slope dm/dc first, then each direction: one derivative of the margins (and
        # one geometry solve with its tangent) in the program, run p + 1 times
        t_fl, t_ev, t_mu = tangents
        zero = lambda x: jnp.zeros((1,) + x.shape, x.dtype)
        directions = (
            [jnp.concatenate([zero(x), t]) for x, t in zip(primal[0], t_fl, strict=True)],
            jnp.concatenate([zero(ev), t_ev]),
            jnp.concatenate([zero(mu), t_mu]),
            jnp.concatenate([jnp.ones((1,) + c_star.shape), jnp.zeros((len(t_mu),) + c_star.shape)]),
        )
        dm = jax.lax.map(lambda t: jax.jvp(margins, primal, t)[1], directions)
        slope = jnp.where(dm[0] < 0, dm[0], -jnp.inf)
        return -dm[1:] / slope

    # the geometries' leaves, and their tangents in each outer derivative direction (host)
    G = len(lay.outer_values)
    gv = jnp.asarray(lay.outer_values, dtype=float)
    outer_leaves = [np.asarray(x) for x in jax.jit(jax.vmap(canonical))(gv)]
    fl = _float_leaves(outer_leaves)
    p = len(ders)
    t_outer = [np.zeros((G, p) + outer_leaves[i].shape[1:]) for i in fl]
    for j, d in enumerate(ders):
        if d in lay.outer:
            e = jnp.zeros(len(lay.outer)).at[lay.outer.index(d)].set(1.0)
            tan = jax.jit(jax.vmap(lambda v, e=e: jax.jvp(canonical, (v,), (e,))[1]))(gv)
            for k, i in enumerate(fl):
                t_outer[k][:, j] = np.asarray(tan[i])

    def block_inputs(g, idx):
        pad = np.concatenate([idx, np.full(P - len(idx), idx[-1])])
        leaves = [jnp.asarray(x[g]) for x in outer_leaves]
        return leaves, jnp.asarray(lay.inner_values[pad]), jnp.asarray(lay.mu[pad]), pad

    def tangents_of(g):
        t_ev = np.zeros((p, P, len(lay.inner)))
        t_mu = np.zeros((p, P))
        for j, d in enumerate(ders):
            if d in lay.inner:
                t_ev[j, :, lay.inner.index(d)] = 1.0
            if d == "robot.mu":
                t_mu[j] = 1.0
        return [jnp.asarray(t[g]) for t in t_outer], jnp.asarray(t_ev), jnp.asarray(t_mu)

    leaves0, ev0, mu0, _ = block_inputs(*lay.blocks[0])
    structure = structure_key((robot0, scenario0.path.table(rows), scenario0.profile, settings))
    static = repr((lay.inner, n, P))
    values_fn, source = cached_program(values_program, (leaves0, ev0, mu0, set_leaves, limits),
                                       program_key("envelope values", structure, static))  # fmt: skip
    if info is not None:
        info.update(geometries=G, points_per_call=P, values_program=source)
    calls = [(values_fn, (leaves0, ev0, mu0, set_leaves, limits))]
    if ders:
        derivative_args = (leaves0, ev0, mu0, set_leaves, jnp.ones(P), tangents_of(0))
        derivative_fn, source = cached_program(
            derivative_program, derivative_args,
            program_key("envelope derivatives", structure, static, f"p={p}"),
        )  # fmt: skip
        calls.append((derivative_fn, derivative_args))
        if info is not None:
            info["derivative_program"] = source
    # Both programs compiled at once (every block's inputs have these shapes: `block_inputs`);
    # the compile time reported is theirs and the first block's, as when a call compiled.
    start = time.perf_counter()
    values_fn, *rest = compile_together(calls)
    derivative_fn = rest[0] if rest else None

    results: dict[str, np.ndarray] = {}
    compile_s = None
    for g, idx in lay.blocks:
        leaves, ev, mu, _ = block_inputs(g, idx)
        out = {k: np.asarray(v) for k, v in values_fn(leaves, ev, mu, set_leaves, limits).items()}
        if derivative_fn is not None:
            root = out["status"] == FOUND
            c_star = jnp.asarray(np.where(root, out["v_star"], 1.0))
            dv = np.asarray(derivative_fn(leaves, ev, mu, set_leaves, c_star, tangents_of(g)))
            for j, name in enumerate(ders):  # a found root's derivative only (NaN else)
                out[f"d_v_star_d_{_label(name)}"] = np.where(root, dv[j], np.nan)
        if compile_s is None:
            compile_s = time.perf_counter() - start
        for k, v in out.items():
            if k not in results:
                results[k] = np.zeros((lay.num_runs,) + v.shape[1:], v.dtype)
            results[k][idx] = v[: len(idx)]
        if progress is not None:
            progress(len(idx))
    total = time.perf_counter() - start
    return results, compile_s, total - compile_s


def point_label(plan, r: int) -> str:
    """File name stem of run ``r``: its index and each axis's value."""
    values = plan.run_values() if plan.axes else {}
    parts = [f"{r:03d}"] + [f"{a.label}_{float(values[a.param][r]):.6g}" for a in plan.axes]
    return "_".join(parts)


def compute_fastest(plan, opts, out_dir, *, progress=None):
    """The fastest slip-safe profile (`nonholo.fastest.fastest_solution`) of every run of
    ``plan``, batched (`fastest_grid.solve_points`): returns the travel times (NaN where no
    profile exists), the profiles of the first runs (for the figure) and the reasons of the
    runs without one. With ``fastest_scenarios`` it also writes
    ``out_dir/fastest/<label>.toml`` (a scenario file that ``nonholo simulate`` runs) for each
    run that has a profile."""
    from .._analyses.fastest import FastestStatus, profile_of, scenario_toml
    from .fastest_grid import solve_points

    values = plan.run_values() if plan.axes else {}
    points = [{k: v[r] for k, v in values.items()} for r in range(plan.num_runs)]
    folder = out_dir / "fastest"
    if opts["fastest_scenarios"]:
        folder.mkdir(parents=True, exist_ok=True)
    times = np.full(plan.num_runs, np.nan)
    kept, failures = [], []
    for idx, sol, scenarios in solve_points(plan, points, opts["fastest_points"],
                                            opts["fastest_margin"],
                                            opts["fastest_motor_torque_limits"],
                                            opts["fastest_motor_speed_limits"]):  # fmt: skip
        for j, r in enumerate(idx):
            label = point_label(plan, r)
            status = int(sol.status[j])
            if status not in (FastestStatus.FOUND, FastestStatus.NOT_CONVERGED):
                failures.append(f"{label}: {FastestStatus.MESSAGES[status]}")
                continue
            fp = profile_of(jax.tree.map(lambda x, j=j: x[j], sol))
            times[r] = float(fp.travel_time)
            if opts["fastest_scenarios"]:
                head = (f"Fastest slip-safe profile of {plan.source}, run {label} (travel "
                        f"time {times[r]:.6g} s).\nRun it with: nonholo simulate --robot "
                        f"{plan.robot.kind} --scenario {label}.toml --out DIR")  # fmt: skip
                (folder / f"{label}.toml").write_text(scenario_toml(scenarios[j], fp,
                                                                    header=head))  # fmt: skip
            if len(kept) < 3:
                kept.append((label, fp))
        if progress is not None:
            progress(len(idx))
    return times, kept, failures


def envelope_dataset(plan, opts, results):
    """The labelled dataset of `compute_envelopes`' results."""
    import xarray as xr

    robot = plan.robot
    contacts = robot.wheel_contacts
    grid = plan.mode == "grid" and plan.axes
    dims = tuple(a.label for a in plan.axes) if grid else ("run",)
    shape = plan.shape if grid else (plan.num_runs,)
    coords = {}
    if grid:
        for a in plan.axes:
            coords[a.label] = (a.label, a.values, {"units": a.units, "long_name": a.param,
                                                   "parameter": a.param})  # fmt: skip
    else:
        for a in plan.axes:
            coords[a.label] = ("run", plan.run_values()[a.param], {
                "units": a.units, "long_name": a.param, "parameter": a.param})  # fmt: skip
    meta = {
        "v_star": ("1", "largest slip-safe speed scale c (profile played c times as fast)", {}),
        "v_A_peak": ("m/s", "peak speed of A at v_star", {}),
        "status": ("1", "envelope status", {"flag_values": list(range(len(ENVELOPE_STATUS))),
                                            "flag_meanings": " ".join(ENVELOPE_STATUS)}),
        "binding_wheel": ("1", "wheel whose slip ratio peaks highest at v_star", {
            "flag_values": list(range(len(contacts))), "flag_meanings": " ".join(contacts)}),
        "binding_component": ("1", "larger friction component there", {
            "flag_values": [0, 1], "flag_meanings": " ".join(COMPONENTS)}),
        "binding_s_E": ("m", "path position of E where the binding wheel peaks", {}),
        "binding_time": ("s", "time of that peak in the run at v_star", {}),
        "iterations": ("1", "Newton / bisection steps after the scan", {}),
        "binding_cause": ("1", "the limit reached at v_star", {
            "flag_values": [0, 1], "flag_meanings": "slip tip"}),
        "tip_margin": ("1", "smallest normal load / its static value at v_star", {}),
    }  # fmt: skip
    if "fastest_travel_time" in results:
        meta["fastest_travel_time"] = ("s", "travel time of the fastest slip-safe profile "
                                       "(rest to rest, E to the path's end)", {})  # fmt: skip
    for d in opts["derivatives"]:
        meta[f"d_v_star_d_{_label(d)}"] = (
            f"1/({units(d, robot, plan.scenario)})",
            f"d v_star / d {d}",
            {"parameter": d},
        )
    data = {}
    for k, (u, what, extra) in meta.items():
        data[k] = (dims, results[k].reshape(shape), {"units": u, "long_name": what, **extra})
    ds = xr.Dataset(data, coords=coords)
    from .._files.conventions import global_attrs

    title = f"nonholo speed envelopes: {plan.robot_kind} on {plan.scenario_name}"
    ds.attrs.update(global_attrs(title, "envelope"))
    ds.attrs.update({
        "config": plan.config_text, "config_sha256": plan.config_sha256,
        "envelope_speed": opts["speed"], "envelope_lower": opts["lower"],
        "envelope_upper": opts["upper"], "envelope_rtol": opts["rtol"],
        "envelope_fastest": int(opts["fastest"]),
    })  # fmt: skip
    return ds
