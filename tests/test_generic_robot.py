"""The generic layer knows no robot: a robot defined here, in the tests, runs without any
change to the package through `simulate`, `loads`, the netCDF writer and the figures, through
`nonholo.run` (the summary) and a sweep (registered in `nonholo.robots.ROBOTS`, the
sweep configs' registry of robot kinds, for the test's duration), and (slow) through
`nonholo.envelope.speed_envelope` and `nonholo.sensitivities`, each checked against closed
forms of the unicycle.

The test robot is a unicycle: one driven wheel at A (radius r), a frictionless ball castor
at C = A - l e(gamma) that carries no force, the sensor E = A + l1 e(gamma), and a yaw moment
from a reaction wheel. q = [x_A, y_A, gamma, alpha]; constraints (no lateral slip, rolling):

    -x' sin(gamma) + y' cos(gamma) = 0,      x' cos(gamma) + y' sin(gamma) - r alpha' = 0

Its mass sits at A and the castor carries nothing, so the ground force on the wheel is m a_A:
m v' along the wheel and m v gamma' across it (rolling resistance is a moment f m g on the
spin, not a ground force).
"""

from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import xarray as xr

import nonholo as nh
from conftest import assert_close
from nonholo._evaluation.runs import OK, run
from nonholo._files.datasets import motion_dataset, write_dataset
from nonholo._files.sweep_file import sweep_from_dict
from nonholo._model.loads import loads
from nonholo._model.params import apply
from nonholo._model.robots import ROBOTS
from nonholo._model.robots.base import AbstractRobot, Actuator, Coordinate, Part, e
from nonholo._runners.compute import Evaluator


def _f():
    return eqx.field(converter=lambda x: jnp.asarray(x, dtype=float))


class Unicycle(AbstractRobot):
    r: jax.Array = _f()
    l1: jax.Array = _f()
    l: jax.Array = _f()
    m: jax.Array = _f()
    I_z: jax.Array = _f()
    I_w: jax.Array = _f()
    f: jax.Array = _f()
    mu: jax.Array = _f()
    g: jax.Array = _f()
    sign_width: jax.Array = _f()

    kind: ClassVar[str] = "unicycle"
    state_names: ClassVar[tuple[str, ...]] = ("s_E", "x_A", "y_A", "gamma", "alpha")
    coordinate_parts: ClassVar[tuple[Coordinate, ...]] = (
        Coordinate("x_A", "m", "x of the wheel contact A"),
        Coordinate("y_A", "m", "y of the wheel contact A"),
        Coordinate("gamma", "rad", "frame yaw", report=True),
        Coordinate("alpha", "rad", "wheel spin angle"),
    )
    wheels: ClassVar[tuple[Part, ...]] = (Part("w", "the driven wheel"),)
    point_parts: ClassVar[tuple[Part, ...]] = (
        Part("A", "wheel contact A"),
        Part("E", "sensor point E"),
        Part("C", "ball castor C"),
    )
    actuators: ClassVar[tuple[Actuator, ...]] = (
        Actuator("tau_w", "wheel_torque", "wheel_motor_torque", "drive moment of the wheel"),
        Actuator("tau_yaw", "yaw_torque", None, "yaw moment of the reaction wheel"),
    )
    contacts: ClassVar[tuple[Part, ...]] = (Part("w", "the driven wheel"),)
    smooth_sign_coordinates: ClassVar[tuple[str, ...]] = ("alpha",)
    kinematic_fields: ClassVar[tuple[str, ...]] = ("r", "l1")  # what its geometry depends on

    def initial_state(self, path, s0):
        s0 = jnp.asarray(s0, dtype=float)
        theta = path.heading(s0)
        p = path.position(s0) - self.l1 * e(theta)
        zero = jnp.zeros_like(theta)
        return jnp.stack([s0, p[0], p[1], theta, zero])

    def geometry_rhs(self, y, theta_p):
        theta = theta_p - y[3]
        return jnp.stack([1.0 / jnp.cos(theta), jnp.cos(y[3]), jnp.sin(y[3]),
                          jnp.tan(theta) / self.l1, 1.0 / self.r + 0.0 * theta])  # fmt: skip

    def coordinates(self, y, theta_p):
        return y[1:]

    def wheel_speeds(self, q, qd):
        return qd[3:4]

    def points(self, q):
        return {"A": q[:2], "E": q[:2] + self.l1 * e(q[2]), "C": q[:2] - self.l * e(q[2])}

    def constraints(self, q):
        c, s = jnp.cos(q[2]), jnp.sin(q[2])
        z = jnp.zeros_like(c)
        return jnp.stack([jnp.stack([-s, c, z, z]), jnp.stack([c, s, z, -self.r + z])])

    def load_constraints(self, q):
        return self.constraints(q)

    def kinetic_energy(self, q, qd):
        return 0.5 * (self.m * (qd[0] ** 2 + qd[1] ** 2) + self.I_z * qd[2] ** 2
                      + self.I_w * qd[3] ** 2)  # fmt: skip

    def passive_forces(self, q, qd):
        z = jnp.zeros_like(q[0])
        return jnp.stack([z, z, z, -self.normal_loads()[0] * self.f * self.smooth_sign(qd[3])])

    def actuation(self):
        return jnp.zeros((4, 2)).at[3, 0].set(1.0).at[2, 1].set(1.0)

    def contact_forces(self, q, lam):
        # lam[0]: lateral force (constraint row 0 is the body-lateral direction);
        # lam[1]: along the wheel (row 1 is the heading direction).
        return {"w": jnp.stack([lam[1], lam[0]])}

    def normal_loads(self):
        return jnp.stack([self.m * self.g])

    def gear_ratios(self):
        return jnp.stack([jnp.asarray(10.0), jnp.asarray(1.0)])

    def drive_torque(self, u):
        return u[..., 0]


