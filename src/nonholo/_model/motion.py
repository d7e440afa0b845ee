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

from .._checks import concrete
from .._types import Array, Bool, Float, Int
from .geometry import Geometry, SolverSettings, solve_path_geometry
from .robots.base import AbstractRobot
from .scenario import Scenario


class Motion(eqx.Module):
    """Kinematics of one run sampled at times ``t`` (leading axis ``n``; SI units).

    - `t` (s), `sigma` distance travelled by A (m), `v_A` (m/s), `a_A` (m/s^2)
    - `s_E`, `s_E_d`: path parameter of E (m) and its rate (m/s)
    - `q`, `qd`, `qdd`: generalised coordinates (names in `coordinate_names`) and their first
      and second time derivatives
    - `omega`: angular speeds of the robot's wheels (rad/s), shape (n, nw), in the order of
      ``robot.wheels``
    - `points`: positions of the robot's points (m), shape (n, np, 2), in the order of
      ``robot.point_parts``; `point(name)` picks one, `p_A` and `p_E` are shorthands
    - `result`: the ODE solver's verdict; `num_steps`; `ok`: solver succeeded and all finite.
      When `ok` is false every float output is NaN.
    - `robot_type`: the robot's class, whose declarations name the series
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
    omega: Float[Array, "n nw"]
    points: Float[Array, "n np 2"]
    result: dfx.RESULTS
    num_steps: Array
    ok: Bool[Array, ""]
    robot_type: type = eqx.field(static=True)

    @property
    def kind(self) -> str:
        return self.robot_type.kind

    @property
    def coordinate_names(self) -> tuple[str, ...]:
        return self.robot_type.coordinate_names

    def coord(self, name: str) -> Array:
        """Generalised coordinate by name, e.g. ``motion.coord("gamma")``."""
        return self.q[..., self._index(name)]

    def rate(self, name: str) -> Array:
        """Time derivative of a generalised coordinate."""
        return self.qd[..., self._index(name)]

    def accel(self, name: str) -> Array:
        """Second time derivative of a generalised coordinate."""
        return self.qdd[..., self._index(name)]

    def point(self, name: str) -> Array:
        """Position of a point by name (m), shape (n, 2), e.g. ``motion.point("E")``."""
        names = self.robot_type.point_names
        if name not in names:
            raise ValueError(f"no point {name!r} for {self.kind}; accepted: {names}")
        return self.points[..., names.index(name), :]

    @property
    def p_A(self) -> Array:
        return self.point("A")

    @property
    def p_E(self) -> Array:
        return self.point("E")

    def _index(self, name: str) -> int:
        try:
            return self.coordinate_names.index(name)
        except ValueError:
            raise ValueError(
                f"no coordinate {name!r} for {self.kind}; accepted: {self.coordinate_names}"
            ) from None

    def series(self) -> dict[str, tuple[Array, str, str]]:
        """Named output series: ``name -> (values, units, description)``, the variables of
        ``timeseries.nc``, built from the robot's declarations (`motion_series_specs`)."""
        specs = motion_series_specs(self.robot_type)
        return {name: (value(self), units, what) for name, value, units, what in specs}


def motion_series_specs(robot_type) -> list[tuple]:
    """``(name, value of a Motion, units, description)`` of each series of `Motion.series`,
    in order, from the robot's declarations (its reported coordinates with their rates and
    accelerations, its wheels and its points): the names and attributes are known without
    computing a run."""
    specs = [
        ("v_A", lambda m: m.v_A, "m/s", "speed of point A"),
        ("a_A", lambda m: m.a_A, "m/s^2", "acceleration of point A"),
        ("sigma", lambda m: m.sigma, "m", "distance travelled by A"),
        ("s_E", lambda m: m.s_E, "m", "path parameter (arc length) of the sensor point E"),
    ]
    for c in robot_type.coordinate_parts:
        if not c.report:
            continue
        n, what = c.name, c.description
        specs += [
            (n, lambda m, n=n: m.coord(n), c.units, what),
            (f"{n}_dot", lambda m, n=n: m.rate(n), f"{c.units}/s", f"rate of {what}"),
            (f"{n}_ddot", lambda m, n=n: m.accel(n), f"{c.units}/s^2", f"acceleration of {what}"),
        ]
    for i, w in enumerate(robot_type.wheels):
        specs.append((f"omega_{w.name}", lambda m, i=i: m.omega[..., i], "rad/s",
                      f"angular speed of {w.description}"))  # fmt: skip
    for j, p in enumerate(robot_type.point_parts):
        specs += [
            (f"x_{p.name}", lambda m, j=j: m.points[..., j, 0], "m", f"x of {p.description}"),
            (f"y_{p.name}", lambda m, j=j: m.points[..., j, 1], "m", f"y of {p.description}"),
        ]
    return specs


def kinematics_at(robot: AbstractRobot, scenario: Scenario, y, v, a, piece=None, pieces=None):
    """Observables z = (s_E, q) at geometry state y and their first and second time
    derivatives, for speed v and acceleration a of A (one sample).

    ``piece`` (may be traced) names the path piece whose heading formula applies, as the
    geometry solve chose it; at a join it decides which one-sided derivative a sample gets.
    Without it the piece follows from E's arc length (right-continuous). ``pieces``: the
    path's `PieceHeadings` where the caller formed them (default: formed here)."""
    path = scenario.path
    if piece is None:
        heading = lambda y: path.heading(y[0])
    else:
        # the piece's formula gathered once, outside the derivatives (`PieceHeadings`)
        row = (path.pieces() if pieces is None else pieces).at(piece)
        heading = lambda y: row.heading(y[0])
    rhs = lambda y: robot.geometry_rhs(y, heading(y))
    obs = lambda y: jnp.concatenate([y[:1], robot.coordinates(y, heading(y))])
    first = lambda y: jax.jvp(obs, (y,), (rhs(y),))[1]
    f = rhs(y)
    z, z1 = jax.jvp(obs, (y,), (f,))
    _, z2 = jax.jvp(first, (y,), (f,))
    zd = z1 * v
    zdd = z2 * v**2 + z1 * a
    return z, zd, zdd


