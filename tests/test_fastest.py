"""The fastest slip-safe profile (`nonholo.fastest`): the closed-form acceleration interval of
one friction cone against brute force, the affine model's residual, rest at both ends, the
profile run through the simulator (no wheel beyond its limit, faster than the best
time-scaled paper profile), the refusals, and the envelope verb with ``fastest = true``."""

import subprocess
import sys
import tomllib
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import nonholo as nh
from nonholo._analyses.fastest import (
    FastestStatus,
    cone_interval,
    fastest_profile,
    fastest_solution,
    linear_interval,
    scenario_toml,
)
from nonholo._evaluation.runs import run
from nonholo._files.scenario_file import scenario_from_dict
from nonholo._model.geometry import SolverSettings, solve_path_geometry
from nonholo._model.profiles import TimeScaledProfile

ROOT = Path(__file__).resolve().parents[1]
SETTINGS = SolverSettings(1e-10, 1e-10)


def _brute(P, D, m0, m1, a):
    """Membership of each a (grid) in ||P + a D|| <= m0 + a m1."""
    lhs = np.linalg.norm(P[None] + a[:, None] * D[None], axis=-1)
    return lhs <= m0 + a * m1


@pytest.mark.parametrize("seed", range(6))
def test_cone_interval_matches_brute_force(seed):
    rng = np.random.default_rng(seed)
    a = np.linspace(-20.0, 20.0, 40001)
    step = a[1] - a[0]
    checked = {"A>0": 0, "A<0": 0, "empty": 0}
    for _ in range(200):
        P, D = rng.normal(size=2) * rng.choice([0.1, 1, 10]), rng.normal(size=2)
        m0, m1 = rng.normal() * 3, rng.normal() * rng.choice([0.0, 0.5, 2.0])
        lo, hi = (float(x) for x in cone_interval(jnp.asarray(P), jnp.asarray(D),
                                                  jnp.asarray(m0), jnp.asarray(m1)))  # fmt: skip
        inside = _brute(P, D, m0, m1, a)
        A = D @ D - m1**2
        checked["A>0" if A > 0 else "A<0"] += 1
        if not inside.any():
            # empty, or narrower than the grid's spacing, or outside the grid
            assert lo > hi or hi - lo < 2 * step or lo > a[-1] or hi < a[0]
            checked["empty"] += lo > hi
            continue
        got = (a >= lo - 1e-9) & (a <= hi + 1e-9)
        # the brute force and the closed form agree away from the ends (one grid step)
        near = np.minimum(np.abs(a - lo), np.abs(a - hi)) < 2 * step
        assert np.all(got[~near] == inside[~near]), (P, D, m0, m1, lo, hi)
    assert min(checked.values()) > 0, checked


def test_linear_interval_cases():
    lo, hi = linear_interval(jnp.array([1.0, 1.0, 1.0, -1.0]), jnp.array([2.0, -2.0, 0.0, 0.0]))
    np.testing.assert_array_equal(np.asarray(lo), [-0.5, -np.inf, -np.inf, np.inf])
    np.testing.assert_array_equal(np.asarray(hi), [np.inf, 0.5, np.inf, -np.inf])


def test_refusals_name_the_argument():
    sc = nh.paper_scenario()
    # the Pioneer's optimistic split with load transfer is no cone (the default split is)
    with pytest.raises(ValueError, match="h_z"):
        fastest_profile(nh.pioneer_2dx(h_z=0.1, axle_share="optimistic_bound"), sc, SETTINGS)
    with pytest.raises(ValueError, match="n must"):
        fastest_profile(nh.robocar_c80(), sc, SETTINGS, n=2)
    with pytest.raises(ValueError, match="margin"):
        fastest_profile(nh.robocar_c80(), sc, SETTINGS, margin=0.7)
    with pytest.raises(ValueError, match="v_cap"):
        fastest_profile(nh.robocar_c80(), sc, SETTINGS, v_cap=0.0)
    with pytest.raises(ValueError, match="motor_torque_limits"):
        fastest_profile(nh.robocar_c80(), sc, SETTINGS, motor_torque_limits=[4.0])
    with pytest.raises(ValueError, match="motor_torque_limits"):
        fastest_profile(nh.robocar_c80(), sc, SETTINGS, motor_torque_limits=[4.0, 0.0])


