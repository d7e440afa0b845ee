"""The command line as a user runs it (subprocess): outputs, units, exit codes, messages."""

import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import xarray as xr

import nonholo as nh
from conftest import assert_close
from nonholo._files.scenario_file import ConfigError, load_scenario

REPO = Path(__file__).resolve().parents[1]


def _run(*args):
    return subprocess.run(
        [sys.executable, "-m", "nonholo.cli", *args], capture_output=True, text=True, timeout=600
    )


@pytest.fixture(scope="module")
def paper_out(tmp_path_factory):
    out = tmp_path_factory.mktemp("paper")
    proc = _run("simulate", "--robot", "three_wheel", "--scenario", "paper", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    return out


def test_simulate_writes_timeseries_with_units(paper_out, paper_three):
    ds = xr.open_dataset(paper_out / "timeseries.nc")
    for name, unit in [
        ("s_E", "m"),
        ("gamma", "rad"),
        ("gamma_dot", "rad/s"),
        ("phi", "rad"),
        ("phi_dot", "rad/s"),
        ("omega_2", "rad/s"),
        ("omega_3", "rad/s"),
        ("omega_4", "rad/s"),
        ("x_A", "m"),
        ("y_A", "m"),
        ("x_E", "m"),
        ("y_E", "m"),
        ("v_A", "m/s"),
    ]:
        assert name in ds, f"{name} missing from timeseries.nc"
        assert ds[name].attrs["units"] == unit, f"{name} units {ds[name].attrs['units']}"
        assert ds[name].dims == ("t",)
    assert ds.sizes["t"] == 4001
    # Two programs (the command's recorded run, the API's simulate) that XLA rounds apart:
    # the adaptive solves take other steps, within their tolerance (PRECISE: ~1e-10 along
    # the run). Measured 1.4e-10 rad with XLA's CPU loop emitters (1e-12 with its fusion
    # emitters, where both programs happened to round alike).
    assert_close(
        ds.phi.values,
        np.asarray(paper_three.coord("phi")),
        atol=2e-9,
        name="phi in timeseries.nc vs the Python API",
        unit="rad",
    )
    for name, unit in [("drive_torque", "N m"), ("drive_motor_torque", "N m"),
                       ("steer_torque", "N m"), ("lambda_1", "N"), ("lambda_4", "N"),
                       ("power", "W"), ("energy", "J")] + [
        (f"{q}_{w}", u) for w in ("2", "3", "4") for q, u in (("friction_long", "N"),
        ("friction_lat", "N"), ("friction", "N"), ("friction_limit", "N"), ("slip_ratio", "1"))
    ]:  # fmt: skip
        assert name in ds, f"{name} missing from timeseries.nc"
        assert ds[name].attrs["units"] == unit, f"{name} units {ds[name].attrs['units']}"
    # The paper quotes 1024.2 N for the axle (substitute wheel 2z), to 0.1 N: within half a
    # unit of its last digit (1024.164 N); wheels 2 and 3 carry half each (h_z = 0).
    assert_close(ds.friction_limit_2.values + ds.friction_limit_3.values, 1024.2, atol=0.05,
                 name="mu (N_2 + N_3) of the driving axle", unit="N")  # fmt: skip
    assert_close(ds.friction_limit_2.values, ds.friction_limit_3.values, rtol=1e-15,
                 name="mu N_2 vs mu N_3 (equal static loads)", unit="N")  # fmt: skip
    for fig in ("fig5_path.png", "fig6_kinematics.png", "fig8_loads.png"):
        assert (paper_out / fig).stat().st_size > 10_000, f"{fig} missing or empty"


@pytest.mark.heavy  # a second robot through a subprocess: the paper run above checks the CLI
def test_two_wheel_from_scenario_file(tmp_path):
    scenario = tmp_path / "s.toml"
    scenario.write_text(
        '[path]\nsegments = [{kind = "line", length = 1.0}, '
        '{kind = "arc", radius = 1.5, angle_deg = 45.0, turn = "right"}, '
        '{kind = "line", length = 3.0}]\n'
        '[profile]\nkind = "trapezoid"\ncruise_speed = 0.6\naccel = 0.3\ndecel = 0.3\n'
        "distance = 3.0\n[sampling]\ndt = 0.05\n"
    )
    cache = tmp_path / "cache"  # its own persistent cache: this run compiles, the next reads
    args = ("simulate", "--robot", "two_wheel", "--scenario", str(scenario), "--no-figures",
            "--set", "h_z=0.3", "--cache-dir", str(cache))  # fmt: skip
    proc = _run(*args, "--out", str(tmp_path / "out"))
    assert proc.returncode == 0, proc.stderr
    compiled = {p.name for p in cache.iterdir()}
    assert compiled, "simulate wrote nothing into its compilation cache"
    # The same command again compiles nothing new: every program comes from the cache.
    proc = _run(*args, "--out", str(tmp_path / "again"))
    assert proc.returncode == 0, proc.stderr
    assert {p.name for p in cache.iterdir()} == compiled
    assert "program read from the cache" in proc.stderr
    again = xr.open_dataset(tmp_path / "again" / "timeseries.nc")
    ds = xr.open_dataset(tmp_path / "out" / "timeseries.nc")
    xr.testing.assert_identical(again.drop_attrs(), ds.drop_attrs())
    # Other values (a parameter, tolerances) are inputs of the same kept program.
    other = [a if a != "h_z=0.3" else "h_z=0.2" for a in args] + ["--rtol", "1e-9"]
    proc = _run(*other, "--out", str(tmp_path / "other"))
    assert proc.returncode == 0, proc.stderr
    assert "program read from the cache" in proc.stderr
    assert {p.name for p in cache.iterdir()} == compiled
    assert xr.open_dataset(tmp_path / "other" / "timeseries.nc").attrs["param_h_z"] == 0.2
    # So is another path (one segment more, another kind: a table of as many rows).
    longer = tmp_path / "longer.toml"
    longer.write_text(scenario.read_text().replace(
        '{kind = "line", length = 3.0}]',
        '{kind = "line", length = 3.0}, {kind = "clothoid", length = 1.0, kappa0 = 0.0, '
        'kappa1 = 0.2}]'))  # fmt: skip
    proc = _run(*[str(longer) if a == str(scenario) else a for a in args],
                "--out", str(tmp_path / "longer"))  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert "program read from the cache" in proc.stderr
    assert {p.name for p in cache.iterdir()} == compiled
    assert "phi" not in ds and "omega_4" in ds and ds.attrs["robot"] == "two_wheel"
    # --set h_z: the loads move with the accelerations (load transfer), their sum does not
    assert ds.attrs["param_h_z"] == 0.3
    total = (ds.normal_load_2 + ds.normal_load_3 + ds.normal_load_4).values
    assert np.ptp(total) < 1e-12 * total[0]
    assert np.ptp(ds.normal_load_4.values) > 1.0 and ds.attrs["summary_tip_margin"] < 1.0
    for name in [
        "wheel_torque_2",
        "wheel_torque_3",
        "drive_torque",
        "drive_motor_torque",
        "power",
        "energy",
    ] + [
        f"{q}_{w}"
        for w in ("2", "3", "4")
        for q in ("friction_long", "friction_lat", "friction", "friction_limit", "slip_ratio")
    ]:
        assert name in ds, f"{name} missing from the two-wheeled timeseries.nc"  # fmt: skip
    assert float(ds.gamma.values[-1]) < 0, "a right turn must leave the frame yawed clockwise"


@pytest.mark.parametrize(
    "args, message",
    [
        (["--robot", "four_wheel"], "--robot: unknown robot 'four_wheel'"),
        (["--robot", "two_wheel", "--scenario", "nowhere.toml"], "neither a named scenario"),
        (["--robot", "two_wheel", "--rtol", "0"], "--rtol must lie in (0, 1)"),
        (["--robot", "two_wheel", "--set", "nope=1"], "--set: pioneer_2dx: unknown parameter"),
        (["--robot", "two_wheel", "--set", "h_z"], "--set: expected NAME=VALUE"),
        (["--robot", "three_wheel", "--set", "m1=-1"], "--set: ThreeWheelRobot.m1 must lie in"),
        # not a numeric parameter: was a TypeError traceback (robot_preset's own argument)
        (
            ["--robot", "three_wheel", "--set", "kind=1"],
            "--set: robocar_c80: unknown parameter 'kind' of three_wheel; accepted: l, h, h_z, "
            "l2, k, r, m1, m2, m4, I_x2, I_x4, I_z1, I_z2, M_o, f, mu, i_N, i_s, g, sign_width",
        ),
        # inf is refused: the accepted range is open there (was "[0, inf]")
        (
            ["--robot", "three_wheel", "--set", "h_z=-1"],
            "--set: ThreeWheelRobot.h_z must lie in [0, inf), got -1.0",
        ),
    ],
)
def test_bad_input_exits_2_without_traceback(tmp_path, args, message):
    proc = _run("simulate", "--out", str(tmp_path), *args)
    assert proc.returncode == 2, proc.stderr
    assert message in " ".join(proc.stderr.split()), proc.stderr
    assert "Traceback" not in proc.stderr


def test_bad_scenario_file_names_the_key(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(
        '[path]\nsegments = [{kind = "arc", radius = -2.0, angle_deg = 90.0, turn = "left"}]\n'
        '[profile]\nkind = "knots"\nt = [0.0, 1.0]\nv = [0.0, nan]\n'
    )
    with pytest.raises(ConfigError) as info:
        load_scenario(str(bad))
    text = str(info.value)
    assert "path.segments.0.arc.radius" in text and "greater than 0" in text
    assert "profile.knots.v.1" in text
    proc = _run(
        "simulate", "--robot", "three_wheel", "--scenario", str(bad), "--out", str(tmp_path / "o")
    )
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert "radius" in proc.stderr


def test_paper_toml_equals_paper_preset():
    """sweeps/scenarios/paper.toml is `--scenario paper` written out: the same path, the same
    speed profile (knots; speed, acceleration and distance at every sample time) and the same
    sampling. Measured: path 0 m, profile 0 (the same numbers through the same code)."""
    loaded = load_scenario(str(REPO / "sweeps" / "scenarios" / "paper.toml"))
    ref = nh.paper_scenario()
    s = np.linspace(-1.0, 25.0, 57)
    assert_close(
        jax.vmap(loaded.scenario.path.position)(s),
        jax.vmap(ref.path.position)(s),
        atol=1e-12,
        name="paper.toml path",
        unit="m",
    )
    assert_close(loaded.t, np.linspace(0, 40, 4001), atol=1e-12, name="sample times", unit="s")
    profile = loaded.scenario.profile
    for got, want, name, unit in zip(profile.knots(), ref.profile.knots(), ("times", "speeds"),
                                     ("s", "m/s"), strict=True):  # fmt: skip
        assert np.shape(got) == np.shape(want), f"paper.toml: {np.shape(got)} knot {name}"
        assert_close(got, want, atol=1e-12, name=f"paper.toml knot {name}", unit=unit)
    t = jnp.asarray(loaded.t)
    for i, (name, unit) in enumerate((("speed", "m/s"), ("acceleration", "m/s^2"),
                                      ("distance", "m"))):  # fmt: skip
        assert_close(jax.vmap(profile.evaluate)(t)[i], jax.vmap(ref.profile.evaluate)(t)[i],
                     atol=1e-12, name=f"paper.toml {name} of A", unit=unit)  # fmt: skip
    # 0.5*5*0.5 + 13.5*0.5 + 3*0.75 + 8.5*1 + 7.5*0.5 = 22.5 m, by hand from the knots.
    assert_close(profile.distance(40.0), 22.5, atol=1e-12, name="paper.toml distance", unit="m")
