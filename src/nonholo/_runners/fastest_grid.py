"""The fastest slip-safe profile of many runs at once: `nonholo.fastest.fastest_solution` under
one `jax.vmap`, `FASTEST_CHUNK` runs per call of one compiled program.

`solve_points` is the batching both verbs share: ``nonholo envelope`` with ``fastest = true``
(every grid point, `envelope_grid.compute_fastest`) and ``nonholo sweep`` with ``[outputs]
fastest = true`` (`sweep_fastest`: every distinct run of a sweep, after its chunks). A
sweep's profile axes (``profile.*``) do not move the fastest profile (it replaces the
profile), so runs that differ only in them share one search.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._model.params import apply
from .compute import VariableInfo

#: Profiles per call of the vmapped program (its batch shape: the last call is padded).
FASTEST_CHUNK = 16


def solve_points(plan, points, n: int, margin: float, motor_torque_limits=None,
                 motor_speed_limits=None):  # fmt: skip
    """Yield ``(indices, solutions, scenarios)`` for the parameter assignments ``points``
    (a list of ``{dotted name: value}`` applied to ``plan``'s robot and scenario), in
    batches of `FASTEST_CHUNK`: the batched `FastestSolution` (leading axis the batch; the
    padding's entries after ``len(indices)``) and each point's scenario."""
    from .._analyses.fastest import fastest_solution
    from .._model.scenario import Scenario
    from .._programs import path_rows

    rows = path_rows(len(plan.scenario.path.segments))
    settings = plan.settings
    margin, v_cap = jnp.asarray(float(margin)), jnp.asarray(5.0)
    as_array = lambda x: None if x is None else jnp.asarray([float(v) for v in x])  # noqa: E731
    limits, speeds = as_array(motor_torque_limits), as_array(motor_speed_limits)

    def point(values):
        robot, sc = apply(plan.robot, plan.scenario,
                          {k: jnp.asarray(v) for k, v in values.items()})  # fmt: skip
        return sc, (robot, Scenario(sc.path.table(rows), sc.profile))

    if not points:
        return
    _, static = eqx.partition(point(points[0])[1], eqx.is_array)

    @jax.jit
    def solve(arrays):
        def one(a):
            robot, sc = eqx.combine(a, static)
            return fastest_solution(robot, sc, settings, n, margin, None, v_cap, limits,
                                    speeds)  # fmt: skip

        return jax.vmap(one)(arrays)

    for start in range(0, len(points), FASTEST_CHUNK):
        idx = list(range(start, min(start + FASTEST_CHUNK, len(points))))
        made = [point(points[i]) for i in idx]
        pad = made + [made[-1]] * (FASTEST_CHUNK - len(made))  # one shape for all calls
        arrays = [eqx.partition(m[1], eqx.is_array)[0] for m in pad]
        sol = solve(jax.tree.map(lambda *x: jnp.stack(x), *arrays))
        yield idx, sol, [m[0] for m in made]


def _cone_names(robot) -> list[str]:
    """Names of the robot's friction cones: its wheel contacts where there is one cone per
    contact (the default axle split), else ``cone_<i>``."""
    from .._analyses.fastest import friction_cones_count

    nc = friction_cones_count(robot)
    contacts = list(robot.wheel_contacts)
    return contacts if nc == len(contacts) else [f"cone_{i}" for i in range(nc)]


def post_variables(plan) -> dict[str, VariableInfo]:
    """The variables ``[outputs] fastest = true`` adds to a sweep's store (none without)."""
    if not getattr(plan, "fastest", False):
        return {}
    from .._analyses.fastest import FastestStatus

    cones = _cone_names(plan.robot)
    names = FastestStatus.NAMES
    return {
        "fastest_travel_time": VariableInfo(
            "float64", "s", "travel time of the fastest slip-safe profile, rest to rest", {}),
        "fastest_peak_speed": VariableInfo(
            "float64", "m/s", "peak speed of A on the fastest slip-safe profile", {}),
        "fastest_binding_wheel": VariableInfo(
            "int8", "1", "wheel whose friction limit binds the fastest profile over the "
            "longest distance", {"flag_values": list(range(len(cones) + 1)),
                                 "flag_meanings": " ".join([*cones, "none"])}),
        "fastest_status": VariableInfo(
            "int8", "1", "why the fastest profile was or was not found",
            {"flag_values": list(range(len(names))), "flag_meanings": " ".join(names)}),
    }  # fmt: skip


def distinct_points(plan) -> tuple[list[dict], np.ndarray]:
    """The distinct combinations of ``plan``'s non-profile axes, as parameter assignments,
    and the index of each run's (flat, C order of ``plan.shape``)."""
    keep = [a for a in plan.axes if a.kind != "profile"]
    if not keep:
        return [{}], np.zeros(int(plan.num_runs), dtype=int)
    values = plan.run_values()
    cols = np.stack([np.asarray(values[a.param], float) for a in keep], -1)
    unique, inverse = np.unique(cols, axis=0, return_inverse=True)
    points = [{a.param: float(u[j]) for j, a in enumerate(keep)} for u in unique]
    return points, np.asarray(inverse).reshape(-1)


def sweep_fastest(plan, *, progress=None) -> dict[str, np.ndarray]:
    """`post_variables` of every run of ``plan`` (arrays of ``plan.shape``): the fastest
    profile of each distinct combination of the non-profile axes, searched once and shared
    by the runs that differ only in profile axes, under the plan's motor limits (``[outputs]
    fastest_motor_torque_limits`` and ``fastest_motor_speed_limits``). ``progress(done,
    total)`` after each batch."""
    from .._analyses.fastest import FastestStatus

    points, inverse = distinct_points(plan)
    nc = len(_cone_names(plan.robot))
    T = np.full(len(points), np.nan)
    peak = np.full(len(points), np.nan)
    wheel = np.full(len(points), nc, dtype=np.int8)
    status = np.zeros(len(points), dtype=np.int8)
    limits = (getattr(plan, "fastest_motor_torque_limits", None),
              getattr(plan, "fastest_motor_speed_limits", None))  # fmt: skip
    for idx, sol, _ in solve_points(plan, points, plan.fastest_points, 1e-3, *limits):
        m = len(idx)
        st = np.asarray(sol.status)[:m]
        ok = (st == FastestStatus.FOUND) | (st == FastestStatus.NOT_CONVERGED)
        status[idx] = st
        T[idx] = np.where(ok, np.asarray(sol.t)[:m, -1], np.nan)
        peak[idx] = np.where(ok, np.max(np.asarray(sol.v)[:m], axis=1), np.nan)
        share = np.asarray(sol.binding_share)[:m]
        wheel[idx] = np.where(ok & (np.max(share, axis=1) > 0), np.argmax(share, axis=1), nc)
        if progress is not None:
            progress(idx[-1] + 1, len(points))
    shape = tuple(int(s) for s in plan.shape)
    return {"fastest_travel_time": T[inverse].reshape(shape),
            "fastest_peak_speed": peak[inverse].reshape(shape),
            "fastest_binding_wheel": wheel[inverse].reshape(shape),
            "fastest_status": status[inverse].reshape(shape)}  # fmt: skip
