"""A stand-in sweep plan and evaluator with the interface of `nonholo._files.sweep_file` and
`nonholo._runners.compute`, computing a cheap closed form with numpy, so that the store, the
runner, the executors and the CLI are tested on their own.

Config files are a small TOML (unknown keys refused with `ConfigError`, like the real one):

    [sweep]
    mode = "grid"        # grid | zip | lhs (as zip: one value per run)
    chunk = 8
    [[axes]]
    param = "path.segments.1.radius"
    label = "R1"
    units = "m"
    kind = "geometry"
    values = [1.5, 2.0]  # or start / stop / num

Each `evaluate` sleeps ``$FAKE_SWEEP_SLEEP`` seconds (default 0; outside the config, so that
a slow and a fast run of one config have the same sha256), and each `compile` and `evaluate`
appends a line to the file named by ``$FAKE_SWEEP_LOG``.
Run as a script it is the ``nonholo`` command with this backend:
``python tests/sweep_fakes.py sweep cfg.toml --out OUT``.
"""

from __future__ import annotations

import hashlib
import os
import sys
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from nonholo._files.scenario_file import ConfigError

G = 9.81


@dataclass(frozen=True)
class Axis:
    param: str
    label: str
    values: np.ndarray
    units: str
    kind: str


@dataclass(frozen=True)
class VariableInfo:
    dtype: object
    units: str
    long_name: str
    attrs: dict = field(default_factory=dict)


@dataclass(frozen=True)
class FakePlan:
    config_text: str
    config_sha256: str
    source: Path
    mode: str
    axes: tuple
    chunk: int
    robot: object = None
    robot_kind: str = "fake_robot"
    scenario: object = None
    scenario_name: str = "fake"
    dt: float = 0.05
    duration: float | None = None
    settings: object = None
    series: tuple = ()
    series_runs: int = 0
    envelope: object = None

    @property
    def shape(self):
        if self.mode == "grid":
            return tuple(len(ax.values) for ax in self.axes)
        return (len(self.axes[0].values),)

    @property
    def num_runs(self):
        return int(np.prod(self.shape))

    @property
    def dims(self):
        return tuple(ax.label for ax in self.axes) if self.mode == "grid" else ("run",)

    def run_values(self):
        if self.mode == "grid":
            grids = np.meshgrid(*[ax.values for ax in self.axes], indexing="ij")
            return {ax.param: g.reshape(-1) for ax, g in zip(self.axes, grids, strict=True)}
        return {ax.param: np.asarray(ax.values) for ax in self.axes}


_SWEEP_KEYS = {"mode", "chunk"}
_AXIS_KEYS = {"param", "label", "units", "kind", "values", "start", "stop", "num"}


def load_plan(path) -> FakePlan:
    path = Path(path)
    text = path.read_text()
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: not valid TOML: {e}") from None
    for key in set(data) - {"sweep", "axes"}:
        raise ConfigError(f"{key}: unknown key")
    sweep = data.get("sweep", {})
    for key in set(sweep) - _SWEEP_KEYS:
        raise ConfigError(f"sweep.{key}: unknown key")
    mode = sweep.get("mode", "grid")
    if mode not in ("grid", "zip", "lhs"):  # lhs: values given per run, as zip
        raise ConfigError(f"sweep.mode: {mode!r}; accepted: grid, zip, lhs")
    chunk = sweep.get("chunk", 8)
    if not (isinstance(chunk, int) and chunk > 0):
        raise ConfigError(f"sweep.chunk must be a positive integer, got {chunk!r}")
    axes = []
    for k, ax in enumerate(data.get("axes", [])):
        for key in set(ax) - _AXIS_KEYS:
            raise ConfigError(f"axes.{k}.{key}: unknown key")
        if "values" in ax:
            values = np.asarray(ax["values"], dtype=float)
        else:
            values = np.linspace(ax["start"], ax["stop"], ax["num"])
        if values.size == 0 or not np.all(np.isfinite(values)):
            raise ConfigError(f"axes.{k}.values must be finite and not empty")
        param = ax["param"]
        axes.append(
            Axis(param, ax.get("label", param), values, ax.get("units", "1"), ax.get("kind", ""))
        )
    if not axes:
        raise ConfigError("axes: at least one axis")
    if mode != "grid" and len({len(a.values) for a in axes}) > 1:
        raise ConfigError("axes: zip axes must have equal lengths")
    return FakePlan(
        config_text=text,
        config_sha256=hashlib.sha256(text.encode()).hexdigest(),
        source=path,
        mode=mode,
        axes=tuple(axes),
        chunk=chunk,
    )


def _log(line: str) -> None:
    path = os.environ.get("FAKE_SWEEP_LOG")
    if path:
        with open(path, "a") as fh:
            fh.write(line + "\n")
            fh.flush()
            os.fsync(fh.fileno())


STATUS = {"flag_values": [0, 1, 2, 3], "flag_meanings": "ok infeasible solver_failed non_finite"}
WHEELS = {"flag_values": [0, 1, 2], "flag_meanings": "2 3 4"}


