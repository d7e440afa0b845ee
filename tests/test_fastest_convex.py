"""The fastest profile is optimal: its travel time against a convex reference on the same grid
and the same cones. The discretised minimum-time problem in u = v^2 (Verscheure et al. 2009,
"Time-optimal path tracking for robots: a convex optimization approach"; Lipp and Boyd 2014)
is a second-order cone program: variables u_i >= 0 at the knots and a_i on the intervals with
u_{i+1} = u_i + 2 h_i a_i, rest at both ends, every required cone ||F|| <= mu N, tip half-plane
and motor limit at both ends of each interval on both sides of each knot (affine in (u, a) with
the coefficients the search uses), and the travel time sum 2 h_i / (sqrt(u_i) + sqrt(u_{i+1}))
minimised through c_i <= sqrt(u_i). cvxpy with the Clarabel interior-point solver solves it;
the search (backward and forward passes over bisections) is the code under test."""

from __future__ import annotations

import warnings

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest

import nonholo as nh
from nonholo._analyses.fastest import _fastest_solution, _problem, _vertices, profile_of
from nonholo._evaluation.runs import run
from nonholo._model.geometry import SolverSettings

cp = pytest.importorskip("cvxpy")
pytest.importorskip("clarabel")

SETTINGS = SolverSettings(1e-10, 1e-10)
VERBOSE = False
N = 401  # uniform knots (the joins added): the program of test_fastest.py for the C80


def _clothoid_scenario():
    """An S-curve with clothoid transitions that no shipped file holds."""
    k = 1.0 / 2.5
    segs = [nh.Line(1.5), nh.Clothoid(2.0, 0.0, k), nh.Arc(2.5, np.deg2rad(50.0), "left"),
            nh.Clothoid(2.0, k, -k), nh.Arc(2.5, np.deg2rad(40.0), "right"),
            nh.Clothoid(1.5, -k, 0.0), nh.Line(2.0)]  # fmt: skip
    return nh.Scenario(nh.Path(segs), nh.paper_scenario().profile)


