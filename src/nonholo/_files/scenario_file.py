"""Scenario files (TOML): the guide path, the speed profile and the sampling of a run.

Host-side only: validated with pydantic (finite numbers only, positive lengths, ...) before
anything is compiled. Errors name the offending key and the accepted range.

    [path]
    x0 = 0.0            # start of the path (m), optional
    y0 = 0.0
    heading0_deg = 0.0  # start heading (deg), optional
    segments = [
      { kind = "line", length = 1.75 },
      { kind = "arc", radius = 2.0, angle_deg = 90.0, turn = "left" },
      { kind = "clothoid", length = 1.0, kappa0 = 0.0, kappa1 = 0.5 },
      { kind = "bloss", length = 1.0, kappa0 = 0.5, kappa1 = 0.0 },  # curvature rate continuous
    ]

    [profile]           # either piecewise-linear knots of the speed of A ...
    kind = "knots"
    t = [0.0, 5.0, 40.0]   # s, >= 0, strictly increasing (speed held at v[0] before t[0])
    v = [0.0, 0.5, 0.5]    # m/s, >= 0
    # ... or a trapezoidal move:
    # kind = "trapezoid"; cruise_speed = 1.0; accel = 0.5; decel = 0.5; distance = 10.0

    [sampling]          # optional
    dt = 0.01           # s
    duration = 40.0     # s, default: the profile's duration
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path as FsPath
from typing import Annotated, Literal

import numpy as np
import pydantic
from pydantic import BaseModel, ConfigDict, Field, model_validator

from .._errors import ConfigError
from .._model.paths import Arc, Bloss, Clothoid, Line, Path
from .._model.profiles import KnotProfile, TrapezoidProfile
from .._model.scenario import Scenario, paper_scenario


class SpecModel(BaseModel):
    """Base of the file sections: unknown keys, nan and inf refused; frozen."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)


Positive = Annotated[float, Field(gt=0)]


class LineSpec(SpecModel):
    kind: Literal["line"]
    length: Positive


class ArcSpec(SpecModel):
    kind: Literal["arc"]
    radius: Positive
    angle_deg: Annotated[float, Field(gt=0, le=360)]
    turn: Literal["left", "right"]


class ClothoidSpec(SpecModel):
    kind: Literal["clothoid"]
    length: Positive
    kappa0: float
    kappa1: float


class BlossSpec(SpecModel):
    kind: Literal["bloss"]
    length: Positive
    kappa0: float
    kappa1: float


SegmentSpec = Annotated[LineSpec | ArcSpec | ClothoidSpec | BlossSpec, Field(discriminator="kind")]


class PathSpec(SpecModel):
    x0: float = 0.0
    y0: float = 0.0
    heading0_deg: float = 0.0
    segments: Annotated[list[SegmentSpec], Field(min_length=1)]

    def build(self) -> Path:
        segs = []
        for s in self.segments:
            if isinstance(s, LineSpec):
                segs.append(Line(s.length))
            elif isinstance(s, ArcSpec):
                segs.append(Arc(s.radius, math.radians(s.angle_deg), s.turn))
            elif isinstance(s, BlossSpec):
                segs.append(Bloss(s.length, s.kappa0, s.kappa1))
            else:
                segs.append(Clothoid(s.length, s.kappa0, s.kappa1))
        return Path(segs, self.x0, self.y0, math.radians(self.heading0_deg))


class KnotProfileSpec(SpecModel):
    """Speed knots of A: times ``t`` (s, >= 0, strictly increasing; time runs from 0 and the
    speed is held at ``v[0]`` before ``t[0]``) and speeds ``v`` (m/s, >= 0)."""

    kind: Literal["knots"]
    t: Annotated[list[Annotated[float, Field(ge=0)]], Field(min_length=2)]
    v: Annotated[list[Annotated[float, Field(ge=0)]], Field(min_length=2)]

    @model_validator(mode="after")
    def _check(self):
        if len(self.t) != len(self.v):
            raise ValueError(
                f"t and v must have the same length, got {len(self.t)} and {len(self.v)}"
            )
        if np.any(np.diff(self.t) <= 0):
            raise ValueError(f"t must be strictly increasing, got {self.t}")
        return self

    def build(self):
        return KnotProfile(self.t, self.v)


class TrapezoidProfileSpec(SpecModel):
    kind: Literal["trapezoid"]
    cruise_speed: Positive
    accel: Positive
    decel: Positive
    distance: Positive
    t_start: Annotated[float, Field(ge=0)] = 0.0
    dwell: Annotated[float, Field(ge=0)] = 0.0

    def build(self):
        return TrapezoidProfile(
            self.cruise_speed, self.accel, self.decel, self.distance, self.t_start, self.dwell
        )


ProfileSpec = Annotated[KnotProfileSpec | TrapezoidProfileSpec, Field(discriminator="kind")]


class SamplingSpec(SpecModel):
    dt: Annotated[float, Field(gt=0, le=10)] = 0.01
    duration: Annotated[float, Field(gt=0, le=1e6)] | None = None


class ScenarioSpec(SpecModel):
    path: PathSpec
    profile: ProfileSpec
    sampling: SamplingSpec = SamplingSpec()


def format_error(err: pydantic.ValidationError, source: str) -> str:
    """``invalid scenario SOURCE:`` and one ``  key: message`` line per error."""
    lines = [f"invalid scenario {source}:"]
    for e in err.errors():
        loc = ".".join(str(x) for x in e["loc"] if not str(x).startswith("function-"))
        lines.append(f"  {loc or '(top level)'}: {e['msg']}")
    return "\n".join(lines)


class LoadedScenario(BaseModel):
    """A scenario ready to run: the `Scenario` and its sample times."""

    model_config = ConfigDict(arbitrary_types_allowed=True)
    name: str
    scenario: Scenario
    t: np.ndarray


def _times(duration: float, dt: float) -> np.ndarray:
    n = int(round(duration / dt))
    if n > 2_000_000:
        raise ConfigError(f"sampling: {n} samples (duration / dt) is too many; at most 2000000")
    return np.linspace(0.0, n * dt, n + 1)


def scenario_from_dict(data: dict, source: str = "<dict>") -> LoadedScenario:
    try:
        spec = ScenarioSpec.model_validate(data)
    except pydantic.ValidationError as err:
        raise ConfigError(format_error(err, source)) from None
    try:
        sc = Scenario(spec.path.build(), spec.profile.build())
    except ValueError as err:
        raise ConfigError(f"invalid scenario {source}: {err}") from None
    duration = spec.sampling.duration or float(sc.profile.duration)
    return LoadedScenario(name=source, scenario=sc, t=_times(duration, spec.sampling.dt))


NAMED = ("paper",)


def load_scenario(name_or_file: str) -> LoadedScenario:
    """A named scenario (``"paper"``) or a scenario TOML file."""
    if name_or_file == "paper":
        return LoadedScenario(name="paper", scenario=paper_scenario(), t=_times(40.0, 0.01))
    path = FsPath(name_or_file)
    if not path.is_file():
        raise ConfigError(
            f"--scenario: {name_or_file!r} is neither a named scenario ({', '.join(NAMED)}) "
            "nor an existing TOML file"
        )
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{path}: not valid TOML: {err}") from None
    return scenario_from_dict(data, str(path))
