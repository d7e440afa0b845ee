"""The summary rule (Gauss nodes per smooth piece, graded cuts at the switching layers of the
smooth sign, the rule mapped by asinh there) against an independent reference: adaptive
quadrature of the same integrands (Gauss-Kronrod 7-15 with bisection to 1e-13, written here)
on every smooth piece between events, started from cuts at every instant where a resisted
rate comes within a few hundred sign widths of zero, found on a 0.1 ms scan.

The summary does not depend on the user's grid at all. Measured against this reference
(docs/models.md, "Sampling policy"): energy within 1.5e-11 relative in every case; the
integrals of the squared motor moments within 1.1e-9 (RMS 5.5e-10: the Pioneer's wheel on the
paper path; the C80's steering within 7.5e-10), the Pioneer's caster swivel moment (1e-4 of
the wheels', known only to the geometry solve's accuracy) within 1.8e-8."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.optimize import minimize_scalar

import nonholo as nh
from conftest import assert_close
from nonholo._evaluation.runs import run
from nonholo._evaluation.sampling import event_samples
from nonholo._model.geometry import solve_path_geometry
from nonholo._model.loads import loads_at, slip_ratio
from nonholo._model.motion import motion_at

SETTINGS = nh.SolverSettings(rtol=1e-10, atol=1e-10)


def clothoid_late_start():
    """An S-curve with clothoid transitions; A waits 2.5 s at rest, accelerates to 0.6 m/s,
    slows to 0.3 m/s in the middle, and stops."""
    path = nh.Path([nh.Line(1.0), nh.Clothoid(1.0, 0.0, 0.6), nh.Arc(1.0 / 0.6, 1.0, "left"),
                    nh.Clothoid(2.0, 0.6, -0.6), nh.Arc(1.0 / 0.6, 1.0, "right"),
                    nh.Clothoid(1.0, -0.6, 0.0), nh.Line(3.0)])  # fmt: skip
    profile = nh.KnotProfile(jnp.array([0.0, 2.5, 5.0, 9.0, 11.0, 16.0, 18.0, 20.0]),
                             jnp.array([0.0, 0.0, 0.6, 0.6, 0.3, 0.6, 0.0, 0.0]))  # fmt: skip
    return nh.Scenario(path, profile)


def clothoid_trapezoid():
    from pathlib import Path

    from nonholo._files.scenario_file import load_scenario

    root = Path(__file__).resolve().parents[1]
    return load_scenario(root / "sweeps" / "scenarios" / "clothoid_s_curve.toml").scenario


# Gauss-Kronrod 7-15 on [-1, 1] (the tabulated nodes and weights of QUADPACK's qk15).
XK = np.array([0.991455371120812639206854697526329, 0.949107912342758524526189684047851,
               0.864864423359769072789712788640926, 0.741531185599394439863864773280788,
               0.586087235467691130294144845693013, 0.405845151377397166906606412076961,
               0.207784955007898467600689403773245, 0.0])
WK = np.array([0.022935322010529224963732008058970, 0.063092092629978553290700663189204,
               0.104790010322250183839876322541518, 0.140653259715525918745189590510238,
               0.169004726639267902826583426598550, 0.190350578064785409913256402421014,
               0.204432940075298892414161999234649, 0.209482141084727828012999174891714])
WG = np.array([0.129484966168869693270611432679082, 0.279705391489276667901467771423780,
               0.381830050505118944950369775488975, 0.417959183673469387755102040816327])
X = np.concatenate([-XK[:-1], XK[::-1]])
W_K = np.concatenate([WK[:-1], WK[::-1]])
W_G = np.zeros(15)
W_G[1::2] = np.concatenate([WG[:-1], WG[::-1]])


def adaptive(f, a, b, tol=1e-13, max_rounds=60):
    """Integral over each [a_i, b_i] (arrays) of the vector function f (batched: t (n,) ->
    (n, m)), by Gauss-Kronrod 7-15 with global bisection until every interval's error
    estimate is below tol times the total's magnitude."""
    iv = np.stack([np.asarray(a, float), np.asarray(b, float)], axis=1)
    iv = iv[iv[:, 1] > iv[:, 0]]
    done = 0.0
    for _ in range(max_rounds):
        c, h = 0.5 * (iv[:, 0] + iv[:, 1]), 0.5 * (iv[:, 1] - iv[:, 0])
        t = (c[:, None] + h[:, None] * X[None, :]).ravel()
        fv = f(t).reshape(len(iv), 15, -1)
        k = np.einsum("j,ijm->im", W_K, fv) * h[:, None]
        g = np.einsum("j,ijm->im", W_G, fv) * h[:, None]
        err = np.max(np.abs(k - g), axis=1)
        scale = np.max(np.abs(done + k.sum(0)))
        ok = err <= tol * scale / 10
        done = done + k[ok].sum(0)
        bad = iv[~ok]
        if len(bad) == 0:
            return done
        mid = 0.5 * (bad[:, 0] + bad[:, 1])
        iv = np.concatenate([np.stack([bad[:, 0], mid], 1), np.stack([mid, bad[:, 1]], 1)])
    raise RuntimeError("adaptive quadrature did not converge")


