"""The generic layer knows no robot: a robot written in a file of its own (tests/unicycle.py,
quoted whole in docs/robots.md) runs without any change to the package through `simulate`,
`loads`, the netCDF writer and the figures, through `nonholo.run` (the summary) and a sweep
(registered in `nonholo.robots.ROBOTS`, the sweep files' registry of robot kinds, for the
test's duration), and (slow) through `nonholo.envelope.speed_envelope` and
`nonholo.sensitivities`, each checked against closed forms of the unicycle. What the generic
code needs beyond a robot's declarations (which coordinates its actuators drive, which
actuators make its drive moment) the library derives from them.

The unicycle (tests/unicycle.py): one driven wheel at A, a frictionless ball castor that
carries no force, the sensor E = A + l1 e(gamma), a yaw moment from a reaction wheel. Its mass
sits at A, so the ground force on the wheel is m a_A: m v' along the wheel and m v gamma' across
it (rolling resistance is a moment f m g on the spin, not a ground force).
"""

import ast
import re
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import xarray as xr

import nonholo as nh
from conftest import assert_close
from nonholo._files import figures
from nonholo._files.sweep_file import load_sweep
from nonholo._model.params import apply
from nonholo._model.robots import ROBOTS
from nonholo._model.robots.base import derive_structure
from unicycle import Unicycle, unicycle

REPO = Path(__file__).resolve().parents[1]
DOC = REPO / "docs" / "robots.md"
_BLOCK = re.compile(r"^```(\w*)\n(.*?)^```", re.M | re.S)


def _blocks(language: str) -> list[str]:
    return [body for lang, body in _BLOCK.findall(DOC.read_text()) if lang == language]


# -- the documentation is the tested code (text only) ----------------------------------------
def test_docs_quote_the_unicycle_file_whole():
    """docs/robots.md shows the whole robot as one code block: tests/unicycle.py, verbatim."""
    text = (REPO / "tests" / "unicycle.py").read_text()
    quoted = [b for b in _blocks("python") if b.startswith('r"""A unicycle')]
    assert len(quoted) == 1, "docs/robots.md should quote tests/unicycle.py in one block"
    assert quoted[0] == text, "docs/robots.md's unicycle differs from tests/unicycle.py"


def _dotted(node) -> str | None:
    parts = []
    while isinstance(node, ast.Attribute):
        parts.append(node.attr)
        node = node.value
    return ".".join([node.id, *reversed(parts)]) if isinstance(node, ast.Name) else None


def test_the_docs_usage_snippets_name_what_exists():
    """Every other Python block of docs/robots.md parses, and every ``nonholo`` name it
    imports or reaches through ``nh.``/``nonholo.`` exists (the calls themselves are the
    ones the tests below make)."""
    import importlib

    snippets = [b for b in _blocks("python") if not b.startswith('r"""A unicycle')]
    assert len(snippets) >= 4, "docs/robots.md should show simulate, run, sweep, envelope"
    checked = set()
    for block in snippets:
        tree = ast.parse(block)
        names = {"nh": "nonholo", "nonholo": "nonholo"}
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("nonholo"):
                module = importlib.import_module(node.module)
                for alias in node.names:
                    assert hasattr(module, alias.name), f"{node.module}.{alias.name}"
                    checked.add(f"{node.module}.{alias.name}")
        for node in ast.walk(tree):
            name = _dotted(node) if isinstance(node, ast.Attribute) else None
            if name is None or name.split(".")[0] not in names:
                continue
            parts = name.split(".")
            obj = importlib.import_module("nonholo")
            for k, part in enumerate(parts[1:], start=1):
                if not hasattr(obj, part):  # a namespace module not loaded yet
                    obj = importlib.import_module(".".join(["nonholo", *parts[1 : k + 1]]))
                else:
                    obj = getattr(obj, part)
            checked.add(name)
    assert {"nh.simulate", "nh.run", "nonholo.envelope.speed_envelope",
            "nonholo.sensitivities.sensitivities"} <= checked, checked  # fmt: skip


