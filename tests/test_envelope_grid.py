"""Slip-safe speed envelopes over a 20 x 20 (R1, mu) grid, both robots: the bracketed Newton
search against the closed form on the same samples and against a plain bisection (a file of
its own, so that the test workers share the slow checks evenly); and `nonholo envelope`'s
parameter lookup (each point's derivative inputs and peak speed)."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import nonholo as nh
from nonholo._analyses.envelope import (
    FOUND,
    affine_loads,
    closed_form_envelope,
    envelope_on_family,
    limit_margin,
    sampled_margin,
)
from nonholo._evaluation.runs import run_scaled, speed_family
from nonholo._model.geometry import SolverSettings, solve_path_geometry
from nonholo._model.params import apply

SETTINGS = SolverSettings(1e-10, 1e-10)


def _robot(kind):
    return nh.robocar_c80() if kind == "three_wheel" else nh.pioneer_2dx()


# Both grids are heavy (~140 s and ~280 s on 2 cores): CI stays within its time budget.
# tests/test_envelope.py checks the search's statuses through the command line (slow), and
# the default suite checks the closed form and the search on single cases.
@pytest.mark.parametrize(
    "kind",
    [
        pytest.param("three_wheel", marks=pytest.mark.heavy),
        pytest.param("two_wheel", marks=pytest.mark.heavy),
    ],
)
def test_search_closed_form_and_bisection_agree_over_a_20x20_grid(kind):
    """Over 20 radii x 20 friction coefficients: the bracketed Newton search against the
    closed form on the same samples (`sampled_margin`), and against 60 halvings of a bracket
    that is not the search's own (the default margin, peaks refined between samples). One
    geometry per radius; the friction axis only moves the limit."""
    radii = jnp.linspace(1.2, 6.0, 20)
    mus = jnp.linspace(0.1, 0.6, 20)
    lower, upper = 0.05, 5.0
    t = jnp.linspace(0.0, nh.paper_scenario().profile.duration, 101)

    def setup(radius):
        robot, sc = apply(_robot(kind), nh.paper_scenario(), {"path.segments.1.radius": radius})
        end = sc.profile.distance(sc.profile.duration) * (1 + 1e-12)
        geometry = solve_path_geometry(robot, sc.path, end, SETTINGS)
        return robot, sc, geometry, speed_family(robot, sc, geometry, t)

    @jax.jit
    def closed(radius):  # every friction coefficient on one set of coefficients
        robot, _, _, family = setup(radius)
        affine = affine_loads(robot, family)
        cf = jax.vmap(lambda mu: closed_form_envelope(affine, mu, lower, upper))(mus)
        return affine.residual, cf.v_star, cf.status

    # One point per call, as `nonholo envelope` evaluates (programs of many vmapped searches
    # once wedged XLA:CPU, through a LAPACK call since replaced by plain XLA operations).
    @jax.jit
    def searched(radius, mu):
        robot, sc, geometry, family = setup(radius)
        r = eqx.tree_at(lambda x: x.mu, robot, mu)
        sampled = envelope_on_family(r, sc, geometry, family, lower, upper, 1e-12,
                                     margin_of=sampled_margin)  # fmt: skip
        refined = envelope_on_family(r, sc, geometry, family, lower, upper, 1e-12)
        margin = lambda c: limit_margin(run_scaled(r, sc, geometry, family, c))

        def halve(_, b):
            mid = 0.5 * (b[0] + b[1])
            safe = margin(mid) >= 0
            return jnp.where(safe, mid, b[0]), jnp.where(safe, b[1], mid)

        top = jnp.where(jnp.isfinite(refined.v_star), 2.0 * refined.v_star, upper)
        bisected = jax.lax.fori_loop(0, 60, halve, (jnp.asarray(lower), top))[0]
        return sampled.v_star, sampled.status, refined.v_star, refined.status, bisected

    residual, cf, cf_status = (
        np.stack(x) for x in zip(*([np.asarray(y) for y in closed(r)] for r in radii), strict=True)
    )
    rows = [[np.asarray(y) for y in searched(r, m)] for r in radii for m in mus]
    vs, vs_status, vr, vr_status, vb = (
        np.array(x).reshape(radii.size, mus.size) for x in zip(*rows, strict=True)
    )
    print(kind, "affinity residual", float(np.max(residual)), "statuses",
          np.unique(vr_status, return_counts=True))  # fmt: skip
    assert float(np.max(residual)) < 1e-12  # measured 8e-15 (C80), 5e-15 (Pioneer)
    assert np.array_equal(cf_status, vs_status) and np.array_equal(vs_status, vr_status)
    assert np.sum(vr_status == FOUND) >= 300  # most of the grid has a root in [lower, upper]
    found = vr_status == FOUND
    rel_cf = np.abs(cf[found] - vs[found]) / vs[found]
    # the bisection's bracket ends within 2^-60 of its width of the root: compare where the
    # root lies below the bracket top
    rel_b = np.abs(vb[found] - vr[found]) / vr[found]
    print(
        kind,
        "closed form vs search",
        rel_cf.max(),
        "bisection vs search",
        rel_b.max(),
        "refined below sampled by at most",
        np.max((vs[found] - vr[found]) / vs[found]),
    )
    assert rel_cf.max() < 1e-8  # measured 2.3e-10 (C80), 4.0e-11 (Pioneer)
    assert rel_b.max() < 1e-6  # measured 2.3e-10 (C80), 4.0e-11 (Pioneer)
    # refinement only adds peaks (to the searches' accuracy: measured 2.3e-10 apart at worst)
    assert np.all(vr[found] <= vs[found] * (1 + 1e-9))


# -- `nonholo envelope`'s parameter lookup ----------------------------------------------------
_LOOKUP_CONFIG = {
    "robot": {"kind": "three_wheel"},
    "scenario": {"preset": "paper"},
    "sampling": {"dt": 0.5},
    "solver": {"rtol": 1e-6, "atol": 1e-6},
    # the paper's peak is knots 3 and 4 (1.0 m/s): raising knot 3 raises the peak
    "axes": [{"param": "profile.v.3", "label": "v3", "values": [1.2, 1.5]}],
    "envelope": {"derivatives": ["path.x0", "profile.v.1", "profile.t.2", "profile.v.3"]},
}


def test_derivative_inputs_of_every_kind_of_name():
    """Each run's value of each differentiated parameter: an axis's, else the base's, by the
    sweep's own lookup (the command's own one raised IndexError on path.x0 and TypeError on
    profile.v.1 and profile.t.2). Host side only."""
    from nonholo._files.sweep_file import sweep_from_dict
    from nonholo._runners.envelope_grid import envelope_options, parameter_columns

    data = {**_LOOKUP_CONFIG, "axes": [*_LOOKUP_CONFIG["axes"],
                                      {"param": "robot.mu", "values": [0.2, 0.3]}]}  # fmt: skip
    plan = sweep_from_dict(data)
    opts = envelope_options(plan)
    cols = parameter_columns(plan, [*opts["derivatives"], "robot.mu"])
    # runs in C order of (v3, mu): (1.2, 0.2), (1.2, 0.3), (1.5, 0.2), (1.5, 0.3)
    np.testing.assert_array_equal(
        cols,
        [
            [0.0, 0.5, 18.5, 1.2, 0.2],
            [0.0, 0.5, 18.5, 1.2, 0.3],
            [0.0, 0.5, 18.5, 1.5, 0.2],
            [0.0, 0.5, 18.5, 1.5, 0.3],
        ],
    )
    assert parameter_columns(plan, []).shape == (4, 0)


def test_fastest_options_have_no_cap_on_points_and_name_a_bad_key():
    from nonholo._errors import ConfigError
    from nonholo._files.sweep_file import sweep_from_dict
    from nonholo._runners.envelope_grid import envelope_options

    axes = [{"param": "robot.mu", "start": 0.1, "stop": 0.8, "num": 100}]
    plan = sweep_from_dict({**_LOOKUP_CONFIG, "axes": axes,
                            "envelope": {"fastest": True}})  # fmt: skip
    opts = envelope_options(plan)  # 100 points: one batched program, no cap
    assert plan.num_runs == 100 and opts["fastest"] and not opts["fastest_scenarios"]
    bad = sweep_from_dict({**_LOOKUP_CONFIG, "envelope": {"fastest_scenarios": "yes"}})
    with pytest.raises(ConfigError, match="envelope.fastest_scenarios: must be true or false"):
        envelope_options(bad)
    limited = sweep_from_dict({**_LOOKUP_CONFIG, "envelope": {
        "fastest": True, "fastest_motor_torque_limits": [4.0, float("inf")]}})  # fmt: skip
    assert envelope_options(limited)["fastest_motor_torque_limits"] == [4.0, float("inf")]
    for wrong in ([4.0], [4.0, 0.0], "4"):
        bad = sweep_from_dict({**_LOOKUP_CONFIG, "envelope": {
            "fastest_motor_torque_limits": wrong}})  # fmt: skip
        with pytest.raises(ConfigError, match=r"fastest_motor_torque_limits: must be 2 numbers"):
            envelope_options(bad)
    fast = sweep_from_dict({**_LOOKUP_CONFIG, "envelope": {
        "fastest": True, "fastest_motor_speed_limits": [800.0, float("inf")]}})  # fmt: skip
    assert envelope_options(fast)["fastest_motor_speed_limits"] == [800.0, float("inf")]
    bad = sweep_from_dict({**_LOOKUP_CONFIG, "envelope": {
        "fastest_motor_speed_limits": [800.0, -1.0]}})  # fmt: skip
    with pytest.raises(ConfigError, match=r"fastest_motor_speed_limits: must be 2 numbers > 0 "
                                          r"\(rad/s"):  # fmt: skip
        envelope_options(bad)


@pytest.mark.heavy  # two compiles (values, then the reverse pass): 5-6 min on 2 cores
def test_envelope_of_path_and_knot_names_and_the_peak_of_each_points_profile(tmp_path, monkeypatch):
    """`nonholo envelope` with derivatives in path.x0, profile.v.1 and profile.t.2 (which
    crashed it) runs, and v_A_peak is the peak of the profile each point evaluates: under a
    profile.v.3 axis of 1.2 and 1.5 m/s, v* times 1.2 and 1.5 (it was v* times the base
    profile's 1.0). The path's start does not move the envelope: d v*/d x0 = 0."""
    import xarray as xr
    from typer.testing import CliRunner

    from nonholo import cli
    from nonholo._runners import runner

    monkeypatch.setattr(runner, "configure_jax", lambda cache_dir: None)  # the session's
    (tmp_path / "c.toml").write_text(
        '[robot]\nkind = "three_wheel"\n[scenario]\npreset = "paper"\n[sampling]\ndt = 0.5\n'
        "[solver]\nrtol = 1e-6\natol = 1e-6\n"
        '[[axes]]\nparam = "profile.v.3"\nlabel = "v3"\nvalues = [1.2, 1.5]\n'
        '[envelope]\nderivatives = ["path.x0", "profile.v.1", "profile.t.2"]\n'
    )
    result = CliRunner().invoke(cli.app, ["envelope", str(tmp_path / "c.toml"), "--out",
                                          str(tmp_path / "o"), "--no-figures"])  # fmt: skip
    assert result.exit_code == 0, result.output
    ds = xr.open_zarr(tmp_path / "o" / "envelope.zarr")
    assert ds.status.attrs["flag_meanings"].split()[0] == "found"
    np.testing.assert_array_equal(ds.status.values, [0, 0])
    v = ds.v_star.values
    assert np.all((v > 0.5) & (v < 5.0)), v  # measured 1.1396, 0.95351
    np.testing.assert_allclose(ds.v_A_peak.values, v * np.array([1.2, 1.5]), rtol=1e-15)
    np.testing.assert_array_equal(ds.d_v_star_d_path_x0.values, [0.0, 0.0])
    # found roots have derivatives; a later end of the 0.5 m/s cruise (t.2) leaves less time
    # to reach knot 3's speed: a harder acceleration, a lower v* (measured -0.190, -0.159;
    # d v*/d v.1: 3.5e-4, 3.9e-4)
    d_t2, d_v1 = ds.d_v_star_d_profile_t_2.values, ds.d_v_star_d_profile_v_1.values
    assert np.all(np.isfinite(d_v1)) and np.all(d_t2 < 0), (d_v1, d_t2)