def _reference_time(pb, sol, limited: bool) -> float:
    """The SOCP's optimal travel time on ``pb``'s grid and cones, with the vertices that
    ``sol``'s final low-speed flags require."""
    m = int(sol.count)
    sigma = np.asarray(pb.sigma)[:m]
    h = np.diff(sigma)
    c = jax_tree_numpy(pb.coef)
    on = np.asarray(_vertices(sol.low_speed, pb.verts))[:m]  # (m, 2, nv, k), NaN: not required
    mu = float(pb.mu)
    limits = np.asarray(pb.limits)
    u = cp.Variable(m)
    a = cp.Variable(m - 1)
    root = cp.Variable(m)
    cons = [u >= 0, u <= np.asarray(pb.u_cap)[:m], u[0] == 0, u[m - 1] == 0, root >= 0,
            root <= cp.sqrt(u), u[1:] == u[:-1] + 2.0 * cp.multiply(h, a)]  # fmt: skip
    # A knot's two sides differ only at joins: elsewhere the right side's constraints would
    # repeat the left's, a degenerate program for the interior-point method.
    differs = np.zeros((m, 2), bool)
    differs[:, 0] = True
    for name in ("F", "N", "T", "U", "Pj", "Uj"):
        x = c[name][:m]
        differs[:, 1] |= np.any((x[:, 0] != x[:, 1]).reshape(m, -1), axis=1)
    differs[:, 1] |= np.any((np.nan_to_num(on[:, 0], nan=-1.0) != np.nan_to_num(
        on[:, 1], nan=-1.0)).reshape(m, -1), axis=1)  # fmt: skip
    intervals = np.arange(m - 1)
    for end in (0, 1):
        knots = intervals + end
        uj, ai = u[knots], a
        for side in (0, 1):
            keep = differs[knots, side]
            F, Nn, T, U = (x[knots, side] for x in (c["F"], c["N"], c["T"], c["U"]))
            Pj, Uj = c["Pj"][knots, side], c["Uj"][knots, side]
            # tip: T0 + u T1 + a T2 >= 0 for every wheel
            for wheel in range(T.shape[-1]):
                wt = 1.0 / (np.abs(T[keep, 0, wheel]) + 1.0)
                cons.append(wt * T[keep, 0, wheel] + cp.multiply(wt * T[keep, 1, wheel],
                            uj[np.flatnonzero(keep)]) + cp.multiply(wt * T[keep, 2, wheel],
                            ai[np.flatnonzero(keep)]) >= 0)  # fmt: skip
            for r in range(on.shape[2]):
                fac = on[knots, side, r]  # (m - 1, k)
                need = ~np.any(np.isnan(fac), axis=1) & keep
                if not need.any():
                    continue
                fac = np.nan_to_num(fac)[need]
                sel = np.flatnonzero(need)
                us, as_ = uj[sel], ai[sel]
                # each knot's cones in units of its largest load (a conditioning of the
                # program for the solver; the constraints are the same)
                w = 1.0 / (mu * np.max(np.abs(Nn[need, 0]), axis=-1) + 1.0)  # (q,)
                F0 = F[need, 0] + np.einsum("ik,ikcd->icd", fac, Pj[need])  # (q, nc, 2)
                for cone in range(F.shape[2]):
                    fx = w * F0[:, cone, 0] + cp.multiply(w * F[need, 1, cone, 0], us) + \
                        cp.multiply(w * F[need, 2, cone, 0], as_)  # fmt: skip
                    fy = w * F0[:, cone, 1] + cp.multiply(w * F[need, 1, cone, 1], us) + \
                        cp.multiply(w * F[need, 2, cone, 1], as_)  # fmt: skip
                    load = mu * (w * Nn[need, 0, cone] + cp.multiply(w * Nn[need, 1, cone], us)
                                 + cp.multiply(w * Nn[need, 2, cone], as_))  # fmt: skip
                    cons.append(cp.SOC(load, cp.vstack([fx, fy]), axis=0))
                if limited:
                    U0 = U[need, 0] + np.einsum("ik,ikj->ij", fac, Uj[need])
                    for j in range(U.shape[-1]):
                        if not np.isfinite(limits[j]):
                            continue
                        wm = 1.0 / limits[j]
                        mom = wm * U0[:, j] + cp.multiply(wm * U[need, 1, j], us) + cp.multiply(
                            wm * U[need, 2, j], as_)  # fmt: skip
                        cons += [mom <= 1.0, mom >= -1.0]
    time = cp.sum(cp.multiply(2.0 * h, cp.inv_pos(root[:-1] + root[1:])))
    problem = cp.Problem(cp.Minimize(time), cons)
    # Clarabel through cvxpy's reduction chain, keeping its own solution: its primal and dual
    # objectives bound the optimum from both sides, whatever status it ends with (the
    # canonical objective is the travel time itself: no constant offset, checked below)
    options = {"max_iter": 400}
    data, chain, inverse = problem.get_problem_data(cp.CLARABEL, solver_opts=options)
    raw = chain.solver.solve_via_data(data, False, VERBOSE, options)
    value = float(raw.obj_val)
    gap = abs(raw.obj_val - raw.obj_val_dual) / value
    print(
        f"clarabel: {raw.status}, {raw.iterations} iterations, primal residual "
        f"{raw.r_prim:.1e}, relative gap {gap:.1e}"
    )
    assert gap < 1e-6 and raw.r_prim < 1e-6
    # the travel time at that solution is its canonical objective: no constant offset (which
    # would show at the scale of the time itself). At an "almost solved" end the two differ
    # by the epigraph's slack and the primal residual: measured up to 1.05e-6 (drive-limited
    # case), so held to 1e-5
    with warnings.catch_warnings():  # "may be inaccurate": the gap above says how much
        warnings.simplefilter("ignore", UserWarning)
        problem.unpack_results(raw, chain, inverse)
    assert float(time.value) == pytest.approx(value, rel=1e-5)
    return value