# -- what the library derives from the declarations (eager: no compile) ----------------------
def _traced_structure(robot):
    """The derived structure seen while ``robot`` is traced by `jax.jit` (its parameters
    tracers)."""
    seen = []

    def f(r):
        seen.append((r.actuated_coordinates, r.drive_actuators, r.drive_actuator))
        return r.mu

    jax.jit(f).lower(robot)
    return seen[0]


def test_the_library_derives_the_robots_hints_from_their_declarations():
    """The structure that the generic code uses is read off `actuation` and `drive_torque`
    (`derive_structure`); for the shipped robots it is what they used to state by hand:
    the C80's M_n on psi and M_s on phi, its drive moment M_n itself; the Pioneer's tau_2,
    tau_3, tau_beta on alpha_2, alpha_3, beta, its drive moment tau_2 + tau_3; both drive
    ratios i_N. The same under jit (traced parameters) and for every split."""
    expected = {  # (actuated coordinates, drive actuators, drive actuator)
        "robocar_c80": ((4, 5), (0,), 0),
        "robocar_c80 optimistic, h_z": ((4, 5), (0,), 0),
        "pioneer_2dx": ((3, 4, 5), (0, 1), None),
        "pioneer_2dx optimistic": ((3, 4, 5), (0, 1), None),
        "unicycle": ((3, 2), (0,), 0),
    }
    robots = {
        "robocar_c80": nh.robocar_c80(),
        "robocar_c80 optimistic, h_z": nh.robocar_c80(axle_share="optimistic_bound", h_z=0.3),
        "pioneer_2dx": nh.pioneer_2dx(),
        "pioneer_2dx optimistic": nh.pioneer_2dx(axle_share="optimistic_bound"),
        "unicycle": unicycle(),
    }
    for name, robot in robots.items():
        got = (robot.actuated_coordinates, robot.drive_actuators, robot.drive_actuator)
        assert got == expected[name], (name, got)
        assert _traced_structure(robot) == expected[name], (name, "traced")
        B = np.asarray(robot.actuation())
        assert np.array_equal(B, np.eye(B.shape[0])[:, list(robot.actuated_coordinates)]), name
    for robot in (nh.robocar_c80(), nh.pioneer_2dx()):
        assert float(robot.drive_gear_ratio()) == float(robot.i_N)

    class Lever(Unicycle):  # the yaw moment through a lever: B is no selection
        def actuation(self):
            return jnp.zeros((4, 2)).at[3, 0].set(1.0).at[2, 1].set(self.l)

    class Split(Unicycle):  # a drive moment of both actuators
        def drive_torque(self, u):
            return u[..., 0] + 0.5 * u[..., 1]

    class Scaled(Unicycle):  # one actuator's, but not its moment itself
        def drive_torque(self, u):
            return 2.0 * u[..., 0]

    fields = {f: getattr(unicycle(), f) for f in ("r", "l1", "l", "m", "I_z", "I_w", "f",
                                                  "mu", "g", "sign_width")}  # fmt: skip
    assert derive_structure(Lever(**fields)) == (None, (0,), 0)
    assert derive_structure(Split(**fields)) == ((3, 2), (0, 1), None)
    assert derive_structure(Scaled(**fields)) == ((3, 2), (0,), None)

    class Nothing(Unicycle):
        def drive_torque(self, u):
            return 0.0 * u[..., 0]

    with pytest.raises(TypeError, match="depends on no actuator"):
        Nothing(**fields).drive_actuators  # noqa: B018


def test_paper_figure_numbers_come_from_the_figures_table():
    """The figures that cite the paper take its figure numbers from the figures module, by
    robot kind; a robot of the user's cites none."""
    assert figures.paper_figure(nh.robocar_c80(), "kinematics") == 6
    assert figures.paper_figure(nh.pioneer_2dx(), "kinematics") == 7
    assert figures.paper_figure(nh.pioneer_2dx(), "loads") == 8
    assert figures.paper_figure(unicycle(), "loads") is None
    assert not hasattr(nh.robocar_c80(), "paper_figure")


