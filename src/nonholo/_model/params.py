r"""Sweep parameters: dotted names for the numbers of a robot and a scenario, what each one
changes, and a pure function that sets them.

A name addresses one array leaf (or one element of a vector leaf):

- ``robot.<field>``: any numeric field of the robot (``robot.mu``, ``robot.l``, ``robot.m1``);
- ``path.segments.<i>.<field>``: a field of segment ``i`` (0-based): `Line` ``length``;
  `Arc` ``radius``, ``angle`` (rad); `Clothoid` and `Bloss` ``length``, ``kappa0``, ``kappa1``;
- ``path.x0``, ``path.y0``, ``path.heading0``: the start of the path (m, m, rad);
- ``profile.<field>``: `TrapezoidProfile` ``cruise_speed``, ``accel``, ``decel``,
  ``distance``, ``t_start``, ``dwell``;
- ``profile.t.<k>``, ``profile.v.<k>``: knot ``k`` (0-based) of a `KnotProfile` (s, m/s);
- ``profile.speed_scale``: $c > 0$ for any profile, which becomes
  ``TimeScaledProfile(profile, c)``: $v_c(t) = c\,v(c t)$, the same distances in $1/c$ of
  the time.

(A trailing underscore of a field is dropped: `TrapezoidProfile.distance_` is
``profile.distance``.)

Every axis is of one of four kinds, by what it changes (DESIGN.md, factored evaluation):

- ``"geometry"``: ``path.*`` and the robot fields in ``type(robot).kinematic_fields``: the
  solution $y(\sigma)$ of the kinematic ODE in the distance travelled by A;
- ``"profile"``: ``profile.*``: the samples $\sigma(t_k)$, $v$, $a$ on the same geometry;
- ``"dynamics"``: every other robot field: the loads on the same motion;
- ``"limit"``: ``robot.mu``: only the limit $\mu N$.

`apply` is core (pure, jittable, vmappable: the values may be tracers); the rest is host code.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Mapping
from typing import Literal

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._checks import as_float
from .._errors import ConfigError
from .robots import AbstractRobot
from .scenario import Scenario

Kind = Literal["geometry", "profile", "dynamics", "limit"]

SPEED_SCALE = "profile.speed_scale"

#: Units of robot fields, by field name (both robots share the names and meanings).
_ROBOT_UNITS = {
    "l": "m", "h": "m", "h_z": "m", "l1": "m", "l2": "m", "k": "m", "r": "m", "r2": "m", "f": "m",
    "m1": "kg", "m2": "kg", "m4": "kg",
    "I_x2": "kg m^2", "I_x4": "kg m^2", "I_z1": "kg m^2", "I_z2": "kg m^2", "I_z4": "kg m^2",
    "M_o": "N m", "mu": "1", "i_N": "1", "i_s": "1", "g": "m/s^2", "sign_width": "rad/s",
}  # fmt: skip
_PATH_UNITS = {
    "length": "m", "radius": "m", "angle": "rad", "kappa0": "1/m", "kappa1": "1/m",
    "x0": "m", "y0": "m", "heading0": "rad",
}  # fmt: skip
_PROFILE_UNITS = {
    "cruise_speed": "m/s", "accel": "m/s^2", "decel": "m/s^2", "distance": "m",
    "t_start": "s", "dwell": "s", "t": "s", "v": "m/s", "speed_scale": "1",
}  # fmt: skip


# -- names ---------------------------------------------------------------------------------
def _leaves(module) -> dict[str, tuple[str, int | None]]:
    """Public names of the numeric leaves of one module: ``name -> (attribute, None)`` for a
    scalar, ``name.<k> -> (attribute, k)`` for each element of a vector. Structure (static
    fields, sub-modules, properties) is not a parameter."""
    out: dict[str, tuple[str, int | None]] = {}
    # In the order the class declares them (dataclasses puts inherited abstract fields first).
    declared = list(getattr(type(module), "__annotations__", {}))
    rank = lambda f: declared.index(f.name) if f.name in declared else len(declared)
    for f in sorted(dataclasses.fields(module), key=rank):
        if f.metadata.get("static", False) or f.name not in vars(module):
            continue  # static structure, or an abstract field provided as a property
        value = getattr(module, f.name)
        if not isinstance(value, jax.Array):
            continue
        public = f.name.rstrip("_")
        if value.ndim == 0:
            out[public] = (f.name, None)
        elif value.ndim == 1:
            for k in range(value.shape[0]):
                out[f"{public}.{k}"] = (f.name, k)
    return out


def _targets(robot: AbstractRobot, scenario: Scenario):
    """Every parameter: ``name -> (where, index)`` with ``where`` selecting the leaf from the
    pair ``(robot, scenario)`` (for `eqx.tree_at`). Reads structure only (types, numbers of
    segments and knots), so it works on traced modules too."""

    def attr_of(get, attr):
        return lambda rs: getattr(get(rs), attr)

    out = {}
    for name, (attr, k) in _leaves(robot).items():
        out[f"robot.{name}"] = (attr_of(lambda rs: rs[0], attr), k)
    path = scenario.path
    for i, seg in enumerate(getattr(path, "segments", ())):  # a `PathTable` has rows instead
        get_seg = lambda rs, i=i: rs[1].path.segments[i]
        for name, (attr, k) in _leaves(seg).items():
            out[f"path.segments.{i}.{name}"] = (attr_of(get_seg, attr), k)
    for name, (attr, k) in _leaves(path).items():
        out[f"path.{name}"] = (attr_of(lambda rs: rs[1].path, attr), k)
    for name, (attr, k) in _leaves(scenario.profile).items():
        out[f"profile.{name}"] = (attr_of(lambda rs: rs[1].profile, attr), k)
    return out


def parameter_names(robot: AbstractRobot, scenario: Scenario) -> tuple[str, ...]:
    """Every name a sweep axis may take for this robot and scenario."""
    return (*_targets(robot, scenario), SPEED_SCALE)


def robot_fields(robot: AbstractRobot) -> tuple[str, ...]:
    """The robot's numeric parameters (the names after ``robot.``), in the order its class
    declares them: what a sweep's ``[robot] overrides`` and ``nonholo simulate --set``
    accept."""
    return tuple(name for name, (_, k) in _leaves(robot).items() if k is None)


def current_value(robot: AbstractRobot, scenario: Scenario, name: str) -> float:
    """The value of parameter ``name`` in this robot and scenario: the number `apply` would
    replace (``profile.speed_scale``: 1, the profile as given). One lookup for every verb;
    an unknown name raises `ConfigError` with the accepted names for its prefix."""
    if name == SPEED_SCALE:
        return 1.0
    targets = _targets(robot, scenario)
    if name not in targets:
        raise ConfigError(_unknown(name, robot, scenario))
    where, k = targets[name]
    leaf = np.asarray(where((robot, scenario)), dtype=float)
    return float(leaf if k is None else leaf[k])


def _unknown(name: str, robot: AbstractRobot, scenario: Scenario) -> str:
    """Why ``name`` is not a parameter, with the accepted names under its longest known
    prefix."""
    names = parameter_names(robot, scenario)
    parts = name.split(".")
    for n in range(len(parts) - 1, 0, -1):
        prefix = ".".join(parts[:n]) + "."
        accepted = [x for x in names if x.startswith(prefix)]
        if accepted:
            return (
                f"unknown parameter {name!r}; accepted {prefix}* names for this robot "
                f"({robot.kind}) and scenario: {', '.join(accepted)}"
            )
    return (
        f"unknown parameter {name!r}; a parameter name starts with robot., path. or profile. "
        f"(e.g. {', '.join(names[:3])}, {SPEED_SCALE})"
    )


def validate_names(names: Iterable[str], robot: AbstractRobot, scenario: Scenario) -> None:
    """Raise `ConfigError` naming the first name that is not a parameter of this robot and
    scenario, with the accepted names for its prefix."""
    known = set(parameter_names(robot, scenario))
    for name in names:
        if name not in known:
            raise ConfigError(_unknown(name, robot, scenario))


# -- kinds and units -------------------------------------------------------------------------
def classify(name: str, robot: AbstractRobot) -> Kind:
    """What a parameter changes: ``"geometry"`` (``path.*`` and the robot's
    `kinematic_fields`), ``"profile"`` (``profile.*``), ``"limit"`` (``robot.mu``) or
    ``"dynamics"`` (every other robot field). Unknown robot fields raise `ConfigError`."""
    if name.startswith("path."):
        return "geometry"
    if name.startswith("profile."):
        return "profile"
    if name.startswith("robot."):
        field = name[len("robot.") :]
        if field not in _leaves(robot):
            accepted = ", ".join(f"robot.{x}" for x in _leaves(robot))
            raise ConfigError(
                f"unknown parameter {name!r}; accepted robot.* names for {robot.kind}: {accepted}"
            )
        if field == "mu":
            return "limit"
        return "geometry" if field in type(robot).kinematic_fields else "dynamics"
    raise ConfigError(
        f"unknown parameter {name!r}; a parameter name starts with robot., path. or profile."
    )


def units(name: str, robot: AbstractRobot, scenario: Scenario) -> str:
    """Units of a parameter (``"m"``, ``"rad"``, ``"kg"``, ``"kg m^2"``, ``"N m"``, ``"m/s"``,
    ``"m/s^2"``, ``"s"``, ``"1"``, ...); ``"1"`` for a name not in the tables."""
    parts = name.split(".")
    if parts[0] == "robot" and len(parts) == 2:
        return _ROBOT_UNITS.get(parts[1], "1")
    if parts[0] == "path":
        return _PATH_UNITS.get(parts[-1], "1")
    if parts[0] == "profile" and len(parts) >= 2:
        return _PROFILE_UNITS.get(parts[1], "1")
    return "1"


# -- setting values (core) -------------------------------------------------------------------
def apply(
    robot: AbstractRobot, scenario: Scenario, values: Mapping[str, jax.Array]
) -> tuple[AbstractRobot, Scenario]:
    """The robot and scenario with the named parameters set to ``values`` (one scalar per
    name; batch with `jax.vmap`).

    Pure and traceable: each value replaces its leaf through `eqx.tree_at` (an element of a
    knot vector through ``.at[k].set``), so values may be tracers and a compiled function of
    them never retraces when they change. ``profile.speed_scale`` is applied last: the
    (modified) profile is wrapped as ``TimeScaledProfile(profile, c)``. Nothing is validated
    here (that is done on the concrete values when the sweep is loaded); an unknown name or a
    value that is not a scalar is a structural mistake and raises `ValueError`."""
    targets = _targets(robot, scenario)
    pair = (robot, scenario)
    scale = None
    for name, value in values.items():
        value = as_float(value)
        if value.ndim != 0:
            raise ValueError(
                f"sweep parameter {name!r}: one scalar per run (batch with jax.vmap), got "
                f"shape {value.shape}"
            )
        if name == SPEED_SCALE:
            scale = value
            continue
        if name not in targets:
            raise ValueError(_unknown(name, robot, scenario))
        where, k = targets[name]
        if k is None:
            pair = eqx.tree_at(where, pair, value)
        else:
            pair = eqx.tree_at(where, pair, replace_fn=lambda x, k=k, v=value: x.at[k].set(v))
    robot, scenario = pair
    if scale is not None:
        from .profiles import TimeScaledProfile

        scaled = TimeScaledProfile(scenario.profile, scale)
        scenario = eqx.tree_at(lambda s: s.profile, scenario, scaled)
    return robot, scenario


# -- host-side admissibility check -------------------------------------------------------------
def _recheck(tree) -> None:
    """Run the construction checks (`__check_init__`, most derived class first, as equinox
    does) of every module in ``tree``: `eqx.tree_at` bypasses them."""
    if isinstance(tree, eqx.Module):
        for f in dataclasses.fields(tree):
            if f.name in vars(tree):
                _recheck(getattr(tree, f.name))
        for cls in type(tree).__mro__:
            check = cls.__dict__.get("__check_init__")
            if check is not None:
                check(tree)
    elif isinstance(tree, tuple | list):
        for x in tree:
            _recheck(x)


def check_values(robot: AbstractRobot, scenario: Scenario, values: Mapping[str, float]) -> float:
    """Host side: raise `ValueError` (the model's own message) if the robot or scenario with
    these concrete values is not admissible (a radius <= 0, mu <= 0, knot times out of order,
    a two-wheeler that tips, a speed scale <= 0, ...); else return the profile's duration (s),
    speed scale included."""
    values = dict(values)
    c = 1.0
    if SPEED_SCALE in values:
        c = float(values.pop(SPEED_SCALE))
        if not c > 0:
            raise ValueError(f"{SPEED_SCALE} must be > 0, got {c:g}")
    r, s = apply(robot, scenario, {k: jnp.asarray(v, dtype=float) for k, v in values.items()})
    _recheck(r)
    _recheck(s)
    return float(s.profile.duration) / c
