"""Sweep configs (host side): the shipped files, parameter names and kinds, `apply`
under jit and vmap against host-built models, Latin hypercubes, and one named error per
mistake. No ODE solves; one small compile (the apply test)."""

import copy
import dataclasses
import math
import pathlib
import re

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import nonholo as nh
from nonholo._files.scenario_file import ConfigError
from nonholo._model import profiles
from nonholo.params import apply, classify, parameter_names, units, validate_names
from nonholo.sweep import load_sweep, sweep_from_dict

SWEEPS = pathlib.Path(__file__).resolve().parents[1] / "sweeps"
TimeScaledProfile = profiles.TimeScaledProfile


# -- shipped configs ---------------------------------------------------------------------------
@pytest.mark.parametrize(
    "name, kind, shape, dims, kinds",
    [
        (
            "radius_speed_friction",
            "three_wheel",
            (25, 20, 20),
            ("R1", "speed_scale", "mu"),
            ("geometry", "profile", "limit"),
        ),
        (
            "million",
            "three_wheel",
            (100, 100, 100),
            ("R1", "speed_scale", "mu"),
            ("geometry", "profile", "limit"),
        ),
        (
            "two_wheel_design",
            "two_wheel",
            (16, 16, 16),
            ("l1", "l2", "R1"),
            ("geometry", "geometry", "geometry"),
        ),
        (
            "three_wheel_design",
            "three_wheel",
            (16, 16, 16),
            ("l", "k", "R1"),
            ("geometry", "geometry", "geometry"),
        ),
        ("paper", "three_wheel", (1,), ("run",), ()),
    ],
)
def test_shipped_configs_load(name, kind, shape, dims, kinds):
    plan = load_sweep(SWEEPS / f"{name}.toml")
    assert plan.robot_kind == kind == plan.robot.kind
    assert plan.shape == shape and plan.dims == dims
    assert plan.num_runs == math.prod(shape)
    assert tuple(a.kind for a in plan.axes) == kinds
    assert plan.mode == "grid"
    assert plan.duration == (40.0 if name == "paper" else None)  # None: each run's profile
    # The default chunk; million.toml sets one geometry's 100 x 100 runs.
    assert plan.chunk == (10_000 if name == "million" else min(4096, plan.num_runs))
    text = (SWEEPS / f"{name}.toml").read_text()
    assert plan.config_text == text
    runs = plan.run_values()
    assert set(runs) == {a.param for a in plan.axes}
    for a in plan.axes:
        assert runs[a.param].shape == (plan.num_runs,) and runs[a.param].dtype == np.float64
        assert not a.values.flags.writeable


def test_radius_speed_friction_values_and_order():
    plan = load_sweep(SWEEPS / "radius_speed_friction.toml")
    R1, c, mu = plan.axes
    np.testing.assert_array_equal(R1.values, np.linspace(1.5, 5.0, 25))
    np.testing.assert_array_equal(c.values, np.linspace(0.5, 2.0, 20))
    np.testing.assert_array_equal(mu.values, np.linspace(0.1, 0.6, 20))
    assert (R1.units, c.units, mu.units) == ("m", "1", "1")
    assert plan.dt == 0.05 and plan.scenario_name == "paper"
    runs = plan.run_values()
    # C order: the last axis varies fastest.
    k = np.ravel_multi_index((3, 7, 11), plan.shape)
    assert runs["path.segments.1.radius"][k] == R1.values[3]
    assert runs["profile.speed_scale"][k] == c.values[7]
    assert runs["robot.mu"][k] == mu.values[11]


@pytest.mark.parametrize("name", ["two_wheel_design", "three_wheel_design"])
def test_design_sweeps_distinct_geometries(name):
    plan = load_sweep(SWEEPS / f"{name}.toml")
    runs = np.stack(list(plan.run_values().values()), axis=1)
    assert len(np.unique(runs, axis=0)) == 4096


def test_paper_config_is_one_run_of_the_paper():
    plan = load_sweep(SWEEPS / "paper.toml")
    assert plan.num_runs == 1 and plan.run_values() == {}
    assert plan.scenario_name == "scenarios/paper.toml"
    assert plan.series_runs == 1 and "slip_ratio_4" in plan.series
    ref = nh.paper_scenario()
    for a, b in zip(jax.tree.leaves(plan.scenario), jax.tree.leaves(ref), strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-15)
    assert float(plan.settings.rtol) == 1e-10 and plan.dt == 0.01