@pytest.fixture(scope="module")
def c80():
    robot, sc = nh.robocar_c80(), nh.paper_scenario()
    return robot, sc, fastest_profile(robot, sc, SETTINGS, n=401)


def test_affine_rest_to_rest_and_within_the_curve(c80):
    robot, sc, fp = c80
    assert float(fp.affinity_residual) < 1e-12  # measured ~1e-16
    v = np.asarray(fp.profile.v)
    assert v[0] == 0.0 and v[-1] == 0.0 and np.all(v[1:-1] > 0)
    assert np.all(v <= np.asarray(fp.v_max) * (1 + 1e-12))
    assert np.all(v <= np.asarray(fp.v_stop) * (1 + 1e-12) + 1e-12)
    # the knots carry the distance: sigma(t_i) = sigma_i
    sig = jax.jit(jax.vmap(fp.profile.distance))(fp.profile.t)
    np.testing.assert_allclose(np.asarray(sig), np.asarray(fp.sigma), atol=1e-9)
    # the profile reaches the end of the path with E
    joins = eqx.filter_jit(solve_path_geometry)(robot, sc.path, 40.0, SETTINGS).joins
    assert abs(float(fp.sigma[-1]) - float(joins[-1])) < 1e-9
    # the rest knots have the resistances taken both on and off
    assert np.asarray(fp.low_speed)[[0, -1]].any()


@pytest.mark.slow  # the problem and one search compiled on their own (~30 s on 2 cores)
def test_the_first_search_starts_inside_the_growths_fixed_point(c80):
    """The first search's low-speed knots (at rest, slow even at the speed cap, sign changes)
    lie inside the set that growing from the sign changes alone ends at, and they reach the
    same set and the same profile in one search instead of two."""
    from nonholo._analyses import fastest as F

    robot, sc, fp = c80
    assert fp.passes == 1
    pb = eqx.filter_jit(F._problem)(robot, sc, SETTINGS, 401, 1e-3, None, 5.0, None)
    search = eqx.filter_jit(lambda low: F._search(pb.coef, F._vertices(low, pb.verts), pb.mu,
                                                  pb.limits, pb.sigma, pb.u_cap)[0])
    z1, active, width = np.asarray(pb.coef.z1), np.asarray(pb.active), float(pb.width)
    # the start before: the sign changes of the rates between knots alone
    flip = np.sign(z1[1:, 0]) != np.sign(z1[:-1, 1])
    low = np.zeros(z1.shape, bool)
    low[:-1, 1] |= flip
    low[1:, 0] |= flip
    low &= active
    assert np.sum(np.asarray(pb.low)) > np.sum(low)  # the new start flags more
    for passes in range(1, F.MAX_PASSES + 1):
        v = np.sqrt(np.maximum(np.asarray(search(jnp.asarray(low))), 0.0))
        grown = low | ((np.abs(z1) * v[:, None, None] < width) & active)
        if np.array_equal(grown, low):
            break
        low = grown
    assert passes == 2
    assert np.all(low[np.asarray(pb.low)])  # the new start lies inside the fixed point
    m = len(fp.profile.v)
    np.testing.assert_array_equal(low[:m], np.asarray(fp.low_speed))
    # the problem compiled on its own and inside the driver's program: XLA rounds the two
    # geometry solves apart (other steps within rtol 1e-10); measured 4.6e-11 relative
    np.testing.assert_allclose(v[:m], np.asarray(fp.profile.v), rtol=1e-9, atol=1e-12)