def motion_at(
    robot: AbstractRobot,
    scenario: Scenario,
    geometry: Geometry,
    t: Float[Array, " n"],
    left: Bool[Array, " n"] | None = None,
    piece: Int[Array, " n"] | None = None,
) -> Motion:
    r"""The `Motion` at times ``t`` (any order) on a solved `Geometry`, without another solve.

    - ``left``: per sample, take the limit from the left where ``t`` falls on a knot of the
      profile (the acceleration of the interval that ends there) or on a join of the path.
    - ``piece``: per sample, the path piece whose formulas apply (-1: from $\sigma$ and
      ``left``), so that a sample on a join gets the one-sided derivatives of its side.

    The state at $\sigma(t)$ comes from the dense solution at the value of $\sigma$, plus
    the first-order term $f(y)(\sigma - ar\sigma)$ that is zero in value ($ar\sigma$ is
    $\sigma$ with its gradient stopped): derivatives with respect to anything that moves
    $\sigma(t)$ (profile parameters) are then exact and one-sided, from the piece's own
    vector field rather than the interpolant's.
    """
    n = t.shape[0]
    geometry = geometry.with_polynomials()
    left = jnp.zeros(n, dtype=bool) if left is None else left
    piece = -jnp.ones(n, dtype=int) if piece is None else piece
    path = scenario.path
    v, a, sigma = jax.vmap(scenario.profile.evaluate)(t, left)
    sig0 = jax.lax.stop_gradient(sigma)
    # (a sample a few ulps beyond the end, from t / c against c t, counts as reached)
    reached = sig0 <= geometry.sigma_stop * (1.0 + 1e-12)
    piece = jnp.where(piece >= 0, piece, geometry.piece(sig0, left))
    sig_eval = jnp.clip(sig0, 0.0, jnp.minimum(geometry.sigma_end, geometry.sigma_stop))
    y0 = jax.vmap(geometry.state)(sig_eval)
    pieces = path.pieces()
    f = jax.vmap(lambda y, i: robot.geometry_rhs(y, pieces.heading(y[0], i)))(y0, piece)
    y = y0 + f * (sigma - sig0)[:, None]
    z, zd, zdd = jax.vmap(
        lambda y, v, a, i: kinematics_at(robot, scenario, y, v, a, i, pieces)
    )(y, v, a, piece)
    q, qd, qdd = z[:, 1:], zd[:, 1:], zdd[:, 1:]
    omega = jax.vmap(robot.wheel_speeds)(q, qd)
    pts = jax.vmap(robot.points)(q)
    points = jnp.stack([pts[name] for name in robot.point_names], axis=1)
    floats = dict(
        t=t, sigma=sigma, v_A=v, a_A=a, s_E=z[:, 0], s_E_d=zd[:, 0], q=q, qd=qd, qdd=qdd,
        omega=omega, points=points,
    )  # fmt: skip
    finite = jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in floats.values()]))
    result = dfx.RESULTS.where(geometry.feasible, geometry.result, dfx.RESULTS.event_occurred)
    ok = (result == dfx.RESULTS.successful) & finite & jnp.all(reached)
    floats = {k: jnp.where(ok, x, jnp.nan) for k, x in floats.items()}
    return Motion(**floats, result=result, num_steps=geometry.num_steps, ok=ok,
                  robot_type=type(robot))  # fmt: skip


def check_times(t, where: str = "simulate") -> Array:
    """``t`` as a float array, refused (ValueError naming ``where``) unless it is a finite,
    strictly increasing, non-empty 1-D array starting at or after 0 s."""
    t = jnp.asarray(t, dtype=float)
    if t.ndim != 1 or t.shape[0] < 1:
        raise ValueError(f"{where}: t must be a non-empty 1-D array of times, got shape {t.shape}")
    tn = concrete(t)
    if tn is not None:
        if not np.all(np.isfinite(tn)):
            raise ValueError(f"{where}: t must be finite")
        if np.any(np.diff(tn) <= 0):
            raise ValueError(f"{where}: t must be strictly increasing")
        if tn[0] < 0:
            raise ValueError(f"{where}: t must start at or after 0 s, got {tn[0]}")
    return t


def simulate(
    robot: AbstractRobot, scenario: Scenario, t: Float[Array, " n"], settings: SolverSettings
) -> Motion:
    """Kinematics of ``robot`` along ``scenario`` sampled at the increasing times ``t`` (s).

    Pure and jittable; ``jax.vmap`` it over robots, scenarios or both to sweep parameters.
    A run whose path is too tight for the robot stops where its kinematics turns singular
    (``result`` is ``event_occurred``, ``ok`` is false, outputs NaN); see
    `nonholo.Geometry`.
    """
    t = check_times(t)
    sigma_end = scenario.profile.distance(t[-1])
    geometry = solve_path_geometry(robot, scenario.path, sigma_end, settings)
    return motion_at(robot, scenario, geometry, t)