def test_sha_is_of_the_file_bytes(tmp_path):
    import hashlib

    src = (SWEEPS / "radius_speed_friction.toml").read_bytes()
    plan = load_sweep(SWEEPS / "radius_speed_friction.toml")
    assert plan.config_sha256 == hashlib.sha256(src).hexdigest()
    (tmp_path / "x.toml").write_bytes(src + b"\n# changed\n")
    assert load_sweep(tmp_path / "x.toml").config_sha256 != plan.config_sha256


# -- names, kinds, units -----------------------------------------------------------------------
@pytest.mark.parametrize(
    "robot, kinematic",
    [(nh.robocar_c80(), {"l", "k", "r"}), (nh.pioneer_2dx(), {"r", "l2", "r2", "l1", "l"})],
)
def test_classify_robot_fields(robot, kinematic):
    assert set(type(robot).kinematic_fields) == kinematic
    for f in dataclasses.fields(robot):
        if f.metadata.get("static"):  # a choice of model (axle_share), not a swept number
            with pytest.raises(ConfigError, match=f"robot.{f.name}"):
                classify(f"robot.{f.name}", robot)
            continue
        got = classify(f"robot.{f.name}", robot)
        if f.name == "mu":
            assert got == "limit"
        elif f.name in type(robot).kinematic_fields:
            assert got == "geometry", f.name
        else:
            assert got == "dynamics", f.name
    assert classify("path.segments.1.radius", robot) == "geometry"
    assert classify("path.heading0", robot) == "geometry"
    assert classify("profile.speed_scale", robot) == "profile"
    assert classify("profile.t.3", robot) == "profile"
    with pytest.raises(ConfigError, match="robot.nope"):
        classify("robot.nope", robot)


def test_names_and_units():
    robot, sc = nh.robocar_c80(), nh.paper_scenario()
    names = parameter_names(robot, sc)
    assert "path.segments.1.radius" in names and "path.segments.1.angle" in names
    assert "path.segments.1.length" not in names  # an Arc's length is derived
    assert "path.segments.1.turn" not in names  # structure
    assert "path.segments.0.length" in names and "profile.t.6" in names
    assert "profile.v.0" in names and "profile.speed_scale" in names
    assert not any(n.startswith("profile.cruise_speed") for n in names)
    table = {
        "robot.l": "m",
        "robot.m1": "kg",
        "robot.I_z1": "kg m^2",
        "robot.M_o": "N m",
        "robot.mu": "1",
        "robot.g": "m/s^2",
        "path.segments.1.radius": "m",
        "path.segments.1.angle": "rad",
        "path.heading0": "rad",
        "profile.t.2": "s",
        "profile.v.2": "m/s",
        "profile.speed_scale": "1",
        "robot.unknown": "1",
    }
    for name, unit in table.items():
        assert units(name, robot, sc) == unit, name
    trap = nh.Scenario(nh.Path([nh.Clothoid(1.0, 0.0, 0.5)]), nh.TrapezoidProfile(1, 2, 3, 4))
    tnames = parameter_names(robot, trap)
    assert {"profile.distance", "profile.cruise_speed", "profile.dwell"} <= set(tnames)
    assert "path.segments.0.kappa1" in tnames
    assert units("profile.accel", robot, trap) == "m/s^2"
    assert units("path.segments.0.kappa0", robot, trap) == "1/m"
    validate_names(["robot.mu", "profile.t.0", "path.x0"], robot, sc)
    with pytest.raises(ConfigError, match=r"'path.segments.5.radius'.*path.segments.4.length"):
        validate_names(["robot.mu", "path.segments.5.radius"], robot, sc)
    with pytest.raises(ConfigError, match=r"'profile.t.7'.*profile.t.6"):
        validate_names(["profile.t.7"], robot, sc)