def _unicycle():
    return Unicycle(r=0.1, l1=0.25, l=0.2, m=12.0, I_z=0.4, I_w=0.01, f=0.002, mu=0.6, g=9.81,
                    sign_width=1e-3)  # fmt: skip


def test_a_robot_defined_in_the_tests_runs_through_simulate_loads_files_and_figures(tmp_path):
    robot = _unicycle()
    sc = nh.paper_scenario()
    t = jnp.linspace(0.0, 40.0, 801)
    m = eqx.filter_jit(nh.simulate)(robot, sc, t, nh.PRECISE)
    L = eqx.filter_jit(loads)(robot, m)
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

    ds = motion_dataset(m, robot, "paper", L)
    for name in ("omega_w", "x_C", "y_C", "gamma_dot", "wheel_torque", "wheel_motor_torque",
                 "yaw_torque", "slip_ratio_w", "friction_limit_w", "sign_regularised"):  # fmt: skip
        assert name in ds, f"{name} missing from the unicycle's dataset"
    assert "phi" not in ds and "omega_2" not in ds and "x_4" not in ds
    write_dataset(ds, tmp_path / "timeseries.nc")
    back = xr.open_dataset(tmp_path / "timeseries.nc")
    assert back.attrs["robot"] == "unicycle"
    assert_close(back.yaw_torque.values, np.asarray(L.u[:, 1]), atol=0.0,
                 name="yaw torque through netCDF", unit="N m")  # fmt: skip

    from nonholo import plotting

    written = plotting.run_figures(ds, robot, sc.path, tmp_path)
    assert [p.name for p in written] == ["fig5_path.png", "kinematics.png", "fig8_loads.png"]
    for p in written:
        assert p.stat().st_size > 10_000, f"{p.name} missing or empty"


# -- the summary, a sweep, the envelope and the sensitivities --------------------------------
#: A short run in a sweep file's terms: a line of 0.5 m, a quarter circle of 1 m to the left, a
#: line of 1 m; A from rest to 0.5 m/s in 1 s, 3 s at 0.5 m/s, to rest in 1 s (2.0 m); 41
#: instants. Axes: the speed scale c and mu (a 2 x 2 grid).
SHORT = {
    "robot": {"kind": "unicycle"},
    "scenario": {
        "path": {"segments": [
            {"kind": "line", "length": 0.5},
            {"kind": "arc", "radius": 1.0, "angle_deg": 90.0, "turn": "left"},
            {"kind": "line", "length": 1.0},
        ]},
        "profile": {"kind": "knots", "t": [0.0, 1.0, 4.0, 5.0], "v": [0.0, 0.5, 0.5, 0.0]},
    },
    "sampling": {"dt": 0.125},
    "solver": {"rtol": 1e-10, "atol": 1e-10},
    "axes": [{"param": "profile.speed_scale", "label": "c", "values": [1.0, 2.0]},
             {"param": "robot.mu", "label": "mu", "values": [0.3, 0.6]}],
}  # fmt: skip
DISTANCE, BRAKING, ACCEL, DURATION = 2.0, 4.0, 0.5, 5.0  # m, s, m/s^2, s (at c = 1)

run_jit = eqx.filter_jit(run)


def _short_plan(monkeypatch):
    """The sweep plan of `SHORT`, the unicycle registered as a robot kind while the test runs
    (sweep configs name their robot by kind, `nonholo.robots.ROBOTS`)."""
    monkeypatch.setitem(ROBOTS, "unicycle", _unicycle)
    return sweep_from_dict(SHORT)


