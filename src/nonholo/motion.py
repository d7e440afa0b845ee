r"""Time series of the robot's motion along a scenario.

With the geometry $y(\sigma)$ solved in distance, a sample at time $t$ takes
$\sigma(t), v(t), a(t)$ from the speed profile and the chain rule:

    dz/dt   = z'(sigma) v,      d2z/dt2 = z''(sigma) v^2 + z'(sigma) a

for every observable $z = (s_E, q)$, where $z' = J_z f$ and $z'' = d(J_z f)/d\sigma$ along
the ODE's vector field $f = dy/d\sigma$, both by forward-mode autodiff (exact derivatives of
the model, never finite differences of sampled output).
"""

from __future__ import annotations

import diffrax as dfx
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._types import Array, Bool, Float
from .geometry import GeometrySolution, SolverSettings, solve_geometry
from .robots.base import AbstractRobot
from .scenario import Scenario


class Motion(eqx.Module):
    """Kinematics of one run sampled at times ``t`` (leading axis ``n``; SI units).

    - `t` (s), `sigma` distance travelled by A (m), `v_A` (m/s), `a_A` (m/s^2)
    - `s_E`, `s_E_d`: path parameter of E (m) and its rate (m/s)
    - `q`, `qd`, `qdd`: generalised coordinates (names in `coordinate_names`) and their first
      and second time derivatives
    - `omega`: angular speeds of wheels 2, 3, 4 (rad/s), shape (n, 3)
    - `p_A`, `p_E`, `p_4`: positions of A, E and wheel 4 (m), shape (n, 2)
    - `result`: the ODE solver's verdict; `num_steps`; `ok`: solver succeeded and all finite.
      When `ok` is false every float output is NaN.
    """

    t: Float[Array, " n"]
    sigma: Float[Array, " n"]
    v_A: Float[Array, " n"]
    a_A: Float[Array, " n"]
    s_E: Float[Array, " n"]
    s_E_d: Float[Array, " n"]
    q: Float[Array, "n nq"]
    qd: Float[Array, "n nq"]
    qdd: Float[Array, "n nq"]
    omega: Float[Array, "n 3"]
    p_A: Float[Array, "n 2"]
    p_E: Float[Array, "n 2"]
    p_4: Float[Array, "n 2"]
    result: dfx.RESULTS
    num_steps: Array
    ok: Bool[Array, ""]
    coordinate_names: tuple[str, ...] = eqx.field(static=True)
    kind: str = eqx.field(static=True)

    def coord(self, name: str) -> Array:
        """Generalised coordinate by name, e.g. ``motion.coord("gamma")``."""
        return self.q[..., self._index(name)]

    def rate(self, name: str) -> Array:
        """Time derivative of a generalised coordinate."""
        return self.qd[..., self._index(name)]

    def accel(self, name: str) -> Array:
        """Second time derivative of a generalised coordinate."""
        return self.qdd[..., self._index(name)]

    def _index(self, name: str) -> int:
        try:
            return self.coordinate_names.index(name)
        except ValueError:
            raise ValueError(
                f"no coordinate {name!r} for {self.kind}; accepted: {self.coordinate_names}"
            ) from None

    def series(self) -> dict[str, tuple[Array, str, str]]:
        """Named output series: ``name -> (values, units, description)``, the variables of
        ``timeseries.nc``."""
        out = {
            "v_A": (self.v_A, "m/s", "speed of point A"),
            "a_A": (self.a_A, "m/s^2", "acceleration of point A"),
            "sigma": (self.sigma, "m", "distance travelled by A"),
            "s_E": (self.s_E, "m", "path parameter (arc length) of the sensor point E"),
            "gamma": (self.coord("gamma"), "rad", "frame yaw"),
            "gamma_dot": (self.rate("gamma"), "rad/s", "frame yaw rate"),
            "gamma_ddot": (self.accel("gamma"), "rad/s^2", "frame yaw acceleration"),
        }
        if "phi" in self.coordinate_names:
            out["phi"] = (self.coord("phi"), "rad", "steering angle of wheel 4")
            out["phi_dot"] = (self.rate("phi"), "rad/s", "steering rate")
            out["phi_ddot"] = (self.accel("phi"), "rad/s^2", "steering acceleration")
        if "beta" in self.coordinate_names:
            out["beta"] = (self.coord("beta"), "rad", "swivel angle of the trailing wheel 4")
            out["beta_dot"] = (self.rate("beta"), "rad/s", "swivel rate of wheel 4")
        for i, w in enumerate(("2", "3", "4")):
            side = {"2": "driven wheel 2 (left)", "3": "driven wheel 3 (right)", "4": "wheel 4"}
            out[f"omega_{w}"] = (self.omega[..., i], "rad/s", f"angular speed of {side[w]}")
        for key, p, what in (
            ("A", self.p_A, "axle midpoint A"),
            ("E", self.p_E, "sensor point E"),
            ("4", self.p_4, "wheel 4"),
        ):
            out[f"x_{key}"] = (p[..., 0], "m", f"x of {what}")
            out[f"y_{key}"] = (p[..., 1], "m", f"y of {what}")
        return out