def test_current_value_reads_back_every_kind_of_name():
    """The one lookup of every verb (`nonholo envelope` had its own, which raised IndexError
    on path.x0 and TypeError on the knot vectors): each value `apply` sets is read back,
    and the paper's own numbers where nothing is set."""
    from nonholo._model.params import current_value, robot_fields

    robot, sc = nh.robocar_c80(), nh.paper_scenario()
    base = {"path.x0": 0.0, "path.heading0": 0.0, "profile.v.1": 0.5, "profile.t.2": 18.5,
            "profile.v.3": 1.0, "path.segments.1.radius": 2.0, "robot.mu": 0.2,
            "robot.h_z": 0.0, "profile.speed_scale": 1.0}  # fmt: skip
    for name, value in base.items():
        assert current_value(robot, sc, name) == value, name
    new = {"path.x0": 1.25, "path.y0": -0.5, "path.heading0": 0.3, "profile.v.1": 0.7,
           "profile.t.2": 19.0, "path.segments.1.radius": 3.0, "path.segments.3.angle": 1.0,
           "robot.mu": 0.35}  # fmt: skip
    r, s = apply(robot, sc, {k: jnp.asarray(v) for k, v in new.items()})
    for name, value in new.items():
        assert current_value(r, s, name) == value, name
    trap = nh.Scenario(nh.Path([nh.Line(1.0)]), nh.TrapezoidProfile(1.0, 2.0, 3.0, 4.0))
    assert current_value(robot, trap, "profile.distance") == 4.0  # the field is distance_
    assert current_value(robot, trap, "profile.decel") == 3.0
    with pytest.raises(
        ConfigError,
        match=r"'profile.v.7'; accepted profile\.v\.\* names .*: "
        r"profile\.v\.0, .*, profile\.v\.6$",
    ):
        current_value(robot, sc, "profile.v.7")
    assert robot_fields(robot)[:3] == ("l", "h", "h_z") and "kind" not in robot_fields(robot)
    assert len(robot_fields(robot)) == 20 and len(robot_fields(nh.pioneer_2dx())) == 20


# -- apply under jit and vmap ------------------------------------------------------------------
def _host_three(R1, mu, l, t2, v3):
    robot = nh.robocar_c80(mu=mu, l=l)
    t = [0.0, 5.0, t2, 21.5, 30.0, 37.5, 40.0]
    v = [0.0, 0.5, 0.5, v3, 1.0, 0.0, 0.0]
    return robot, nh.Scenario(nh.paper_path(R1=R1), nh.KnotProfile(t, v))


def _assert_same_tree(a, b, what):
    la, ta = jax.tree.flatten(a)
    lb, tb = jax.tree.flatten(b)
    assert ta == tb, what
    for x, y in zip(la, lb, strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y), err_msg=what)


def _batched(robot, scenario):
    @eqx.filter_jit
    @eqx.debug.assert_max_traces(max_traces=1)
    def f(values):
        return jax.vmap(lambda v: apply(robot, scenario, v))(values)

    return f


def test_apply_jit_vmap_equals_host_build():
    robot, sc = nh.robocar_c80(), nh.paper_scenario()
    f = _batched(robot, sc)
    names = ("path.segments.1.radius", "robot.mu", "robot.l", "profile.t.2", "profile.v.3")
    sets = [
        np.array([[1.5, 0.1, 0.6, 18.0, 0.9], [3.0, 0.4, 0.7, 19.0, 1.1]]),
        np.array([[2.5, 0.3, 0.8, 17.5, 1.0], [4.5, 0.6, 0.5, 20.0, 1.3]]),
    ]
    for arr in sets:  # two value sets, one trace
        r_b, s_b = f({n: jnp.asarray(arr[:, j]) for j, n in enumerate(names)})
        for i, row in enumerate(arr):
            r, s = jax.tree.map(lambda x, i=i: x[i], (r_b, s_b))
            r_h, s_h = _host_three(*row)
            _assert_same_tree(r, r_h, f"robot at {dict(zip(names, row, strict=True))}")
            _assert_same_tree(s, s_h, f"scenario at {dict(zip(names, row, strict=True))}")