# -- simulate, loads, files, figures ---------------------------------------------------------
def test_the_unicycle_runs_through_simulate_loads_files_and_figures(tmp_path, monkeypatch):
    robot = unicycle()
    sc = nh.paper_scenario()
    t = jnp.linspace(0.0, 40.0, 801)
    m = eqx.filter_jit(nh.simulate)(robot, sc, t, nh.PRECISE)
    L = eqx.filter_jit(nh.loads)(robot, m)
    assert bool(m.ok) and bool(L.ok), (m.result, L.result)
    assert m.omega.shape == (801, 1) and m.points.shape == (801, 3, 2)

    # E on the path, and physics that could fail: on a steady stretch of A1 the lateral
    # ground force is the centripetal force m v gamma' (the castor carries nothing).
    on_path = jax.vmap(sc.path.position)(m.s_E)
    assert_close(jnp.linalg.norm(m.p_E - on_path, axis=1), 0.0, atol=1e-8,
                 name="unicycle: distance of E from the path", unit="m")  # fmt: skip
    i = int(np.searchsorted(np.asarray(t), 14.0))  # deep in A1 at 0.5 m/s
    centripetal = robot.m * m.v_A[i] * m.rate("gamma")[i]
    assert_close(L.friction[i, 0, 1], centripetal, rtol=1e-6,
                 name="unicycle: lateral force on a steady arc", unit="N")  # fmt: skip
    # The drive moment at the motor side is the wheel's moment over its gear ratio, 10.
    assert_close(L.drive_motor, L.u[:, 0] / 10.0, rtol=1e-15, name="drive motor moment",
                 unit="N m")  # fmt: skip

    ds = nh.motion_dataset(m, robot, "paper", L)
    for name in ("omega_w", "x_C", "y_C", "gamma_dot", "wheel_torque", "wheel_motor_torque",
                 "yaw_torque", "slip_ratio_w", "friction_limit_w", "sign_regularised"):  # fmt: skip
        assert name in ds, f"{name} missing from the unicycle's dataset"
    assert "phi" not in ds and "omega_2" not in ds and "x_4" not in ds
    nh.write_dataset(ds, tmp_path / "timeseries.nc")
    back = xr.open_dataset(tmp_path / "timeseries.nc")
    assert back.attrs["robot"] == "unicycle"
    assert_close(back.yaw_torque.values, np.asarray(L.u[:, 1]), atol=0.0,
                 name="yaw torque through netCDF", unit="N m")  # fmt: skip

    titles = []
    save = figures.save
    monkeypatch.setattr(figures, "save", lambda fig, path: titles.append(
        fig.get_suptitle() or fig.axes[0].get_title()) or save(fig, path))  # fmt: skip
    written = nh.plotting.run_figures(ds, robot, sc.path, tmp_path)
    assert [p.name for p in written] == ["path.png", "kinematics.png", "loads.png"]
    for p in written:
        assert p.stat().st_size > 10_000, f"{p.name} missing or empty"
    assert titles == ["unicycle: traces along the guide path", "unicycle kinematics",
                      "unicycle loads"], titles  # fmt: skip


# -- the summary, a sweep, the envelope and the sensitivities --------------------------------
#: docs/robots.md's sweep file (a line of 0.5 m, a quarter circle of 1 m to the left, a line of
#: 1 m; A from rest to 0.5 m/s in 1 s, 3 s at 0.5 m/s, to rest in 1 s (2.0 m); 41 instants;
#: axes: the speed scale c and mu, a 2 x 2 grid) and these closed forms of its run at c = 1:
DISTANCE, BRAKING, ACCEL, DURATION = 2.0, 4.0, 0.5, 5.0  # m, s, m/s^2, s (at c = 1)
SAMPLES = 41

run_jit = eqx.filter_jit(nh.run)