def kinematics_at(robot: AbstractRobot, scenario: Scenario, y, v, a):
    """Observables z = (s_E, q) at geometry state y and their first and second time
    derivatives, for speed v and acceleration a of A (one sample)."""
    path = scenario.path
    rhs = lambda y: robot.geometry_rhs(y, path.heading(y[0]))
    obs = lambda y: jnp.concatenate([y[:1], robot.coordinates(y, path.heading(y[0]))])
    first = lambda y: jax.jvp(obs, (y,), (rhs(y),))[1]
    f = rhs(y)
    z, z1 = jax.jvp(obs, (y,), (f,))
    _, z2 = jax.jvp(first, (y,), (f,))
    zd = z1 * v
    zdd = z2 * v**2 + z1 * a
    return z, zd, zdd


def motion_from_geometry(
    robot: AbstractRobot, scenario: Scenario, t: Float[Array, " n"], geo: GeometrySolution
) -> Motion:
    """Build the `Motion` at times ``t`` from a geometry solved at ``sigma(t)``."""
    v, a, sigma = jax.vmap(scenario.profile.evaluate)(t)
    z, zd, zdd = jax.vmap(lambda y, v, a: kinematics_at(robot, scenario, y, v, a))(geo.y, v, a)
    q, qd, qdd = z[:, 1:], zd[:, 1:], zdd[:, 1:]
    omega = jax.vmap(robot.wheel_speeds)(q, qd)
    pts = jax.vmap(robot.points)(q)
    floats = dict(
        t=t, sigma=sigma, v_A=v, a_A=a, s_E=z[:, 0], s_E_d=zd[:, 0], q=q, qd=qd, qdd=qdd,
        omega=omega, p_A=pts["A"], p_E=pts["E"], p_4=pts["4"],
    )  # fmt: skip
    finite = jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in floats.values()]))
    ok = (geo.result == dfx.RESULTS.successful) & finite
    floats = {k: jnp.where(ok, x, jnp.nan) for k, x in floats.items()}
    return Motion(
        **floats,
        result=geo.result,
        num_steps=geo.num_steps,
        ok=ok,
        coordinate_names=robot.coordinate_names,
        kind=robot.kind,
    )


def simulate(
    robot: AbstractRobot, scenario: Scenario, t: Float[Array, " n"], settings: SolverSettings
) -> Motion:
    """Kinematics of ``robot`` along ``scenario`` sampled at the increasing times ``t`` (s).

    Pure and jittable; ``jax.vmap`` it over robots, scenarios or both to sweep parameters.
    """
    t = jnp.asarray(t, dtype=float)
    if t.ndim != 1 or t.shape[0] < 1:
        raise ValueError(f"simulate: t must be a non-empty 1-D array of times, got shape {t.shape}")
    if not isinstance(t, jax.core.Tracer):
        tn = np.asarray(t)
        if not np.all(np.isfinite(tn)):
            raise ValueError("simulate: t must be finite")
        if np.any(np.diff(tn) <= 0):
            raise ValueError("simulate: t must be strictly increasing")
        if tn[0] < 0:
            raise ValueError(f"simulate: t must start at or after 0 s, got {tn[0]}")
    sigma = jax.vmap(scenario.profile.distance)(t)
    geo = solve_geometry(robot, scenario, sigma, settings)
    return motion_from_geometry(robot, scenario, t, geo)