def test_apply_trapezoid_and_clothoid():
    robot = nh.pioneer_2dx()
    base = nh.Scenario(
        nh.Path([nh.Line(1.0), nh.Clothoid(1.0, 0.0, 0.5)], 0.0, 0.0, 0.0),
        nh.TrapezoidProfile(1.0, 0.5, 0.5, 2.0),
    )
    vals = {
        "profile.distance": 2.5,
        "profile.cruise_speed": 0.8,
        "path.segments.1.kappa1": 0.4,
        "path.heading0": 0.3,
        "robot.m1": 7.0,
        "robot.l1": 0.15,
    }
    r, s = apply(robot, base, {k: jnp.asarray(v) for k, v in vals.items()})
    r_h = nh.pioneer_2dx(m1=7.0, l1=0.15)
    s_h = nh.Scenario(
        nh.Path([nh.Line(1.0), nh.Clothoid(1.0, 0.0, 0.4)], 0.0, 0.0, 0.3),
        nh.TrapezoidProfile(0.8, 0.5, 0.5, 2.5),
    )
    _assert_same_tree(r, r_h, "robot")
    _assert_same_tree(s, s_h, "scenario")
    with pytest.raises(ValueError, match="one scalar per run"):
        apply(robot, base, {"robot.m1": jnp.ones(2)})


def test_apply_speed_scale_last():
    robot, sc = nh.robocar_c80(), nh.paper_scenario()
    f = _batched(robot, sc)
    for cs in ([0.5, 2.0], [1.25, 0.75]):
        c = jnp.asarray(cs)
        t2 = jnp.asarray([18.0, 19.0])
        _, s_b = f({"profile.speed_scale": c, "profile.t.2": t2})
        for i in range(2):
            s = jax.tree.map(lambda x, i=i: x[i], s_b)
            _, s_h = _host_three(2.0, 0.2, 0.7, float(t2[i]), 1.0)
            ref = nh.Scenario(s_h.path, TimeScaledProfile(s_h.profile, cs[i]))
            _assert_same_tree(s, ref, f"scenario at c = {cs[i]}")


# -- Latin hypercube ---------------------------------------------------------------------------
def _base(**sections):
    data = {
        "robot": {"kind": "three_wheel"},
        "scenario": {"preset": "paper"},
        "sampling": {"dt": 0.05},
        "solver": {"rtol": 1e-8, "atol": 1e-8},
        "axes": [
            {"param": "path.segments.1.radius", "label": "R1", "start": 1.5, "stop": 5.0, "num": 4},
            {"param": "robot.mu", "start": 0.1, "stop": 0.6, "num": 3},
        ],
    }
    data.update(sections)
    return data


def _lhs(seed, n=40):
    return _base(
        sweep={"mode": "lhs", "samples": n, "seed": seed},
        axes=[
            {"param": "path.segments.1.radius", "start": 1.5, "stop": 5.0},
            {"param": "robot.mu", "start": 0.05, "stop": 0.8, "spacing": "log"},
            {"param": "profile.speed_scale", "start": 0.5, "stop": 2.0},
        ],
    )


def test_lhs_reproducible_and_stratified():
    n = 40
    a, b, c = (sweep_from_dict(_lhs(s, n)).run_values() for s in (7, 7, 8))
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])
        assert not np.array_equal(a[k], c[k])
    plan = sweep_from_dict(_lhs(7, n))
    assert plan.shape == (n,) and plan.dims == ("run",) and plan.num_runs == n
    bounds = {
        "path.segments.1.radius": (1.5, 5.0, "linear"),
        "robot.mu": (0.05, 0.8, "log"),
        "profile.speed_scale": (0.5, 2.0, "linear"),
    }
    for k, (lo, hi, spacing) in bounds.items():
        x = a[k]
        u = (np.log(x / lo) / np.log(hi / lo)) if spacing == "log" else (x - lo) / (hi - lo)
        assert np.all((u >= 0) & (u < 1)), k
        strata = np.floor(u * n).astype(int)
        assert sorted(strata) == list(range(n)), f"{k}: not one sample per stratum"


def test_zip_and_grid_run_values():
    zipped = _base(
        sweep={"mode": "zip"},
        axes=[
            {"param": "robot.mu", "values": [0.1, 0.2, 0.3]},
            {"param": "robot.m1", "start": 800.0, "stop": 1000.0, "num": 3},
        ],
    )
    plan = sweep_from_dict(zipped)
    assert plan.shape == (3,) and plan.dims == ("run",)
    np.testing.assert_array_equal(plan.run_values()["robot.m1"], [800.0, 900.0, 1000.0])
    grid = sweep_from_dict(_base())
    assert grid.shape == (4, 3) and grid.dims == ("R1", "robot.mu")
    runs = grid.run_values()
    np.testing.assert_array_equal(runs["robot.mu"][:3], [0.1, 0.35, 0.6])
    assert np.all(runs["path.segments.1.radius"][:3] == 1.5)