class FakeEvaluator:
    """Runs are cut into chunks of ``plan.chunk`` in an interleaved order (every third run),
    so that a chunk's runs are scattered over the grid, as a geometry-grouped order is."""

    variables = {
        "status": VariableInfo(np.int8, "1", "status of the run", STATUS),
        "slips": VariableInfo(np.bool_, "1", "a wheel exceeds mu N"),
        "peak_slip_ratio": VariableInfo(np.float64, "1", "peak |friction| / (mu N)"),
        "binding_wheel": VariableInfo(np.int8, "1", "wheel with the peak slip ratio", WHEELS),
        "peak_drive_motor_torque": VariableInfo(np.float64, "N m", "peak drive motor torque"),
        "num_steps": VariableInfo(np.int32, "1", "ODE steps"),
    }

    def __init__(self, plan: FakePlan):
        self.plan = plan
        n = plan.num_runs
        self._order = np.concatenate([np.arange(n)[k::3] for k in range(3)])
        self._chunk = plan.chunk
        self.num_chunks = -(-n // plan.chunk)
        geometry = [len(ax.values) for ax in plan.axes if ax.kind == "geometry"]
        self.num_geometries = int(np.prod(geometry)) if plan.mode == "grid" else n
        self.estimated_bytes = plan.chunk * 4096
        self.num_points = 1
        self.steps_per_solve, self.steps_from_path = 64, True

    def chunk_runs(self, i: int) -> np.ndarray:
        return self._order[i * self._chunk : (i + 1) * self._chunk]

    def compile(self, sharding=None) -> float:
        errors = sys.modules.get("equinox._errors")
        mode = getattr(errors, "EQX_ON_ERROR", None)
        devices = 1 if sharding is None else len(sharding.device_set)
        _log(
            f"compile pid={os.getpid()} eqx={mode} env={os.environ.get('EQX_ON_ERROR')} "
            f"devices={devices}"
        )
        return 0.01

    def evaluate(self, i: int, sharding=None) -> dict[str, np.ndarray]:
        time.sleep(float(os.environ.get("FAKE_SWEEP_SLEEP", "0")))
        runs = self.chunk_runs(i)
        values = {k: v[runs] for k, v in self.plan.run_values().items()}
        if sharding is not None:
            import jax
            import jax.numpy as jnp

            padded = np.zeros(self._chunk)
            padded[: len(runs)] = runs
            x = jax.device_put(padded, sharding)
            assert int(jnp.sum(x)) == int(runs.sum())
            _log(f"sharded {i} devices={len(sharding.device_set)}")
        _log(f"evaluate {i}")
        return fake_results(values, len(runs))


def fake_results(values: dict, n: int) -> dict[str, np.ndarray]:
    """The closed form: ratio = 26 (0.6 c)^2 / (mu g R), torque = 20 + 15 c^2 / R (N m);
    runs with R < 1.6 m and c > 1.9 are infeasible (NaN)."""

    def get(word, default):
        for k, v in values.items():
            if word in k:
                return np.asarray(v, dtype=float)
        return np.full(n, default)

    R, c, mu = get("radius", 2.0), get("speed_scale", 1.0), get("mu", 0.5)
    bad = (R < 1.6) & (c > 1.9)
    ratio = np.where(bad, np.nan, 26.0 * (0.6 * c) ** 2 / (mu * G * R))
    torque = np.where(bad, np.nan, 20.0 + 15.0 * c**2 / R)
    return {
        "status": np.where(bad, 1, 0).astype(np.int8),
        "slips": np.where(bad, False, ratio > 1.0),
        "peak_slip_ratio": ratio,
        "binding_wheel": np.where(c * R > 4.0, 2, 0).astype(np.int8),  # wheel "4" or "2"
        "peak_drive_motor_torque": torque,
        "num_steps": (100 + 10 * R).astype(np.int32),
    }


AXES = {
    "R1": ("path.segments.1.radius", "m", "geometry", [1.5, 2.0, 3.0, 4.0, 5.0]),
    "speed_scale": ("profile.speed_scale", "1", "profile", [0.5, 1.0, 1.5, 2.0]),
    "mu": ("robot.mu", "1", "limit", [0.3, 0.5, 0.7]),
}


def write_config(path, *, chunk: int = 4, mode: str = "grid", axes=None, extra: str = ""):
    """A fake sweep config (default: R1 x speed_scale x mu, 5 x 4 x 3 = 60 runs)."""
    axes = AXES if axes is None else axes
    lines = ["[sweep]", f'mode = "{mode}"', f"chunk = {chunk}"]
    for label, (param, units, kind, values) in axes.items():
        lines += ["[[axes]]", f'param = "{param}"', f'label = "{label}"', f'units = "{units}"']
        lines += [f'kind = "{kind}"', f"values = {list(map(float, values))}"]
    Path(path).write_text("\n".join(lines) + "\n" + extra)
    return Path(path)


def expected(plan) -> dict[str, np.ndarray]:
    """Every run's results at once, in the plan's shape (the in-memory reference)."""
    out = fake_results(plan.run_values(), plan.num_runs)
    return {k: v.reshape(plan.shape) for k, v in out.items()}


def backend():
    from nonholo._runners.executors import Backend

    return Backend(load=load_plan, evaluator=FakeEvaluator)


if __name__ == "__main__":
    import sweep_fakes  # this file under its module name, so that dask can ship its functions
    from nonholo import cli
    from nonholo._runners import executors

    executors.BACKEND = sweep_fakes.backend()
    cli.main()