def _solo(plan, r, n):
    """Run ``r`` of the plan computed on its own (`nonholo.run`, its parameters set
    by `apply`) on ``n`` instants over its duration: (c, mu, the `Run`)."""
    values = {p: float(v[r]) for p, v in plan.run_values().items()}
    robot, sc = apply(plan.robot, plan.scenario, {p: jnp.asarray(v) for p, v in values.items()})
    t = jnp.linspace(0.0, sc.profile.duration, n)
    return values["profile.speed_scale"], values["robot.mu"], run_jit(robot, sc, t, plan.settings)


def _peak_slip_by_hand(result, c, mu):
    """|m a_A| / (mu m g) where the braking (ACCEL c^2) sets in, at t = BRAKING / c (a grid
    instant), with the run's own speed v and frame rate gamma' there: a_A = (-ACCEL c^2,
    v gamma') in body axes."""
    m, _ = result.grid()
    i = int(np.argmin(np.abs(np.asarray(m.t) - BRAKING / c)))
    v, gd = float(m.v_A[i]), float(m.rate("gamma")[i])
    return float(np.hypot(ACCEL * c**2, v * gd)) / (mu * 9.81)


def test_the_unicycle_runs_through_the_summary_and_a_sweep(monkeypatch):
    """The sweep of `SHORT` against each run on its own, and each run's summary against the
    unicycle's closed forms: from rest to rest the actuators' energy is the rolling
    resistance's work f m g sigma / r (the yaw moment and the spin inertia give back what they
    take); the peak slip ratio sits where the braking sets in (`_peak_slip_by_hand`); the
    travel time is 5 / c s."""
    plan = _short_plan(monkeypatch)
    assert plan.robot_kind == "unicycle" and plan.num_runs == 4
    ev = Evaluator(plan)
    assert ev.num_chunks == 1
    swept = ev.evaluate(0)
    robot = plan.robot
    work = float(robot.f * robot.m * robot.g) * DISTANCE / float(robot.r)  # 4.7088 J
    for r in range(plan.num_runs):
        c, mu, result = _solo(plan, r, ev.num_samples)
        s, what = result.summary, f"unicycle run {r} (c = {c}, mu = {mu})"
        assert int(s.status) == OK == int(swept["status"][r]), what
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
        # The sweep's results (a speed family per geometry, mu rescaled) against the solo
        # run's. Measured: 2.0e-16 relative at most.
        for name, solo in (
            ("peak_slip_ratio_w", s.peak_slip_ratio[0]),
            ("energy", s.energy),
            ("peak_wheel_torque", s.peak_torque[0]),
            ("peak_yaw_torque", s.peak_torque[1]),
            ("rms_wheel_motor_torque", s.rms_motor_torque[0]),
            ("peak_power", s.peak_power),
            ("travel_time", s.travel_time),
        ):
            assert_close(swept[name][r], solo, rtol=1e-14, name=f"{what}: swept {name}",
                         unit="SI")  # fmt: skip


@pytest.mark.slow  # two programs of their own (the envelope's search, forward-mode
# sensitivities), ~1.5 min here
def test_the_unicycle_runs_through_the_envelope_and_the_sensitivities(monkeypatch):
    """Every ground force is m a_A, so in the run played c times as fast it is c^2 times its
    value at c = 1 at every sample, and the unicycle cannot tip (no load transfer): its
    slip-safe speed scale is v* = 1 / sqrt(peak slip ratio at c = 1). The energy
    f m g sigma / r is proportional to f and free of mu, the peak slip ratio m |a_A| / (mu m g)
    free of f and proportional to 1 / mu: elasticities 1, 0 and 0, -1."""
    from nonholo import sensitivities as S
    from nonholo._analyses.envelope import FOUND, speed_envelope

    plan = _short_plan(monkeypatch)
    n = Evaluator(plan).num_samples
    c, mu, result = _solo(plan, 1, n)  # c = 1, mu = 0.6: the base robot's
    assert (c, mu) == (1.0, float(plan.robot.mu)) == (1.0, 0.6)
    t = jnp.linspace(0.0, DURATION, n)
    env = eqx.filter_jit(speed_envelope)(plan.robot, plan.scenario, plan.settings, t)
    assert int(env.status) == FOUND, int(env.status)
    # Measured: 2.8e-9 relative (the search stops at rtol 1e-8).
    assert_close(env.v_star, 1.0 / np.sqrt(_peak_slip_by_hand(result, c, mu)), rtol=1e-7,
                 name="unicycle: v*", unit="1")  # fmt: skip

    metrics, params = ["energy", "peak_slip_ratio_w"], ["robot.f", "robot.mu"]
    ds = S.sensitivities(plan.robot, plan.scenario, metrics, params, dt=plan.dt,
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