def test_inline_and_file_scenarios(tmp_path):
    inline = _base(
        scenario={
            "path": {
                "segments": [
                    {"kind": "line", "length": 2.0},
                    {"kind": "arc", "radius": 2.0, "angle_deg": 90.0, "turn": "left"},
                ]
            },
            "profile": {
                "kind": "trapezoid",
                "cruise_speed": 0.8,
                "accel": 0.3,
                "decel": 0.4,
                "distance": 4.0,
            },
        },
        axes=[{"param": "profile.cruise_speed", "values": [0.5, 1.0]}],
    )
    plan = sweep_from_dict(inline)
    assert plan.scenario_name == "inline" and plan.axes[0].units == "m/s"
    assert plan.duration is None
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "s.toml").write_text(
        (SWEEPS / "scenarios" / "clothoid_s_curve.toml").read_text()
    )
    filed = _base(
        scenario={"file": "sub/s.toml"},
        axes=[{"param": "path.segments.1.kappa1", "values": [0.4, 0.5]}],
    )
    plan = sweep_from_dict(filed, "t", tmp_path)
    assert plan.scenario_name == "sub/s.toml" and plan.axes[0].units == "1/m"


# -- one named error per mistake ---------------------------------------------------------------
def _set(data, dotted, value):
    keys = dotted.split(".")
    node = data
    for k in keys[:-1]:
        node = node[int(k)] if isinstance(node, list) else node.setdefault(k, {})
    if isinstance(node, list):
        node[int(keys[-1])] = value
    else:
        node[keys[-1]] = value


NAN, INF = float("nan"), float("inf")