def _in_chunks(fn, *arrays, size=8192):
    """``fn`` over the leading axis of ``arrays`` in chunks of one shape (the last padded
    with copies of its last entry), so that each jitted function compiles once."""
    n = arrays[0].shape[0]
    out = []
    for i in range(0, n, size):
        part = [np.asarray(x[i:i + size]) for x in arrays]
        m = part[0].shape[0]
        part = [np.concatenate([x, np.repeat(x[-1:], size - m, axis=0)]) for x in part]
        out.append(np.asarray(fn(*(jnp.asarray(x) for x in part)))[:m])
    return np.concatenate(out)


def _reference(robot, scenario, T):
    """Energy and the integral of each squared motor moment over [0, T] by adaptive
    Gauss-Kronrod quadrature (`adaptive`, 1e-13 of the totals), started from the smooth
    pieces between events cut at 10 ms and at the edges of every stretch where a resisted
    rate lies within 300 sign widths of zero or changes sign (a 0.1 ms scan)."""
    geo = eqx.filter_jit(solve_path_geometry)(robot, scenario.path,
                                              scenario.profile.distance(T), SETTINGS)  # fmt: skip
    ev = eqx.filter_jit(event_samples)(scenario, geo, jnp.array([0.0, T]))
    ends = np.unique(np.asarray(ev.t)[np.asarray(ev.valid)])
    side_piece = {(t, bool(lf)): int(p) for t, lf, p, ok in zip(
        np.asarray(ev.t), np.asarray(ev.left), np.asarray(ev.piece), np.asarray(ev.valid),
        strict=True) if ok}  # fmt: skip
    idx = jnp.asarray([robot.coordinate_names.index(c) for c in robot.smooth_sign_coordinates])

    @jax.jit
    def point(t):
        m = motion_at(robot, scenario, geo, t)
        u = jax.vmap(lambda q, qd, qdd: loads_at(robot, q, qd, qdd)[0])(m.q, m.qd, m.qdd)
        power = jnp.sum(u * (m.qd @ robot.actuation()), axis=-1)
        return jnp.concatenate([power[:, None], (u / robot.gear_ratios()) ** 2], axis=1)

    @jax.jit
    def metrics(t, left, piece):
        m = motion_at(robot, scenario, geo, t, left, piece)
        u, _, friction, normal, _ = jax.vmap(lambda q, qd, qdd: loads_at(robot, q, qd, qdd))(
            m.q, m.qd, m.qdd)
        ratio = slip_ratio(friction, robot.mu * normal)
        return jnp.concatenate([ratio, jnp.abs(u), jnp.max(-normal / robot.normal_loads(),
                                                           axis=1, keepdims=True)], axis=1)

    rates = jax.jit(lambda t: motion_at(robot, scenario, geo, t).qd[:, idx])
    chunked = lambda fn, t: _in_chunks(fn, t)
    scan = np.linspace(0.0, T, int(T / 1e-4) + 1)
    g = chunked(rates, scan)
    band = np.any(np.abs(g) < 300 * float(robot.sign_width), axis=1)
    edges = scan[np.nonzero(np.diff(band.astype(int)))[0]]
    cross = scan[np.nonzero(np.any(g[1:] * g[:-1] < 0, axis=1))[0]]
    cuts = np.unique(np.concatenate([ends, np.linspace(0.0, T, int(T / 0.01) + 1), edges, cross]))
    integrals = adaptive(lambda t: chunked(point, t), cuts[:-1], cuts[1:], tol=1e-13)
    # peaks: each metric's largest value on a 0.1 ms grid of every piece (its ends as
    # one-sided limits), refined by a bounded scalar search around the best instant
    M = metrics(jnp.zeros(1), jnp.zeros(1, bool), -jnp.ones(1, int)).shape[1]
    candidates = [[] for _ in range(M)]  # each piece's best sample, per metric
    for a, b in zip(ends[:-1], ends[1:], strict=True):
        tt = np.linspace(a, b, max(3, int((b - a) / 1e-4) + 1))
        left = np.zeros(tt.size, bool)
        left[-1] = True  # the piece's end: the limit from the left
        # and the path piece of each end named, as the events name it: a join's distance
        # comes from its time through the profile, and a rounding can put it on the other
        # side (seen at XLA's CPU optimisation level 0: a swivel peak at a join taken from
        # the wrong piece)
        piece = np.full(tt.size, -1)
        piece[0], piece[-1] = side_piece.get((a, False), -1), side_piece.get((b, True), -1)
        v = _in_chunks(metrics, tt, left, piece)
        for k in range(M):
            i = int(np.argmax(v[:, k]))
            candidates[k].append((v[i, k], tt[max(i - 1, 0)], tt[min(i + 1, tt.size - 1)]))
    # every piece whose best sample is within 1e-6 of the largest is refined: maxima of
    # nearly equal height (an S-curve's two turns) are told apart only after refinement
    peaks = []
    for k in range(M):
        top = max(c[0] for c in candidates[k])
        value = top
        for v_k, lo, hi in candidates[k]:
            if v_k < top - 1e-6 * abs(top):
                continue
            f = lambda x, k=k: -float(
                metrics(jnp.asarray([x]), jnp.zeros(1, bool), -jnp.ones(1, int))[0, k])
            res = minimize_scalar(f, bounds=(lo, hi), method="bounded",
                                  options={"xatol": 1e-12})  # fmt: skip
            value = max(value, -res.fun)
        peaks.append(value)
    return integrals, np.array(peaks)