@pytest.fixture
def sweep_file(tmp_path, monkeypatch):
    """docs/robots.md's sweep file, written out, with the unicycle registered as a robot kind
    while the test runs (a sweep file names its robot by kind, `nonholo.robots.ROBOTS`)."""
    (toml,) = _blocks("toml")
    monkeypatch.setitem(ROBOTS, "unicycle", unicycle)
    path = tmp_path / "unicycle_sweep.toml"
    path.write_text(toml)
    return path


def _solo(plan, r):
    """Run ``r`` of the plan computed on its own (`nonholo.run`, its parameters set by
    `apply`) on `SAMPLES` instants over its duration: (c, mu, the `Run`)."""
    values = {p: float(v[r]) for p, v in plan.run_values().items()}
    robot, sc = apply(plan.robot, plan.scenario, {p: jnp.asarray(v) for p, v in values.items()})
    t = jnp.linspace(0.0, sc.profile.duration, SAMPLES)
    return values["profile.speed_scale"], values["robot.mu"], run_jit(robot, sc, t, plan.settings)


def _peak_slip_by_hand(result, c, mu):
    """|m a_A| / (mu m g) where the braking (ACCEL c^2) sets in, at t = BRAKING / c (a grid
    instant), with the run's own speed v and frame rate gamma' there: a_A = (-ACCEL c^2,
    v gamma') in body axes."""
    m, _ = result.grid()
    i = int(np.argmin(np.abs(np.asarray(m.t) - BRAKING / c)))
    v, gd = float(m.v_A[i]), float(m.rate("gamma")[i])
    return float(np.hypot(ACCEL * c**2, v * gd)) / (mu * 9.81)


def test_the_unicycle_runs_through_the_summary_and_a_sweep(sweep_file, tmp_path):
    """The sweep of docs/robots.md's file, run by the ``nonholo sweep`` command in this process,
    against each run on its own, and each run's summary against the unicycle's closed forms:
    from rest to rest the actuators' energy is the rolling resistance's work f m g sigma / r
    (the yaw moment and the spin inertia give back what they take); the peak slip ratio sits
    where the braking sets in (`_peak_slip_by_hand`); the travel time is 5 / c s."""
    plan = load_sweep(sweep_file)
    assert plan.robot_kind == "unicycle" and plan.num_runs == 4
    out = tmp_path / "out"
    nh.cli.app(["sweep", str(sweep_file), "--out", str(out), "--no-figures", "--no-progress",
                "--no-cache", "--threads", "1"], standalone_mode=False)  # fmt: skip
    swept = nh.sweep.open_results(out, decode=False).load()
    assert swept.attrs["chunks_done"] == swept.attrs["chunks_total"]
    robot = plan.robot
    work = float(robot.f * robot.m * robot.g) * DISTANCE / float(robot.r)  # 4.7088 J
    for r in range(plan.num_runs):
        c, mu, result = _solo(plan, r)
        s, what = result.summary, f"unicycle run {r} (c = {c}, mu = {mu})"
        at = swept.sel(c=c, mu=mu)
        assert int(s.status) == 0 == int(at["status"]), what
        # Measured: 6.3e-10 (c = 1) and 2.5e-9 (c = 2) relative, short: it grows as c^2, as
        # the kinetic energy does (what the quadrature leaves of the kinetic energy's rate,
        # whose integral from rest to rest is 0).
        assert_close(s.energy, work, rtol=1e-7, name=f"{what}: energy", unit="J")
        # Measured: 2.9e-16 relative; the time exactly.
        assert_close(s.peak_slip_ratio[0], _peak_slip_by_hand(result, c, mu), rtol=1e-14,
                     name=f"{what}: peak slip ratio", unit="1")  # fmt: skip
        assert_close(s.peak_slip_time[0], BRAKING / c, atol=1e-12,
                     name=f"{what}: time of the peak slip ratio", unit="s")  # fmt: skip
        assert_close(s.travel_time, DURATION / c, rtol=1e-15, name=f"{what}: travel time",
                     unit="s")  # fmt: skip
        # The drive moment is the wheel's (a derived `drive_actuator`): its peak and RMS at
        # the motor are the wheel motor's.
        assert_close(s.peak_drive_motor_torque, s.peak_motor_torque[0], rtol=0.0,
                     name=f"{what}: peak drive motor moment", unit="N m")  # fmt: skip
        assert_close(s.rms_drive_motor_torque, s.rms_motor_torque[0], rtol=0.0,
                     name=f"{what}: RMS drive motor moment", unit="N m")  # fmt: skip
        # The sweep's results (a speed family per geometry, mu rescaled) against the solo
        # run's. The family's points are placed for c = 1 and scaled, the solo run's for its
        # own c (the switching layers of the smooth sign move as 1 / c^2, the points as
        # 1 / c): the integrals agree to the summary rule's accuracy (measured 2.5e-9
        # relative at c = 2), the peaks to rounding.
        for name, solo in (
            ("peak_slip_ratio_w", s.peak_slip_ratio[0]),
            ("energy", s.energy),
            ("peak_wheel_torque", s.peak_torque[0]),
            ("peak_yaw_torque", s.peak_torque[1]),
            ("rms_wheel_motor_torque", s.rms_motor_torque[0]),
            ("peak_drive_motor_torque", s.peak_drive_motor_torque),
            ("peak_power", s.peak_power),
            ("travel_time", s.travel_time),
        ):
            rtol = 3e-8 if name in ("energy", "rms_wheel_motor_torque") else 1e-14
            assert_close(at[name].values, solo, rtol=rtol, name=f"{what}: swept {name}",
                         unit="SI")  # fmt: skip