BAD = [
    # (what is set, its value, the key the error must name, a word of the message)
    ("colour", "red", "colour", "Extra inputs"),  # unknown key, top level
    ("axes.0.step", 0.1, "axes.0.step", "Extra inputs"),  # unknown key in an axis
    ("sweep.chunks", 8, "sweep.chunks", "Extra inputs"),
    ("sampling.dt", "fast", "sampling.dt", "valid number"),  # wrong type
    ("sampling.dt", "0.05", "sampling.dt", "valid number"),  # a string is not a number
    ("axes.0.num", 2.5, "axes.0.num", "valid integer"),
    ("axes.0.num", True, "axes.0.num", "valid integer"),
    ("axes.0.param", 3, "axes.0.param", "valid string"),
    ("sampling.dt", NAN, "sampling.dt", "finite"),  # nan / inf
    ("axes.0.start", INF, "axes.0.start", "finite"),
    ("axes.1", {"param": "robot.mu", "values": [0.2, NAN]}, "axes.1.values.1", "finite"),
    ("robot.overrides", {"m1": INF}, "robot.overrides.m1", "finite"),
    ("solver.rtol", NAN, "solver.rtol", "finite"),
    ("envelope", {"lower": NAN}, "envelope.lower", "finite"),
    ("axes.0.num", 0, "axes.0.num", "greater than or equal to 1"),  # empty axis
    ("axes.1", {"param": "robot.mu", "values": []}, "axes.1.values", "at least 1"),
    ("axes.0.num", -4, "axes.0.num", "greater than or equal to 1"),  # negative length
    ("axes.0.stop", 1.0, "axes.0.stop", "must be > start"),
    ("axes.0.param", "robot.muu", "axes.0.param", "robot.mu, robot.i_N"),  # unknown name
    ("axes.0.param", "path.segments.9.radius", "axes.0.param", "path.segments.1.radius"),
    ("axes.0.param", "path.segments.0.radius", "axes.0.param", "path.segments.0.length"),
    ("axes.0.param", "profile.cruise_speed", "axes.0.param", "profile.t.0"),
    ("axes.0.param", "wheel.mu", "axes.0.param", "starts with robot"),
    ("sweep", {"mode": "zip"}, "axes.1.num", "equal lengths"),  # zip of 4 and 3
    ("sampling.dt", 0.0, "sampling.dt", "greater than 0"),  # non-positive dt
    ("sampling.dt", -0.01, "sampling.dt", "greater than 0"),
    ("sweep.mode", "random", "sweep.mode", "'grid', 'zip' or 'lhs'"),  # bad mode
    ("sweep", {"mode": "lhs"}, "sweep.samples", "lhs needs samples"),
    ("sweep", {"samples": 10}, "sweep.samples", "only with mode"),
    ("axes.1.label", "R1", "axes.1.label", "duplicate label"),
    ("axes.1.param", "path.segments.1.radius", "axes.1.param", "already swept"),
    ("axes.1.label", "run", "axes.1.label", "not 'run'"),
    ("axes.0.start", 0.0, "axes.0", "Arc.radius must lie in"),  # inadmissible values
    ("axes.1.start", -0.1, "axes.1", "ThreeWheelRobot.mu"),
    ("solver.rtol", 1.0, "solver.rtol", "less than 1"),
    ("solver.max_steps", 0, "solver.max_steps", "greater than or equal to 1"),
    ("robot.kind", "unicycle", "robot.kind", "three_wheel, two_wheel"),
    ("robot.preset", "pioneer_2dx", "robot.preset", "robocar_c80"),
    ("robot.overrides", {"mass": 3.0}, "robot.overrides.mass", "accepted: .*m1"),
    ("robot.overrides", {"h": 5.0}, "robot.overrides", "ThreeWheelRobot.h"),
    ("scenario.file", "nope.toml", "scenario", "exactly one"),
    ("scenario", {"file": "nope.toml"}, "scenario.file", "no such file"),
    ("scenario", {}, "scenario", "exactly one"),
    ("outputs", {"series": ["omega_9"]}, "outputs.series.0", "omega_4"),
    ("outputs", {"series_runs": 2}, "outputs.series_runs", "needs series"),
    ("outputs", {"series": ["phi"], "series_runs": 13}, "outputs.series_runs", r"\[1, 12\]"),
    ("envelope", {"speedy": 1.0}, "envelope.speedy", "Extra inputs"),
    ("outputs", {"fastest_points": 501}, "outputs.fastest_points", "needs fastest = true"),
    ("outputs", {"fastest": True, "fastest_points": 5}, "outputs.fastest_points",
     "greater than or equal to 11"),
    ("outputs", {"fastest": "yes"}, "outputs.fastest", "valid boolean"),
    ("outputs", {"fastest_motor_torque_limits": [4.0, math.inf]},
     "outputs.fastest_motor_torque_limits", "needs fastest = true"),
    ("outputs", {"fastest": True, "fastest_motor_torque_limits": [4.0]},
     "outputs.fastest_motor_torque_limits", r"2 numbers > 0 \(N m .*'M_n', 'M_s'"),
    ("outputs", {"fastest": True, "fastest_motor_speed_limits": [800.0, 0.0]},
     "outputs.fastest_motor_speed_limits", r"2 numbers > 0 \(rad/s"),
    ("outputs", {"fastest": True, "fastest_motor_speed_limits": [math.nan, 1.0]},
     "outputs.fastest_motor_speed_limits", "numbers > 0"),
    ("outputs", {"fastest": True, "fastest_motor_torque_limits": [True, 1.0]},
     "outputs.fastest_motor_torque_limits", "numbers > 0"),
]


@pytest.mark.parametrize("dotted, value, key, word", BAD, ids=[f"{b[0]}={b[1]!r}" for b in BAD])
def test_bad_config_names_the_key(dotted, value, key, word):
    data = copy.deepcopy(_base())
    _set(data, dotted, value)
    with pytest.raises(ConfigError) as info:
        sweep_from_dict(data, "bad.toml")
    msg = str(info.value)
    assert msg.startswith("invalid sweep bad.toml:"), msg
    assert f"  {key}" in msg, msg
    assert re.search(word, msg), msg


def test_fastest_motor_limits_reach_the_search(monkeypatch):
    # `[outputs] fastest_motor_*_limits` as the plan holds them and as `sweep_fastest` hands
    # them to the batched search (the search's limits are tested in test_fastest.py)
    from nonholo._runners import fastest_grid

    data = _base(outputs={"fastest": True, "fastest_motor_torque_limits": [4.0, math.inf],
                          "fastest_motor_speed_limits": [800, math.inf]})  # fmt: skip
    plan = sweep_from_dict(data, "limits.toml")
    assert plan.fastest_motor_torque_limits == (4.0, math.inf)
    assert plan.fastest_motor_speed_limits == (800.0, math.inf)
    assert sweep_from_dict(_base(outputs={"fastest": True})).fastest_motor_torque_limits is None
    seen = []

    def solve_points(plan, points, n, margin, *limits):
        seen.append(limits)
        return iter(())

    monkeypatch.setattr(fastest_grid, "solve_points", solve_points)
    out = fastest_grid.sweep_fastest(plan)
    assert seen == [((4.0, math.inf), (800.0, math.inf))]
    assert np.all(np.isnan(out["fastest_travel_time"]))


