"""The generic layer knows no robot: a robot defined here, in the tests, runs through
`simulate`, `loads`, the netCDF writer and the figures without any change to the package.

The test robot is a unicycle: one driven wheel at A (radius r), a frictionless ball castor
at C = A - l e(gamma) that carries no force, the sensor E = A + l1 e(gamma), and a yaw moment
from a reaction wheel. q = [x_A, y_A, gamma, alpha]; constraints (no lateral slip, rolling):

    -x' sin(gamma) + y' cos(gamma) = 0,      x' cos(gamma) + y' sin(gamma) - r alpha' = 0
"""

from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import xarray as xr

import nonholo as nh
from conftest import assert_close
from nonholo.io import motion_dataset, write_dataset
from nonholo.loads import loads
from nonholo.robots.base import AbstractRobot, Actuator, Coordinate, Part, e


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


def test_a_robot_defined_in_the_tests_runs_through_everything(tmp_path):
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