def test_a_robot_changed_by_a_python_float_reuses_the_program(c80):
    # `eqx.tree_at(..., robot, 1200.0)` leaves a Python float in the robot, which
    # `eqx.filter_jit` would take as static (a new trace and compile per value): the driver
    # passes it as an input. Counted: traces of the driver's program during the call.
    from jax._src.dispatch import JAXPR_TRACE_EVENT

    robot, sc, fp = c80
    traced = []

    def on_duration(event, duration, **kw):
        if event == JAXPR_TRACE_EVENT:
            traced.append(kw.get("fun_name", "?"))

    heavier = eqx.tree_at(lambda r: r.m1, robot, 1.2 * float(robot.m1))
    same = eqx.tree_at(lambda r: r.m1, robot, float(robot.m1))
    fastest_profile(heavier, sc, SETTINGS, n=401)  # the float's first call (the fixture's
    jax.monitoring.register_event_duration_secs_listener(on_duration)  # robot holds arrays)
    try:
        again = fastest_profile(same, sc, SETTINGS, n=401)
    finally:
        jax.monitoring.unregister_event_duration_listener(on_duration)
    assert "fastest_solution" not in traced, traced
    assert float(again.travel_time) == float(fp.travel_time)


def test_fastest_solution_batches_and_reports_statuses(c80):
    # The pure form under one jax.vmap over (mu, m1, a drive motor limit, the arc radius R1):
    # the same numbers as the host driver's calls for each, and a status where it raises.
    robot, sc, fp = c80
    # The last run ends on the backward pass's bound at its final interval (one admissible
    # deceleration into rest): the forward pass used to round that window empty and refuse it.
    R1 = [2.0, 2.0, 2.0, 2.5, 2.4554425309821815]
    mu = jnp.array([robot.mu, 0.5, robot.mu, robot.mu, 0.2540386020089645])
    m1 = jnp.array([robot.m1, robot.m1, robot.m1, robot.m1, 901.0888840650176])
    drive = jnp.array([np.inf, np.inf, 3.0, np.inf, np.inf])  # 3 N m: too weak to start
    scenarios = [nh.paper_scenario(R1=r) for r in R1]
    table = jax.tree.map(lambda *x: jnp.stack(x), *[s.path.table(8) for s in scenarios])

    def robot_with(mu, m1):
        return eqx.tree_at(lambda r: (r.mu, r.m1), robot, (mu, m1))

    def one(mu, m1, drive, table):
        return fastest_solution(robot_with(mu, m1), nh.Scenario(table, sc.profile), SETTINGS,
                                401, motor_torque_limits=jnp.stack([drive, jnp.inf]))  # fmt: skip

    sol = jax.jit(jax.vmap(one))(mu, m1, drive, table)
    status = np.asarray(sol.status)
    ok = FastestStatus.FOUND
    assert status.tolist() == [ok, ok, FastestStatus.NO_ACCELERATION, ok, ok]
    assert np.isnan(float(sol.travel_time[2]))
    with pytest.raises(ValueError, match="no admissible acceleration"):
        fastest_profile(robot, sc, SETTINGS, n=401, motor_torque_limits=[3.0, np.inf])
    for i in (0, 1, 3, 4):
        ref = fp if i == 0 else fastest_profile(robot_with(mu[i], m1[i]), scenarios[i],
                                                SETTINGS, n=401)  # fmt: skip
        m = int(sol.count[i])
        # the driver's knots (the joins among them), then the padding repeats the end
        np.testing.assert_allclose(np.asarray(sol.sigma[i, :m]), np.asarray(ref.sigma),
                                   rtol=1e-13, atol=1e-13)  # fmt: skip
        assert np.all(np.asarray(sol.sigma[i, m:]) == float(sol.sigma[i, m - 1]))
        # batched against one at a time: rounding, through bisections on cone roots (7.6e-11)
        np.testing.assert_allclose(np.asarray(sol.v[i, :m]), np.asarray(ref.profile.v),
                                   rtol=2e-9, atol=1e-12)  # fmt: skip
        assert float(sol.travel_time[i]) == pytest.approx(float(ref.travel_time), rel=1e-10)
    assert float(sol.travel_time[1]) < 0.6 * float(sol.travel_time[0])  # more grip: faster