@pytest.mark.slow  # two programs of their own (the envelope's search, forward-mode
# sensitivities), ~1.5 min here
def test_the_unicycle_runs_through_the_envelope_and_the_sensitivities(sweep_file):
    """Every ground force is m a_A, so in the run played c times as fast it is c^2 times its
    value at c = 1 at every sample, and the unicycle cannot tip (no load transfer): its
    slip-safe speed scale is v* = 1 / sqrt(peak slip ratio at c = 1). The energy
    f m g sigma / r is proportional to f and free of mu, the peak slip ratio m |a_A| / (mu m g)
    free of f and proportional to 1 / mu: elasticities 1, 0 and 0, -1."""
    plan = load_sweep(sweep_file)
    c, mu, result = _solo(plan, 1)  # c = 1, mu = 0.6: the base robot's
    assert (c, mu) == (1.0, float(plan.robot.mu)) == (1.0, 0.6)
    t = jnp.linspace(0.0, DURATION, SAMPLES)
    env = eqx.filter_jit(nh.envelope.speed_envelope)(plan.robot, plan.scenario, plan.settings, t)
    assert nh.envelope.ENVELOPE_STATUS[int(env.status)] == "found", int(env.status)
    # Measured: 2.8e-9 relative (the search stops at rtol 1e-8).
    assert_close(env.v_star, 1.0 / np.sqrt(_peak_slip_by_hand(result, c, mu)), rtol=1e-7,
                 name="unicycle: v*", unit="1")  # fmt: skip

    metrics, params = ["energy", "peak_slip_ratio_w"], ["robot.f", "robot.mu"]
    ds = nh.sensitivities.sensitivities(plan.robot, plan.scenario, metrics, params, dt=plan.dt,
                                        settings=plan.settings)  # fmt: skip
    assert ds.attrs["status"] == "ok" and ds.attrs["robot"] == "unicycle"
    # Measured: 0.0 (bit for bit) against the solo run's summary; 1e-14 admits a reordering.
    s = result.summary
    assert_close(ds.value.values, [s.energy, s.peak_slip_ratio[0]], rtol=1e-14,
                 name="unicycle: metric values", unit="J, 1")  # fmt: skip
    # Measured: 6.3e-10 (energy against f: the f-free share of the energy above), the others
    # 0.0.
    assert_close(ds.elasticity.values, [[1.0, 0.0], [0.0, -1.0]], atol=1e-8,
                 name="unicycle: elasticities (energy, slip) x (f, mu)", unit="1")  # fmt: skip