CASES = {
    "three_wheel-paper": (nh.robocar_c80, nh.paper_scenario, 40.0),
    "two_wheel-paper": (nh.pioneer_2dx, nh.paper_scenario, 40.0),
    "three_wheel-clothoid-late-start": (nh.robocar_c80, clothoid_late_start, 20.0),
    "two_wheel-clothoid-late-start": (nh.pioneer_2dx, clothoid_late_start, 20.0),
    "three_wheel-clothoid-trapezoid": (nh.robocar_c80, clothoid_trapezoid, None),
    "two_wheel-clothoid-trapezoid": (nh.pioneer_2dx, clothoid_trapezoid, None),
}
DEFAULT = ("three_wheel-paper",)
#: In CI's slow run; the others are run by hand (-m heavy, about a minute each): each
#: compiles a program of its own.
SLOW = ("two_wheel-clothoid-trapezoid",)

run_jit = eqx.filter_jit(run)


@pytest.mark.parametrize(
    "case", [c if c in DEFAULT else pytest.param(
        c, marks=pytest.mark.slow if c in SLOW else pytest.mark.heavy) for c in CASES]
)
def test_integrals_meet_an_adaptive_reference(case):
    make_robot, make_scenario, T = CASES[case]
    robot, scenario = make_robot(), make_scenario()
    T = float(scenario.profile.duration) if T is None else T
    coarse = run_jit(robot, scenario, jnp.linspace(0.0, T, 11), SETTINGS).summary
    # another grid of the same shape (the same program): uneven, its step 100x smaller at
    # the start
    uneven = jnp.concatenate([jnp.linspace(0.0, 0.009 * T, 10), jnp.array([T])])
    other = run_jit(robot, scenario, uneven, SETTINGS).summary
    assert int(coarse.status) == 0
    ref, peaks = _reference(robot, scenario, T)
    assert_close(coarse.energy, ref[0], rtol=1e-9, name=f"{case}: energy", unit="J")
    # RMS: half the relative error of the integral of the square; 1e-9 (the caster swivel's
    # moment, 1e-4 of the wheels', to the solve's accuracy: 1e-7)
    rtol = np.full(len(robot.actuator_names), 1e-9)
    if "tau_beta" in robot.actuator_names:
        rtol[robot.actuator_names.index("tau_beta")] = 1e-7
    for k, name in enumerate(robot.actuator_names):
        assert_close(coarse.rms_motor_torque[k], np.sqrt(ref[1 + k] / T), rtol=rtol[k],
                     name=f"{case}: RMS motor moment {name}", unit="N m")  # fmt: skip
    # peaks: against the largest value of a 0.1 ms scan, refined around it
    nw = len(robot.wheel_contacts)
    assert_close(coarse.peak_slip_ratio, peaks[:nw], rtol=1e-9, name=f"{case}: peak slip ratio")
    assert_close(coarse.peak_torque, peaks[nw:-1], rtol=1e-9, name=f"{case}: peak |moment|",
                 unit="N m")  # fmt: skip
    assert_close(coarse.tip_margin, -peaks[-1], rtol=1e-9, name=f"{case}: tip margin")
    # the user's grid does not enter the summary at all
    for name in ("energy", "rms_motor_torque", "peak_torque", "peak_slip_ratio", "tip_margin"):
        np.testing.assert_array_equal(getattr(coarse, name), getattr(other, name), err_msg=name)