def test_scenario_file_round_trip(c80):
    _, sc, fp = c80
    loaded = scenario_from_dict(tomllib.loads(scenario_toml(sc, fp)))
    np.testing.assert_allclose(np.asarray(loaded.scenario.profile.v), np.asarray(fp.profile.v))
    assert float(loaded.scenario.path.length) == pytest.approx(float(sc.path.length), rel=1e-12)
    assert loaded.t[-1] == pytest.approx(float(fp.travel_time), rel=1e-12)


@pytest.mark.slow
def test_simulated_profile_never_slips_and_beats_the_scaled_paper_profile(c80):
    robot, sc, fp = c80
    fast = eqx.tree_at(lambda s: s.profile, sc, fp.profile)
    T = float(fp.travel_time)
    s = eqx.filter_jit(run)(robot, fast, jnp.linspace(0.0, T, 2001), SETTINGS).summary
    assert int(s.status) == 0
    # measured at n = 401: the largest ratio 0.99904 (margin 1e-3, overshoot ~4e-5)
    assert float(jnp.max(s.peak_slip_ratio)) <= 1.0 + 1e-6
    # T < 40 s / c*: the paper's profile played 40 / T times as fast (as fast as this one
    # overall) slips, so c* < 40 / T (c* = 1.349 is 29.7 s; this profile ~16.2 s)
    scaled = eqx.tree_at(lambda s: s.profile, sc, TimeScaledProfile(sc.profile, 40.0 / T))
    s2 = eqx.filter_jit(run)(robot, scaled, jnp.linspace(0.0, T, 2001), SETTINGS).summary
    assert int(s2.status) == 0 and float(jnp.max(s2.peak_slip_ratio)) > 1.0


@pytest.mark.slow
def test_with_load_transfer_the_simulated_profile_never_slips_or_lifts():
    """The fastest profile of a C80 with its frame's centre of gravity 0.5 m up (its cones
    per wheel under the default axle split), re-simulated: no wheel above slip ratio
    1 + 1e-6, none lifted. (The optimistic split's lumped cone left the lighter wheel
    above its share.)"""
    robot, sc = nh.robocar_c80(h_z=0.5), nh.paper_scenario()
    fp = fastest_profile(robot, sc, SETTINGS, n=401)
    fast = eqx.tree_at(lambda s: s.profile, sc, fp.profile)
    T = float(fp.travel_time)
    s = eqx.filter_jit(run)(robot, fast, jnp.linspace(0.0, T, 2001), SETTINGS).summary
    assert int(s.status) == 0
    print("h_z = 0.5: travel time", T, "peak slip ratios", np.asarray(s.peak_slip_ratio))
    assert float(jnp.max(s.peak_slip_ratio)) <= 1.0 + 1e-6
    assert not np.any(np.asarray(s.lifted)) and float(s.tip_margin) > 0.0


@pytest.mark.slow
def test_motor_torque_limit_is_kept(c80):
    robot, sc, free = c80
    limit = 4.0  # N m at the drive motor; the free profile peaks at ~4.45 N m
    fp = fastest_profile(robot, sc, SETTINGS, n=401, motor_torque_limits=[limit, np.inf])
    fast = eqx.tree_at(lambda s: s.profile, sc, fp.profile)
    T = float(fp.travel_time)
    s = eqx.filter_jit(run)(robot, fast, jnp.linspace(0.0, T, 2001), SETTINGS).summary
    assert int(s.status) == 0
    # measured 3.996 (the margin 1e-3) and slip 0.999
    assert float(s.peak_motor_torque[0]) <= limit * (1 + 1e-6)
    assert float(jnp.max(s.peak_slip_ratio)) <= 1.0 + 1e-6
    assert T > float(free.travel_time)
    with pytest.raises(ValueError, match="even at rest"):  # below the rolling resistance
        fastest_profile(robot, sc, SETTINGS, n=401, motor_torque_limits=[3.0, np.inf])