@pytest.mark.parametrize(
    "axis, word",
    [
        (
            {
                "param": "path.segments.1.radius",
                "start": -1.0,
                "stop": 5.0,
                "num": 3,
                "spacing": "log",
            },
            "log spacing needs start > 0",
        ),
        ({"param": "profile.speed_scale", "values": [0.0, 1.0]}, "speed_scale must be > 0"),
        ({"param": "profile.t.2", "values": [18.5, 21.5]}, "strictly increasing"),
        ({"param": "robot.m1", "start": 100.0, "stop": 900.0, "num": 1}, "num = 1"),
    ],
)
def test_bad_single_axis(axis, word):
    with pytest.raises(ConfigError, match=word) as info:
        sweep_from_dict(_base(axes=[axis]))
    assert "axes.0" in str(info.value)


def test_unknown_robot_kind_names_it():
    # the message was its format string: "unknown robot {kind!r}; accepted: ..."
    with pytest.raises(ConfigError) as info:
        sweep_from_dict(_base(robot={"kind": "four_wheel"}), "bad.toml")
    assert str(info.value) == (
        "invalid sweep bad.toml:\n"
        "  robot.kind: unknown robot 'four_wheel'; accepted: three_wheel, two_wheel"
    )


@pytest.mark.parametrize("param, values, accepted", [
    ("robot.h_z", [-0.5, 0.0], "ThreeWheelRobot.h_z must lie in [0, inf), got -0.5"),
    ("robot.m1", [-1.0, 900.0], "ThreeWheelRobot.m1 must lie in (0, inf), got -1.0"),
    ("path.segments.1.radius", [0.0, 2.0], "Arc.radius must lie in (0, inf), got 0.0"),
])  # fmt: skip
def test_range_messages_say_what_is_accepted(param, values, accepted):
    # inf is refused (not finite), so an interval closed at inf ("[0, inf]") was wrong
    with pytest.raises(ConfigError) as info:
        sweep_from_dict(_base(axes=[{"param": param, "values": values}]), "bad.toml")
    assert str(info.value).splitlines()[1] == (
        f"  axes.0: not admissible at {param} = {values[0]:g}: {accepted}"
    )


def test_two_wheeler_that_tips_at_a_grid_corner():
    # h = 0.01 m is admissible with l = 0.2 m but not with l = 0.15 m (N_4 <= 0): only the
    # corner (l = 0.15, h = 0.01) of the grid is bad, and it is a run.
    data = _base(
        robot={"kind": "two_wheel"},
        axes=[
            {"param": "robot.l", "values": [0.15, 0.2]},
            {"param": "robot.h", "values": [-0.03, 0.01]},
        ],
    )
    with pytest.raises(ConfigError, match=r"axes: not admissible at robot.l = 0.15, robot.h"):
        sweep_from_dict(data)
    data["sweep"] = {"mode": "zip"}
    data["axes"][1]["values"] = [-0.03, 0.01]  # zip pairs (0.15, -0.03), (0.2, 0.01): fine
    assert sweep_from_dict(data).num_runs == 2


def test_not_toml(tmp_path):
    (tmp_path / "x.toml").write_text("[robot\nkind = 1")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_sweep(tmp_path / "x.toml")
    with pytest.raises(ConfigError, match="no such file"):
        load_sweep(tmp_path / "missing.toml")


def test_sampling_limits():
    with pytest.raises(ConfigError, match="sampling.dt: must be <= the duration"):
        sweep_from_dict(_base(sampling={"dt": 5.0, "duration": 2.0}))
    slow = _base(sampling={"dt": 1e-4}, axes=[{"param": "profile.speed_scale", "values": [0.1]}])
    with pytest.raises(ConfigError, match=r"sampling.dt: 4000000 samples in the longest run"):
        sweep_from_dict(slow)
