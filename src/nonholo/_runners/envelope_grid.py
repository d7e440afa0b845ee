r"""Envelopes over a sweep config's grid: ``nonholo envelope CONFIG --out DIR``.

The config is a sweep config (robot, scenario, sampling, solver, axes) plus an
``[envelope]`` table (sweeps/README.md):

    [envelope]
    speed = "profile.speed_scale"     # the speed parameter (the time-scaled family)
    lower = 0.05                      # search range of the speed scale
    upper = 5.0
    rtol = 1e-8                       # relative width of the final bracket
    max_iterations = 60               # Newton / bisection steps after the scan
    derivatives = ["robot.mu", "path.segments.1.radius"]   # d v_star / d(parameter)

Every grid point (run) gets its envelope (`nonholo.envelope.speed_envelope`: one geometry
solve, a scan and a safeguarded Newton search), one point per compiled call; the
derivatives by reverse-mode autodiff through the root (implicit differentiation). Output:
``DIR/envelope.zarr``, an xarray Dataset with one dimension per axis (grid mode) or a
``run`` dimension (zip, lhs).
"""

from __future__ import annotations

import math
import time

import jax
import jax.numpy as jnp
import numpy as np

from .._analyses.envelope import ENVELOPE_STATUS, FOUND, MAX_ITERATIONS, speed_envelope
from .._errors import ConfigError
from .._evaluation.runs import COMPONENTS
from .._model.params import SPEED_SCALE, apply, current_value, units, validate_names

ENVELOPE_DEFAULTS = {"speed": SPEED_SCALE, "lower": 0.05, "upper": 5.0, "rtol": 1e-8,
                     "max_iterations": MAX_ITERATIONS, "derivatives": [], "fastest": False,
                     "fastest_points": 2001, "fastest_margin": 1e-3}  # fmt: skip
#: Most grid points of a config with ``fastest = true`` (one profile search each).
FASTEST_MAX_RUNS = 64
#: Grid points per progress step (each point is its own compiled call).
CHUNK = 8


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
    if opts["fastest"] and plan.num_runs > FASTEST_MAX_RUNS:
        raise bad("fastest", f"true for at most {FASTEST_MAX_RUNS} grid points (one profile "
                  f"search each), the config has {plan.num_runs}")  # fmt: skip
    pts = opts["fastest_points"]
    if isinstance(pts, bool) or not isinstance(pts, int) or not 3 <= pts <= 200_001:
        raise bad("fastest_points", f"must be an integer in [3, 200001], got {pts!r}")
    mg = opts["fastest_margin"]
    if isinstance(mg, bool) or not isinstance(mg, int | float) or not 0 <= mg < 0.5:
        raise bad("fastest_margin", f"must be a number in [0, 0.5), got {mg!r}")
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