def _cli(*args, cwd):
    return subprocess.run([sys.executable, "-m", "nonholo.cli", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=900)  # fmt: skip


@pytest.mark.heavy  # ~2-4 min on 2 cores
def test_envelope_verb_writes_fastest_profiles(tmp_path):
    import xarray as xr

    text = (ROOT / "sweeps" / "envelope.toml").read_text()
    text = text.replace("start = 1.0\nstop = 5.0\nnum = 12", "start = 2.0\nstop = 3.0\nnum = 2")
    text = text.replace("start = 0.1\nstop = 0.8\nnum = 8", "start = 0.2\nstop = 0.2\nnum = 1")
    assert text.count("num = ") == 2 and "num = 12" not in text and "num = 8" not in text
    text = text.replace('derivatives = ["robot.mu", "path.segments.1.radius"]',
                        "derivatives = []\nfastest = true\nfastest_points = 201\n"
                        "fastest_scenarios = true")  # fmt: skip
    (tmp_path / "c.toml").write_text(text)
    r = _cli("envelope", str(tmp_path / "c.toml"), "--out", str(tmp_path / "o"), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    files = sorted((tmp_path / "o" / "fastest").glob("*.toml"))
    assert len(files) == 2
    ds = xr.open_zarr(tmp_path / "o" / "envelope.zarr", consolidated=False)
    times = ds.fastest_travel_time.values.ravel()
    assert np.all(np.isfinite(times)) and np.all(times > 0)
    assert (tmp_path / "o" / "fastest.png").is_file()
    got = scenario_from_dict(tomllib.loads(files[0].read_text()))
    assert float(got.scenario.profile.duration) == pytest.approx(times[0], rel=1e-9)


def _paper_travel_time(base, x, settings, n):
    """T* on the paper's path of ``base`` with (mu, m1, h_z, R1) = ``x``."""
    mu, m1, h_z, R1 = x
    robot = eqx.tree_at(lambda r: (r.mu, r.m1, r.h_z), base, (mu, m1, h_z))
    sc = nh.paper_scenario(R1=R1)
    return fastest_solution(robot, nh.Scenario(sc.path.table(8), sc.profile), settings,
                            n).travel_time  # fmt: skip


@pytest.mark.slow  # one compile per robot (~45 s each on 2 cores)
@pytest.mark.parametrize("kind", ["three_wheel", "two_wheel"])
def test_travel_time_gradients_against_central_differences(kind):
    # dT*/d(mu, R1, m1, h_z) in forward mode (the bisections' implicit derivatives, the
    # geometry solve's ForwardMode) against central differences of T* itself, step 1e-4
    # relative. Measured (n = 201): C80 within 6e-6, Pioneer within 2.3e-6; a step of 1e-5
    # straddles a switch of the Pioneer's binding constraint in h_z.
    import diffrax as dfx

    settings = eqx.tree_at(lambda s: s.adjoint, SETTINGS, dfx.ForwardMode())
    base = nh.robocar_c80(h_z=0.2) if kind == "three_wheel" else nh.pioneer_2dx(mu=0.2)
    h_z = 0.2 if kind == "three_wheel" else 0.05

    def travel_time(theta):
        mu, R1, m1, hz = theta
        return _paper_travel_time(base, (mu, m1, hz, R1), settings, 201)

    # one program for the value and the four derivatives, evaluated at theta and beside it
    both = jax.jit(lambda th: jax.vmap(lambda t: jax.jvp(travel_time, (th,), (t,)))(jnp.eye(4)))
    theta = jnp.array([float(base.mu), 2.0, float(base.m1), h_z])
    T, dT = both(theta)
    assert np.all(np.isfinite(np.asarray(dT)))
    for i, name in enumerate(["mu", "R1", "m1", "h_z"]):
        d = 1e-4 * float(theta[i])
        e = jnp.zeros(4).at[i].set(d)
        fd = (float(both(theta + e)[0][0]) - float(both(theta - e)[0][0])) / (2 * d)
        assert float(dT[i]) == pytest.approx(fd, rel=1e-4, abs=1e-9), name
    # more grip, shorter time
    assert float(dT[0]) < 0


@pytest.mark.slow  # the sensitivities program (a run and the search) and the reference: ~90 s
def test_sensitivities_metric_against_central_differences():
    # `nonholo sensitivities --metric fastest_travel_time`: T* on 1001 knots in forward mode,
    # against central differences of T* from `fastest_solution` compiled on its own (step
    # 1e-4 relative). At this size two derivatives were once lost to rounding: the last
    # interval's window is one point for every speed (its width flat 0: no slope at the
    # root), and a double root of one cone rounded onto itself (no square-root slope).
    # Measured: within 3e-8 of central differences of steps 1e-5 (solver tolerances 1e-12).
    from nonholo import sensitivities as S

    robot = nh.robocar_c80(h_z=0.2)
    scenario = nh.paper_scenario()
    params = ["robot.mu", "robot.m1", "robot.h_z", "path.segments.1.radius"]
    tight = SolverSettings(1e-12, 1e-12)  # T* to ~1e-12: differences of steps 1e-5
    ds = S.sensitivities(robot, scenario, ["fastest_travel_time"], params, dt=0.23,
                         settings=tight)  # fmt: skip
    assert ds.attrs["mode"] == "forward" and ds.metric_units.values[0] == "s"

    travel_time = jax.jit(lambda x: _paper_travel_time(robot, x, tight, 1001))

    x0 = np.array([0.2, 980.0, 0.2, 2.0])
    T = float(travel_time(x0))
    assert float(ds.value.values[0]) == pytest.approx(T, rel=1e-12)
    for j, p in enumerate(params):
        # T* is piecewise smooth: its slope in R1 jumps by 6% at R1 = 2 - 1.4e-4 (a switch
        # of the binding constraint at some knot), within a step of 1e-4 relative
        d = 1e-5 * x0[j]
        e = np.zeros(4)
        e[j] = d
        fd = (float(travel_time(x0 + e)) - float(travel_time(x0 - e))) / (2 * d)
        g = float(ds.gradient.sel(parameter=p).values[0])
        print(f"dT*/d {p}: ad {g!r} fd {fd!r} rel {abs(g - fd) / abs(fd):.2e}")
        assert g == pytest.approx(fd, rel=1e-6), p


def test_sweep_outputs_fastest_per_distinct_run(c80):
    # `[outputs] fastest = true`: one search per distinct (R1, mu), shared by the runs that
    # differ in the speed scale alone, batched; at the base point the travel time of the
    # host driver's own program (this module's profile, n = 401), to rounding.
    from nonholo._files.sweep_file import sweep_from_dict
    from nonholo._runners.fastest_grid import sweep_fastest

    _, _, fp = c80
    plan = sweep_from_dict({
        "robot": {"kind": "three_wheel", "preset": "robocar_c80"},
        "scenario": {"preset": "paper"}, "sampling": {"dt": 0.1},
        "solver": {"rtol": 1e-10, "atol": 1e-10},
        "axes": [{"param": "path.segments.1.radius", "label": "R1", "values": [2.0, 2.5]},
                 {"param": "profile.speed_scale", "label": "c", "values": [0.8, 1.2]},
                 {"param": "robot.mu", "label": "mu", "values": [0.2, 0.4]}],
        "outputs": {"fastest": True, "fastest_points": 401},
    }, "fast.toml")  # fmt: skip
    out = sweep_fastest(plan)
    T = out["fastest_travel_time"]
    assert T.shape == (2, 2, 2) and np.all(np.isfinite(T))
    assert np.array_equal(T[:, 0], T[:, 1])  # the speed scale does not move it
    assert float(T[0, 0, 0]) == pytest.approx(float(fp.travel_time), rel=1e-12)
    assert np.all(T[:, :, 1] < T[:, :, 0])  # more grip, faster
    assert np.all(out["fastest_status"] == FastestStatus.FOUND)
    assert float(out["fastest_peak_speed"][0, 0, 0]) == pytest.approx(
        float(np.max(fp.profile.v)), rel=1e-12)
    assert set(np.unique(out["fastest_binding_wheel"])) <= {0, 1, 2}  # a wheel binds


@pytest.mark.slow  # the search's derivative program and the checks: ~1.5 min per robot
@pytest.mark.parametrize("kind", ["three_wheel", "two_wheel"])
def test_design_for_time_finds_a_local_optimum_that_keeps_the_limits(kind):
    # `nonholo.design.optimise_travel_time` over the gear ratio i_N under a motor torque and
    # a motor speed limit (a larger ratio accelerates harder, a smaller one reaches a higher
    # top speed). Checked by the host driver on its own: its T* at the optimum equals the
    # optimiser's, is no worse a relative 1e-3 either side, and the profile re-simulated
    # keeps slip, torque and speed limits. Measured: C80 i_N 60 -> 66.86 (T* 18.99 -> 17.49
    # s, at a kink where the speed limit takes over from the torque limit); Pioneer 38.3 ->
    # 36.89 (14.27 -> 14.24 s).
    from nonholo.design import optimise_travel_time

    if kind == "three_wheel":
        robot, torque, speed = nh.robocar_c80(), [4.0, np.inf], [800.0, np.inf]
    else:
        robot, torque, speed = nh.pioneer_2dx(mu=0.2), [0.0107, 0.0107, np.inf], [1000.0,
                                                                               1000.0, np.inf]
    sc = nh.paper_scenario()
    i0 = float(robot.i_N)
    r = optimise_travel_time(robot, sc, ["robot.i_N"], {"robot.i_N": (0.5 * i0, 2.0 * i0)},
                             settings=SETTINGS, n=201, motor_torque_limits=torque,
                             motor_speed_limits=speed)  # fmt: skip
    print(kind, r.result, r.num_steps, r.theta, r.travel_time0, r.travel_time, r.gradient)
    assert r.result == "converged" and r.travel_time < r.travel_time0
    iN = float(r.theta[0])
    assert 0.5 * i0 < iN < 2.0 * i0

    def driver(i):
        rb = eqx.tree_at(lambda b: b.i_N, robot, i)
        return rb, fastest_profile(rb, sc, SETTINGS, n=201, motor_torque_limits=torque,
                                   motor_speed_limits=speed)  # fmt: skip

    best, fp = driver(iN)
    assert float(fp.travel_time) == pytest.approx(r.travel_time, rel=1e-9)
    for side in (1 - 1e-3, 1 + 1e-3):
        assert float(driver(iN * side)[1].travel_time) >= r.travel_time * (1 - 1e-9)
    T = float(fp.travel_time)
    res = eqx.filter_jit(run)(best, eqx.tree_at(lambda s: s.profile, sc, fp.profile),
                              jnp.linspace(0.0, T, 2001), SETTINGS)  # fmt: skip
    s = res.summary
    assert int(s.status) == 0 and float(jnp.max(s.peak_slip_ratio)) <= 1.0 + 1e-6
    motors = np.asarray(s.peak_motor_torque)
    assert np.all(motors <= np.asarray(torque) * (1 + 1e-6))
    qd = res.motion.qd[: res.samples.num_grid]
    omega = np.max(np.abs(np.asarray((qd @ best.actuation()) * best.gear_ratios())), axis=0)
    assert np.all(omega <= np.asarray(speed) * (1 + 1e-6)), omega