def jax_tree_numpy(coef) -> dict:
    """The coefficients as numpy arrays, by field: each (N, 2, 3 | k, ...)."""
    names = ("F", "N", "T", "U", "Pj", "Uj")
    return {n: np.asarray(getattr(coef, n)) for n in names}


CASES = {
    "c80-paper-mu0.2": (lambda: nh.robocar_c80(mu=0.2), nh.paper_scenario, None),
    "c80-paper-mu0.5": (lambda: nh.robocar_c80(mu=0.5), nh.paper_scenario, None),
    "pioneer-paper-mu0.2": (lambda: nh.pioneer_2dx(mu=0.2), nh.paper_scenario, None),
    "c80-clothoids-mu0.3": (lambda: nh.robocar_c80(mu=0.3), _clothoid_scenario, None),
    "c80-paper-drive-4Nm": (lambda: nh.robocar_c80(mu=0.2), nh.paper_scenario, [4.0, np.inf]),
}


def _case(case):
    """The robot, scenario, limits and `fastest_solution` arguments of a case, as
    fastest_profile calls it (numbers as arrays: inputs of one program)."""
    make_robot, make_scenario, limits = CASES[case]
    robot, sc = make_robot(), make_scenario()
    table = nh.Scenario(sc.path.table(8), sc.profile)
    lim = None if limits is None else jnp.asarray(limits)
    return robot, sc, limits, (robot, table, SETTINGS, N, jnp.asarray(1e-3), None,
                               jnp.asarray(5.0), lim)  # fmt: skip


@pytest.mark.parametrize("case", list(CASES))
def test_travel_time_is_that_of_the_convex_program(case):
    robot, sc, limits, args = _case(case)
    sol = _fastest_solution(*args)
    assert int(sol.status) == 0
    pb = eqx.filter_jit(_problem)(*args)
    coef = pb.coef
    # the coefficient layout the reference reads: [constant, per u, per a] on axis 2
    assert coef.F.shape[2] == 3 and coef.N.shape[2] == 3
    ref = _reference_time(pb, sol, limits is not None)
    T = float(sol.travel_time)
    print(f"{case}: search {T:.9f} s, convex program {ref:.9f} s, rel {(T - ref) / ref:.2e}")
    # measured 2.0e-6 .. 2.6e-5 above the optimum (each interval's acceleration held at both
    # of its ends makes the greedy forward pass slightly short of optimal), never below it,
    # which would mean the search broke a cone
    assert abs(T - ref) <= 1e-4 * ref
    assert T >= ref * (1.0 - 1e-6)


@pytest.mark.slow  # a run program per robot and path (~30 s each)
@pytest.mark.parametrize("case", list(CASES))
def test_the_profiles_resimulated_never_slip_or_lift(case):
    # Safety: each profile above, played by the simulator (`nonholo.run`, as `nonholo
    # simulate` runs it: the kinematic ODE, the inverse dynamics with the smooth signs, the
    # peaks refined between 2001 samples and every knot), keeps every wheel at slip ratio
    # <= 1 + 1e-6 with all wheels on the ground. Measured: peaks 0.99904 .. 0.99925 (the
    # margin 1e-3 on mu; tip margins 1: these robots have h_z = 0).
    robot, sc, limits, args = _case(case)
    fp = profile_of(_fastest_solution(*args))
    T = float(fp.travel_time)
    played = nh.Scenario(sc.path, fp.profile)
    s = eqx.filter_jit(run)(robot, played, jnp.linspace(0.0, T, 2001), SETTINGS).summary
    assert int(s.status) == 0
    peak = float(jnp.max(s.peak_slip_ratio))
    print(f"{case}: T* {T:.6f} s, peak slip ratio {peak:.6f}, tip margin {float(s.tip_margin)}")
    assert peak <= 1.0 + 1e-6
    assert not np.any(np.asarray(s.lifted)) and float(s.tip_margin) > 0.0
    if limits is not None:  # the drive motor's peak within its limit (margin 1e-3)
        assert float(s.peak_motor_torque[0]) <= limits[0] * (1.0 + 1e-6)