def compute_envelopes(plan, opts, *, progress=None):
    """Envelopes of every run of ``plan``: a dict of numpy arrays over runs (C order of
    ``plan.shape``) and the compile and compute seconds."""
    robot0, scenario0, settings = plan.robot, plan.scenario, plan.settings
    values = plan.run_values() if plan.axes else {}
    names = list(values)
    R = plan.num_runs
    cols = np.stack([values[k] for k in names], -1) if names else np.zeros((R, 0))
    ders = list(opts["derivatives"])
    base = float(plan.duration if plan.duration is not None else scenario0.profile.duration)
    n = max(2, int(round(base / plan.dt)) + 1)

    def evaluated(col, dvals):
        """The robot and scenario of one point: its axes' values, then the differentiated
        parameters' (the same numbers, as the gradient's inputs)."""
        robot, sc = apply(robot0, scenario0, dict(zip(names, col, strict=True)))
        if ders:
            robot, sc = apply(robot, sc, dict(zip(ders, dvals, strict=True)))
        return robot, sc

    def point(col, dvals):
        robot, sc = evaluated(col, dvals)
        t = jnp.linspace(0.0, sc.profile.duration, n)
        env = speed_envelope(
            robot,
            sc,
            settings,
            t,
            opts["lower"],
            opts["upper"],
            opts["rtol"],
            max_iterations=opts["max_iterations"],
        )
        return env

    def outputs(col, dvals):
        env = point(col, dvals)
        s = env.run.summary
        b = jnp.argmax(s.peak_slip_ratio)
        # the peak of the profile this point evaluates (its profile.* axes set), played
        # v_star times as fast: v_c = c v
        v_peak = jnp.max(evaluated(col, dvals)[1].profile.knots()[1])
        out = {
            "v_star": env.v_star,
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
        return out

    # One point per compiled call, values and derivatives compiled apart: programs with
    # several vmapped searches (batched while loops), or the search and the reverse pass
    # through it in one program, wedged XLA:CPU on a 2-core machine (every thread idle, for
    # good). A point costs ~16 ms (bench_envelope.py); the compile is shared by all points.
    values_fn = jax.jit(outputs)
    grad_fn = jax.jit(jax.grad(lambda col, d: point(col, d).v_star, argnums=1))

    def fn(cols, d):
        outs = []
        for col, dv in zip(cols, d, strict=True):
            out = values_fn(col, dv)
            if ders:
                grad = grad_fn(col, dv)
                for k, name in enumerate(ders):
                    out[f"d_v_star_d_{_label(name)}"] = grad[k]
            outs.append({k: np.asarray(v) for k, v in out.items()})
        return {k: np.stack([o[k] for o in outs]) for k in outs[0]}

    # each run's own value of every differentiated parameter (an axis's, else the base's)
    dcols = parameter_columns(plan, ders)
    size = min(CHUNK, R)
    chunks = math.ceil(R / size)
    results: dict[str, list] = {}
    compile_s = None
    start = time.perf_counter()
    for i in range(chunks):
        idx = np.arange(i * size, min((i + 1) * size, R))
        t0 = time.perf_counter()
        got = fn(jnp.asarray(cols[idx]), jnp.asarray(dcols[idx]))
        if compile_s is None:
            compile_s = time.perf_counter() - t0
        for k, v in got.items():
            results.setdefault(k, []).append(v)
        if progress is not None:
            progress(len(idx))
    total = time.perf_counter() - start
    out = {k: np.concatenate(v) for k, v in results.items()}
    for name in ders:  # a derivative of a found root only (`nonholo.envelope`: NaN else)
        key = f"d_v_star_d_{_label(name)}"
        out[key] = np.where(out["status"] == FOUND, out[key], np.nan)
    return out, compile_s, total - compile_s


def point_label(plan, r: int) -> str:
    """File name stem of run ``r``: its index and each axis's value."""
    values = plan.run_values() if plan.axes else {}
    parts = [f"{r:03d}"] + [f"{a.label}_{float(values[a.param][r]):.6g}" for a in plan.axes]
    return "_".join(parts)


def compute_fastest(plan, opts, out_dir, *, progress=None):
    """The fastest slip-safe profile (`nonholo.fastest.fastest_profile`) of every run of
    ``plan``: writes ``out_dir/fastest/<label>.toml`` (a scenario file that ``nonholo
    simulate`` runs) and returns the travel times (NaN where no profile exists, with the
    reason), and the profiles of the first runs (for the figure)."""
    from .._analyses.fastest import fastest_profile, scenario_toml

    values = plan.run_values() if plan.axes else {}
    folder = out_dir / "fastest"
    folder.mkdir(parents=True, exist_ok=True)
    times = np.full(plan.num_runs, np.nan)
    kept, failures = [], []
    for r in range(plan.num_runs):
        point = {k: jnp.asarray(v[r]) for k, v in values.items()}
        robot, sc = apply(plan.robot, plan.scenario, point)
        label = point_label(plan, r)
        try:
            fp = fastest_profile(robot, sc, plan.settings, n=opts["fastest_points"],
                                 margin=opts["fastest_margin"])  # fmt: skip
        except ValueError as e:
            failures.append(f"{label}: {e}")
        else:
            times[r] = float(fp.travel_time)
            head = (f"Fastest slip-safe profile of {plan.source}, run {label} "
                    f"(travel time {times[r]:.6g} s).\nRun it with: nonholo simulate --robot "
                    f"{plan.robot.kind} --scenario {label}.toml --out DIR")  # fmt: skip
            (folder / f"{label}.toml").write_text(scenario_toml(sc, fp, header=head))
            if len(kept) < 3:
                kept.append((label, fp))
        if progress is not None:
            progress(1)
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