@pytest.mark.parametrize("side", [1.0, -1.0])
def test_the_mapped_rule_resolves_a_switching_layer_on_three_cells(side):
    """The Gauss rule in asinh((t - t_c) / W) on the layer cells t_c +- W (0, 1, 4, 36)
    integrates a switch that starts linearly (a crossing) and one that starts with zero slope
    (a rate setting off after a clothoid's start) against scipy's adaptive quadrature.
    Measured 3e-11 to 6e-11; the plain rule on the same cells is 2e-8 to 2e-7 off."""
    from scipy.integrate import quad

    from nonholo._evaluation.sampling import LAYER_MESH, _mapped_nodes

    W, c = 1.3e-3, 2.0
    cuts = np.sort(c + side * W * np.array((0.0,) + LAYER_MESH))
    t, w = jax.jit(_mapped_nodes)(jnp.asarray(cuts[:-1]), jnp.asarray(cuts[1:]), jnp.array([c]),
                                  jnp.array([W]), jnp.array([side]), jnp.array([True]))  # fmt: skip
    t, w = np.asarray(t), np.asarray(w)
    switches = {
        "linear": lambda t: np.tanh(side * (t - c) / W) * (1.0 + 0.3 * (t - c) / W),
        "zero slope": lambda t: np.tanh(((t - c) / W) ** 2),
    }
    for name, f in switches.items():
        ref = sum(quad(f, a, b, epsabs=0.0, epsrel=2e-14, limit=200)[0]
                  for a, b in zip(cuts[:-1], cuts[1:], strict=True))  # fmt: skip
        assert_close(np.sum(w * f(t)), ref, rtol=1e-9, name=f"{name} switch, side {side:+.0f}")


def test_even_splits_bound_every_interval_in_time_and_distance():
    """The 32 splits of the summary rule leave no interval longer than 2/33 of the run's time
    or of its distance (the paper's profile, with its rest at both ends)."""
    from nonholo._evaluation.sampling import SPLITS, _even_splits

    profile = nh.paper_scenario().profile
    T = float(profile.duration)
    fr = jnp.arange(1, SPLITS + 1) / (SPLITS + 1)
    ts = np.asarray(jax.jit(lambda p, t1: _even_splits(p, 0.0 * t1, t1, fr))(profile, T))
    t = np.concatenate([[0.0], ts, [T]])
    s = np.asarray(jax.vmap(profile.distance)(jnp.asarray(t)))
    bound = 2.0 / (SPLITS + 1) * (1.0 + 1e-9)
    assert np.all(np.diff(t) >= 0.0)
    assert np.max(np.diff(t)) <= bound * T
    assert np.max(np.diff(s)) <= bound * s[-1]


@pytest.mark.parametrize("case", ["three_wheel-paper", "two_wheel-clothoid-late-start"])
def test_the_points_merge_into_the_time_order_of_a_sort(case):
    """`Points.time_order` (the Gauss nodes are in time order already; only the event values
    are placed among them) gives the permutation of `Samples.order`'s sort, and its inverse,
    on the points of a run with layers at its events and inside its pieces."""
    from nonholo._evaluation.sampling import summary_points

    make_robot, make_scenario, T = CASES[case]
    robot, scenario = make_robot(), make_scenario()

    @eqx.filter_jit
    def orders(robot, scenario):
        geo = solve_path_geometry(robot, scenario.path, scenario.profile.distance(T), SETTINGS)
        points = summary_points(robot, scenario, geo, 0.0, T)
        return (*points.time_order(), points.samples.order(), points.layers,
                points.samples.t[points.num_events:])  # fmt: skip

    order, position, sort, layers, nodes = map(np.asarray, orders(robot, scenario))
    assert int(layers) > 0 and np.all(np.diff(nodes) >= 0.0)
    np.testing.assert_array_equal(order, sort)
    np.testing.assert_array_equal(position[sort], np.arange(sort.size))
