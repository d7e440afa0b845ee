r"""Sweep files (TOML): a base robot and scenario, the sampling and solver settings, and the
axes to sweep; loaded into a `SweepPlan` (host side, before anything is compiled).

    [robot]
    kind = "three_wheel"               # three_wheel | two_wheel
    preset = "robocar_c80"             # optional: the kind's preset
    overrides = { m1 = 900.0 }         # optional fixed parameter changes
    [scenario]
    preset = "paper"                   # or file = "scenarios/x.toml" (relative to this file),
                                       # or inline [scenario.path] and [scenario.profile]
    [sampling]
    dt = 0.05                          # s; duration (s) defaults to each run's profile
    [solver]
    rtol = 1e-8
    atol = 1e-8
    [sweep]
    mode = "grid"                      # grid (product) | zip (equal lengths) | lhs
    chunk = 4096                       # optional: at most this many runs per compiled batch
    [[axes]]
    param = "path.segments.1.radius"   # dotted parameter name (`nonholo.params`)
    label = "R1"                       # optional dimension name (default: param)
    start = 1.5                        # start/stop/num [spacing = "log"], or values = [...]
    stop = 5.0
    num = 25

A grid over axes $x^{(1)}, \dots, x^{(d)}$ of lengths $n_1, \dots, n_d$ has the runs
$(x^{(1)}_{i_1}, \dots, x^{(d)}_{i_d})$ in C order of the shape $(n_1, \dots, n_d)$; zip has the
$n$ runs $(x^{(1)}_i, \dots, x^{(d)}_i)$; a Latin hypercube (lhs) of $n$ samples puts
$u^{(j)}_i = (\pi_j(i) + U_{ij}) / n$ for a random permutation $\pi_j$ of $0..n-1$ and
$U_{ij} \sim U[0, 1)$ (numpy's PCG64 seeded with ``seed``), mapped to
$x = a + u (b - a)$ (linear) or $x = a (b / a)^u$ (log): one sample per stratum of each axis.

Every mistake is a `ConfigError` naming the key (``axes.1.num``, ``sweep.mode``) and the
accepted values; the format is documented key by key in sweeps/README.md.
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import math
import re
import tomllib
from pathlib import Path as FsPath
from typing import Annotated, Any, Literal

import numpy as np
import pydantic
from pydantic import ConfigDict, Field, field_validator
from pydantic_core import PydanticCustomError

from .._evaluation.runs import series_names
from .._model import params as P
from .._model.geometry import SolverSettings
from .._model.robots import ROBOTS, AbstractRobot
from .._model.scenario import Scenario, paper_scenario
from .scenario_file import (
    ConfigError,
    PathSpec,
    ProfileSpec,
    SpecModel,
    format_error,
    scenario_from_dict,
)

#: The most runs per compiled batch unless ``[sweep] chunk`` says otherwise: a cap, not a
#: width (the batches are as wide as the device's memory budget allows within it,
#: `nonholo._runners.compute.layout`; results do not depend on it).
DEFAULT_CHUNK = 4096
#: At most this many runs in one sweep.
MAX_RUNS = 100_000_000
#: At most this many samples per run (duration / dt), as for scenario files.
MAX_SAMPLES = 2_000_000
#: At most this many time-series runs kept (``[outputs] series_runs``) unless fewer runs.
DEFAULT_SERIES_RUNS = 10
#: Named scenarios for ``[scenario] preset``.
SCENARIOS = {"paper": paper_scenario}
#: Keys of the ``[envelope]`` table (finite numbers here; their ranges are checked by
#: ``envelope_grid.envelope_options`` when ``nonholo envelope`` reads them).
ENVELOPE_KEYS = (
    "speed",
    "lower",
    "upper",
    "rtol",
    "max_iterations",
    "derivatives",
    "fastest",
    "fastest_points",
    "fastest_margin",
    "fastest_scenarios",
    "fastest_motor_torque_limits",
    "fastest_motor_speed_limits",
)

_LABEL = re.compile(r"^[A-Za-z_][A-Za-z0-9_.]*$")


class _Strict(SpecModel):
    # TOML values are typed: a string where a number belongs ("0.05") or a boolean where a
    # count belongs is a mistake in the file, not something to coerce.
    model_config = ConfigDict(strict=True)


Count = Annotated[int, Field(ge=1, le=MAX_RUNS)]


class RobotSection(_Strict):
    kind: str
    preset: str | None = None
    overrides: dict[str, float] = {}

    @field_validator("kind")
    @classmethod
    def _known_kind(cls, v):
        if v not in ROBOTS:
            raise PydanticCustomError(
                "unknown_robot",
                # pydantic fills {name} with str(value) and knows no conversions (!r)
                "unknown robot {kind}; accepted: {accepted}",
                {"kind": repr(v), "accepted": ", ".join(sorted(ROBOTS))},
            )
        return v


class ScenarioSection(_Strict):
    preset: Literal["paper"] | None = None
    file: Annotated[str, Field(min_length=1)] | None = None
    path: PathSpec | None = None
    profile: ProfileSpec | None = None


class SamplingSection(_Strict):
    dt: Annotated[float, Field(gt=0, le=10)]
    duration: Annotated[float, Field(gt=0, le=1e6)] | None = None


class SolverSection(_Strict):
    rtol: Annotated[float, Field(gt=0, lt=1)]
    atol: Annotated[float, Field(gt=0, lt=1)]
    max_steps: Annotated[int, Field(ge=1, le=10_000_000)] | None = None


class SweepSection(_Strict):
    mode: Literal["grid", "zip", "lhs"] = "grid"
    samples: Count | None = None
    seed: Annotated[int, Field(ge=0, le=2**63 - 1)] | None = None
    chunk: Annotated[int, Field(ge=1, le=1_048_576)] | None = None


class AxisSection(_Strict):
    param: Annotated[str, Field(min_length=1)]
    label: str | None = None
    start: float | None = None
    stop: float | None = None
    num: Count | None = None
    spacing: Literal["linear", "log"] | None = None
    values: Annotated[list[float], Field(min_length=1, max_length=MAX_RUNS)] | None = None


class OutputsSection(_Strict):
    series: list[Annotated[str, Field(min_length=1)]] = []
    series_runs: Count | None = None
    fastest: bool = False
    fastest_points: Annotated[int, Field(ge=11, le=100_001)] | None = None
    # any TOML value: checked against the robot's actuators (`_motor_limits`)
    fastest_motor_torque_limits: Any = None
    fastest_motor_speed_limits: Any = None


class EnvelopeSection(_Strict):
    # Known keys only, any TOML value, finite numbers (ranges: `envelope_options`).
    speed: Any = None
    lower: Any = None
    upper: Any = None
    rtol: Any = None
    max_iterations: Any = None
    derivatives: Any = None
    fastest: Any = None
    fastest_points: Any = None
    fastest_margin: Any = None
    fastest_scenarios: Any = None
    fastest_motor_torque_limits: Any = None
    fastest_motor_speed_limits: Any = None


class SweepSpec(_Strict):
    robot: RobotSection
    scenario: ScenarioSection
    sampling: SamplingSection
    solver: SolverSection
    sweep: SweepSection = SweepSection()
    axes: list[AxisSection] = []
    outputs: OutputsSection = OutputsSection()
    envelope: EnvelopeSection | None = None


# -- the plan --------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True, eq=False)
class Axis:
    """One sweep axis: the parameter's dotted name, its dimension label, its values (float64,
    read-only; in grid mode the coordinate values of its dimension, in zip and lhs mode its
    value in each run), its units and its kind (``"geometry"``, ``"profile"``,
    ``"dynamics"`` or ``"limit"``)."""

    param: str
    label: str
    values: np.ndarray
    units: str
    kind: str


@dataclasses.dataclass(frozen=True, eq=False)
class SweepPlan:
    """A validated sweep: the base robot and scenario, sampling, solver settings and axes.

    - `config_text`, `config_sha256`: the file's text and the SHA-256 of its bytes.
    - `source`: where it came from (the file's path); `scenario_name`: ``"paper"``, the
      ``file`` as written, or ``"inline"``.
    - `dt` (s); `duration` (s): the sampled time of every run, or None: each run samples
      its own profile's duration (with ``profile.speed_scale`` = c, the base duration / c).
    - `mode`: ``"grid"``, ``"zip"`` or ``"lhs"``; `chunk`: the most runs per compiled batch
      (at most the number of runs; the batches' widths, `compute.layout`, may be smaller).
    - `series`: time-series names to keep for `series_runs` evenly spread runs (0: none).
    - `envelope`: the ``[envelope]`` table as given, or None.
    - `fastest`: whether each run gets the travel time of its fastest slip-safe profile
      (``[outputs] fastest``) on `fastest_points` uniform knots, under
      `fastest_motor_torque_limits` (N m) and `fastest_motor_speed_limits` (rad/s) at
      each motor (None: no limit; inf: none on that motor).

    With no axes the plan is one run of the base robot and scenario: ``shape == (1,)``,
    ``dims == ("run",)`` and `run_values` is empty.
    """

    config_text: str
    config_sha256: str
    source: str
    robot: AbstractRobot
    robot_kind: str
    scenario: Scenario
    scenario_name: str
    dt: float
    duration: float | None
    settings: SolverSettings
    mode: str
    axes: tuple[Axis, ...]
    chunk: int
    series: tuple[str, ...]
    series_runs: int
    envelope: dict | None
    fastest: bool = False
    fastest_points: int = 1001
    fastest_motor_torque_limits: tuple[float, ...] | None = None
    fastest_motor_speed_limits: tuple[float, ...] | None = None

    @property
    def shape(self) -> tuple[int, ...]:
        """Grid: one length per axis in config order; zip, lhs (and no axes): ``(runs,)``."""
        if not self.axes:
            return (1,)
        if self.mode == "grid":
            return tuple(len(a.values) for a in self.axes)
        return (len(self.axes[0].values),)

    @property
    def num_runs(self) -> int:
        return math.prod(self.shape)

    @property
    def dims(self) -> tuple[str, ...]:
        """Dimension names: the axis labels in grid mode, ``("run",)`` otherwise."""
        if self.mode == "grid" and self.axes:
            return tuple(a.label for a in self.axes)
        return ("run",)

    def run_values(self) -> dict[str, np.ndarray]:
        """Each axis's value in every run, ``param -> (num_runs,)`` float64, runs in C order
        of `shape`."""
        if self.mode != "grid" or not self.axes:
            return {a.param: a.values.copy() for a in self.axes}
        grids = np.meshgrid(*(a.values for a in self.axes), indexing="ij")
        return {a.param: g.reshape(-1) for a, g in zip(self.axes, grids, strict=True)}


# -- loading ---------------------------------------------------------------------------------
def _error(source: str, key: str, msg: str) -> ConfigError:
    return ConfigError(f"invalid sweep {source}:\n  {key}: {msg}")


def _finite(value, key: str, source: str) -> None:
    if isinstance(value, float) and not math.isfinite(value):
        raise _error(source, key, f"must be a finite number, got {value}")
    if isinstance(value, list):
        for i, v in enumerate(value):
            _finite(v, f"{key}.{i}", source)
    if isinstance(value, dict):
        for k, v in value.items():
            _finite(v, f"{key}.{k}", source)


def _build_robot(spec: RobotSection, source: str) -> AbstractRobot:
    builder = ROBOTS[spec.kind]
    accepted = P.robot_fields(builder())
    for k in spec.overrides:
        if k not in accepted:
            raise _error(
                source,
                f"robot.overrides.{k}",
                f"unknown parameter of {builder.__name__}; accepted: {', '.join(accepted)}",
            )
    if spec.preset is not None and spec.preset != builder.__name__:
        raise _error(
            source,
            "robot.preset",
            f"unknown preset {spec.preset!r} for {spec.kind}; accepted: {builder.__name__}",
        )
    try:
        return builder(**spec.overrides)
    except ValueError as err:
        raise _error(source, "robot.overrides", str(err)) from None


def _build_scenario(spec: ScenarioSection, raw: dict, source: str, base_dir: FsPath):
    given = [k for k in ("preset", "file") if getattr(spec, k) is not None]
    inline = [k for k in ("path", "profile") if getattr(spec, k) is not None]
    if len(given) + bool(inline) != 1:
        what = ", ".join(given + [f"[scenario.{k}]" for k in inline]) or "nothing"
        raise _error(
            source,
            "scenario",
            f'give exactly one of preset = "paper", file = "x.toml", or both '
            f"[scenario.path] and [scenario.profile]; got {what}",
        )
    if spec.preset is not None:
        return SCENARIOS[spec.preset](), spec.preset
    if spec.file is not None:
        path = base_dir / spec.file
        if not path.is_file():
            raise _error(source, "scenario.file", f"no such file {str(path)!r}")
        try:
            data = tomllib.loads(path.read_text())
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
            raise _error(source, "scenario.file", f"{path}: not valid TOML: {err}") from None
        try:
            return scenario_from_dict(data, str(path)).scenario, spec.file
        except ConfigError as err:
            raise _error(source, "scenario.file", str(err)) from None
    if len(inline) != 2:
        missing = "profile" if spec.path is not None else "path"
        raise _error(
            source,
            f"scenario.{missing}",
            "inline scenarios need [scenario.path] and [scenario.profile]",
        )
    data = {"path": raw["path"], "profile": raw["profile"]}
    try:
        return scenario_from_dict(data, f"{source} [scenario]").scenario, "inline"
    except ConfigError as err:
        raise _error(source, "scenario", str(err)) from None


def _axis_values(i: int, ax: AxisSection, mode: str, source: str) -> np.ndarray | None:
    """The values of a grid or zip axis; None for an lhs axis (drawn later)."""
    key = f"axes.{i}"
    ranged = [k for k in ("start", "stop", "num", "spacing") if getattr(ax, k) is not None]
    if ax.values is not None:
        if ranged:
            raise _error(
                source,
                f"{key}.values",
                f"give either values or start/stop/num, not both (also got {', '.join(ranged)})",
            )
        if mode == "lhs":
            raise _error(
                source,
                f"{key}.values",
                "lhs axes take start and stop (a range to sample), not values",
            )
        values = np.asarray(ax.values, dtype=float)
        if mode == "grid" and len(np.unique(values)) != len(values):
            raise _error(
                source, f"{key}.values", f"a grid axis needs distinct values, got {ax.values}"
            )
        return values
    for k in ("start", "stop"):
        if getattr(ax, k) is None:
            raise _error(
                source,
                f"{key}.{k}",
                "missing: give start, stop"
                + ("" if mode == "lhs" else ", num")
                + " or values = [...]",
            )
    start, stop = ax.start, ax.stop
    if ax.spacing == "log" and not (start > 0 and stop > 0):
        bad = "start" if not start > 0 else "stop"
        raise _error(
            source,
            f"{key}.{bad}",
            f"log spacing needs start > 0 and stop > 0, got start = {start:g}, stop = {stop:g}",
        )
    if mode == "lhs":
        if ax.num is not None:
            raise _error(
                source,
                f"{key}.num",
                "lhs axes take no num: [sweep] samples sets the number of runs",
            )
        if not stop > start:
            raise _error(source, f"{key}.stop", f"must be > start = {start:g}, got {stop:g}")
        return None
    if ax.num is None:
        raise _error(
            source, f"{key}.num", "missing: the number of values from start to stop (>= 1)"
        )
    if ax.num == 1 and stop != start:
        raise _error(
            source,
            f"{key}.stop",
            f"num = 1 needs stop == start = {start:g} (or use values = [x]), got {stop:g}",
        )
    if ax.num > 1 and not stop > start:
        raise _error(
            source,
            f"{key}.stop",
            f"must be > start = {start:g} (an axis of num = "
            f"{ax.num} values from start up to stop; a descending axis: values = "
            f"[...]), got {stop:g}",
        )
    if ax.spacing == "log":
        return np.geomspace(start, stop, ax.num)
    return np.linspace(start, stop, ax.num)


def _latin_hypercube(axes: list[AxisSection], n: int, seed: int) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    strata = rng.permuted(np.tile(np.arange(n), (len(axes), 1)), axis=1)
    u = (strata + rng.random((len(axes), n))) / n
    out = []
    for ax, uj in zip(axes, u, strict=True):
        if ax.spacing == "log":
            lo, hi = math.log(ax.start), math.log(ax.stop)
            out.append(np.exp(lo + uj * (hi - lo)))
        else:
            out.append(ax.start + uj * (ax.stop - ax.start))
    return out


def _check_admissible(robot, scenario, axes: list[Axis], mode: str, source: str) -> float:
    """Build the robot and scenario where a bad value is most likely and let the models'
    own checks speak: each axis alone at its extremes (the others at the base values), then
    every corner of the axes' box (grid: these are runs; lhs: the box it samples) or, for
    zip, the runs at each axis's extremes. Returns the longest profile duration among them
    (s), speed scale included."""
    longest = [float(scenario.profile.duration)]

    def check(values: dict, key: str):
        try:
            longest.append(P.check_values(robot, scenario, values))
        except ValueError as err:
            at = ", ".join(f"{k} = {v:g}" for k, v in values.items())
            raise _error(source, key, f"not admissible at {at}: {err}") from None

    for i, a in enumerate(axes):
        for v in dict.fromkeys((float(a.values.min()), float(a.values.max()))):
            check({a.param: v}, f"axes.{i}")
    if len(axes) >= 2 and mode == "zip":
        rows = {int(j) for a in axes for j in (np.argmin(a.values), np.argmax(a.values))}
        for j in sorted(rows):
            check({a.param: float(a.values[j]) for a in axes}, "axes")
    elif 2 <= len(axes) <= 6:  # 64 builds at most (about 10 ms each)
        extremes = [(float(a.values.min()), float(a.values.max())) for a in axes]
        for corner in itertools.product(*extremes):
            check({a.param: v for a, v in zip(axes, corner, strict=True)}, "axes")
    return max(longest)


def sweep_from_dict(
    data: dict,
    source: str = "<dict>",
    base_dir: str | FsPath | None = None,
    *,
    config_text: str | None = None,
    config_sha256: str | None = None,
) -> SweepPlan:
    """Validate a sweep config (the parsed TOML) and build its `SweepPlan`. ``base_dir``
    (default: the working directory) resolves ``[scenario] file``. Without ``config_text``
    the text is the data as canonical JSON (sorted keys), and the hash is that text's."""
    if config_text is None:
        config_text = json.dumps(data, sort_keys=True, indent=1)
    if config_sha256 is None:
        config_sha256 = hashlib.sha256(config_text.encode()).hexdigest()
    base_dir = FsPath.cwd() if base_dir is None else FsPath(base_dir)
    try:
        spec = SweepSpec.model_validate(data)
    except pydantic.ValidationError as err:
        msg = format_error(err, source).replace("invalid scenario", "invalid sweep", 1)
        raise ConfigError(msg) from None

    robot = _build_robot(spec.robot, source)
    scenario, scenario_name = _build_scenario(spec.scenario, data["scenario"], source, base_dir)

    mode = spec.sweep.mode
    if mode == "lhs":
        if spec.sweep.samples is None:
            raise _error(source, "sweep.samples", "lhs needs samples = N (the number of runs)")
        if not spec.axes:
            raise _error(source, "axes", "lhs needs at least one [[axes]] with start and stop")
    else:
        for k in ("samples", "seed"):
            if getattr(spec.sweep, k) is not None:
                raise _error(source, f"sweep.{k}", f'only with mode = "lhs" (mode is {mode!r})')

    # Names, labels, kinds.
    seen_params: dict[str, int] = {}
    seen_labels: dict[str, int] = {}
    for i, ax in enumerate(spec.axes):
        try:
            P.validate_names([ax.param], robot, scenario)
        except ConfigError as err:
            raise _error(source, f"axes.{i}.param", str(err)) from None
        if ax.param in seen_params:
            raise _error(
                source,
                f"axes.{i}.param",
                f"{ax.param!r} is already swept by axes.{seen_params[ax.param]}",
            )
        seen_params[ax.param] = i
        label = ax.param if ax.label is None else ax.label
        if not _LABEL.match(label) or label == "run":
            raise _error(
                source,
                f"axes.{i}.label",
                f"{label!r}: a label starts with a letter "
                "or _, then letters, digits, _ or . (and is not 'run')",
            )
        if label in seen_labels:
            raise _error(
                source,
                f"axes.{i}.label",
                f"duplicate label {label!r} (also axes.{seen_labels[label]})",
            )
        seen_labels[label] = i

    # Values.
    values = [_axis_values(i, ax, mode, source) for i, ax in enumerate(spec.axes)]
    if mode == "lhs":
        values = _latin_hypercube(spec.axes, spec.sweep.samples, spec.sweep.seed or 0)
    if mode == "zip" and values:
        n0 = len(values[0])
        for i, v in enumerate(values):
            if len(v) != n0:
                key = "values" if spec.axes[i].values is not None else "num"
                raise _error(
                    source,
                    f"axes.{i}.{key}",
                    f"zip axes need equal lengths: axes.0 has {n0} values, axes.{i} has {len(v)}",
                )
    axes = []
    for ax, v in zip(spec.axes, values, strict=True):
        v = np.array(v, dtype=np.float64)
        v.flags.writeable = False
        label = ax.param if ax.label is None else ax.label
        kind = P.classify(ax.param, robot)
        axes.append(Axis(ax.param, label, v, P.units(ax.param, robot, scenario), kind))
    num_runs = (
        math.prod(len(a.values) for a in axes)
        if mode == "grid"
        else (len(axes[0].values) if axes else 1)
    )
    if num_runs > MAX_RUNS:
        raise _error(source, "axes", f"{num_runs} runs; at most {MAX_RUNS}")
    longest = _check_admissible(robot, scenario, axes, mode, source)

    # Sampling and solver.
    # Without a duration each run samples its own profile (a speed scale c stretches it by
    # 1/c); the longest run (at the axes' extremes) has the most samples.
    dt, duration = spec.sampling.dt, spec.sampling.duration
    span = duration if duration is not None else longest
    shortest = duration if duration is not None else float(scenario.profile.duration)
    if dt > shortest:
        raise _error(source, "sampling.dt", f"must be <= the duration {shortest:g} s, got {dt:g}")
    if span / dt > MAX_SAMPLES:
        raise _error(
            source,
            "sampling.dt",
            f"{span / dt:.0f} samples in the longest run ({span:g} s) is too many; "
            f"at most {MAX_SAMPLES}",
        )
    solver = {"rtol": spec.solver.rtol, "atol": spec.solver.atol}
    if spec.solver.max_steps is not None:
        solver["max_steps"] = spec.solver.max_steps
    settings = SolverSettings(**solver)

    # Outputs.
    series = tuple(dict.fromkeys(spec.outputs.series))
    known = series_names(robot)
    for j, name in enumerate(spec.outputs.series):
        if name not in known:
            raise _error(
                source,
                f"outputs.series.{j}",
                f"unknown series {name!r} for {robot.kind}; accepted: {', '.join(known)}",
            )
    series_runs = spec.outputs.series_runs
    if series_runs is not None and not series:
        raise _error(source, "outputs.series_runs", "needs series = [...] (the names to keep)")
    if series_runs is not None and series_runs > num_runs:
        raise _error(
            source,
            "outputs.series_runs",
            f"must lie in [1, {num_runs}] (the number of runs), got {series_runs}",
        )
    if series_runs is None:
        series_runs = min(DEFAULT_SERIES_RUNS, num_runs) if series else 0

    fastest = spec.outputs.fastest
    if spec.outputs.fastest_points is not None and not fastest:
        raise _error(source, "outputs.fastest_points", "needs fastest = true")
    if fastest:
        # the base robot and each robot axis at its extremes (h_z > 0 may end the cones)
        robots = [robot] + [P.apply(robot, scenario, {ax.param: float(v)})[0]
                            for ax in axes if ax.param.startswith("robot.")
                            for v in (np.min(ax.values), np.max(ax.values))]  # fmt: skip
        for r in robots:
            if r.friction_cones_problem() is not None:
                raise _error(source, "outputs.fastest", r.friction_cones_problem())
    motor = {}
    for key, unit in (("fastest_motor_torque_limits", "N m"),
                      ("fastest_motor_speed_limits", "rad/s")):  # fmt: skip
        motor[key] = _motor_limits(getattr(spec.outputs, key), robot, fastest,
                                   f"outputs.{key}", unit, source)  # fmt: skip

    envelope = None
    if spec.envelope is not None:
        # finite numbers, except the motor limits' inf (no limit on that motor)
        limits = ("fastest_motor_torque_limits", "fastest_motor_speed_limits")
        _finite({k: v for k, v in data["envelope"].items() if k not in limits}, "envelope",
                source)  # fmt: skip
        for key in limits:
            for i, x in enumerate(data["envelope"].get(key) or []):
                if isinstance(x, float) and math.isnan(x):
                    raise _error(source, f"envelope.{key}.{i}", "must be a number, got nan")
        envelope = dict(data["envelope"])

    return SweepPlan(
        config_text=config_text,
        config_sha256=config_sha256,
        source=source,
        robot=robot,
        robot_kind=robot.kind,
        scenario=scenario,
        scenario_name=scenario_name,
        dt=float(dt),
        duration=None if duration is None else float(duration),
        settings=settings,
        mode=mode,
        axes=tuple(axes),
        chunk=min(spec.sweep.chunk or DEFAULT_CHUNK, num_runs),
        series=series,
        series_runs=series_runs,
        envelope=envelope,
        fastest=fastest,
        fastest_points=spec.outputs.fastest_points or 1001,
        **motor,
    )


def _motor_limits(value, robot, fastest: bool, key: str, unit: str, source: str):
    """``[outputs]``'s motor limits of the fastest profile: one number > 0 per actuator of
    ``robot`` (inf: none on that motor), as a tuple; None where not given."""
    if value is None:
        return None
    if not fastest:
        raise _error(source, key, "needs fastest = true")
    names = list(robot.actuator_names)
    number = lambda x: not isinstance(x, bool) and isinstance(x, int | float)  # noqa: E731
    ok = isinstance(value, list) and len(value) == len(names)
    ok = ok and all(number(x) and not math.isnan(x) and x > 0 for x in value)
    if not ok:
        raise _error(source, key, f"must be {len(names)} numbers > 0 ({unit} at each motor; "
                     f"inf: none), one per actuator {names}, got {value!r}")  # fmt: skip
    return tuple(float(x) for x in value)


def load_sweep(path: str | FsPath) -> SweepPlan:
    """Load and validate a sweep file; ``[scenario] file`` is relative to its folder."""
    path = FsPath(path)
    if not path.is_file():
        raise ConfigError(f"sweep config {str(path)!r}: no such file")
    raw = path.read_bytes()
    try:
        text = raw.decode("utf-8")
        data = tomllib.loads(text)
    except (UnicodeDecodeError, tomllib.TOMLDecodeError) as err:
        raise ConfigError(f"{path}: not valid TOML: {err}") from None
    return sweep_from_dict(
        data,
        str(path),
        path.parent,
        config_text=text,
        config_sha256=hashlib.sha256(raw).hexdigest(),
    )
