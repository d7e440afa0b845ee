"""Answers at the edges of the model: right or refused.

- How the rear axle shares its lumped force between wheels 2 and 3 (`axle_share`): the
  C80's differential against each wheel's spin balance written out here, the lateral force
  in halves, the optimistic bound as an option;
- a wheel that lifts is flagged, never "ok" with a negative slip ratio;
- failed solves are failures, not physics verdicts; derivatives where no root exists are
  NaN, not 0;
- the smallest normal load is refined inside smooth pieces as the peaks are, so tip-bound
  envelope speeds do not move with dt;
- the closed-form envelope on the robots' friction cones against the search, with load
  transfer;
- (the gradient checks through a path radius and mu: tests/test_short_gradients.py).

Most cases run on a short path (line, arc, line; ~40 samples), which compiles in a fraction
of the paper path's time.
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import nonholo as nh
from conftest import assert_close
from nonholo._analyses.envelope import (
    ENVELOPE_STATUS,
    AffineLoads,
    closed_form_envelope,
    speed_envelope,
)
from nonholo._evaluation.runs import STATUS, run
from nonholo._files.datasets import slip_report
from nonholo._model.loads import loads
from nonholo._runners.compute import _summary_outputs

SETTINGS = nh.SolverSettings(1e-10, 1e-10)


def short_scenario(R1=1.2, angle=np.pi / 2):
    """Line 1 m, left arc of radius R1 through ``angle`` (90 deg), line 4 m; A accelerates
    to 1 m/s in 1.5 s, cruises, brakes to rest at 6.5 s (5 m)."""
    path = nh.Path((nh.Line(1.0), nh.Arc(R1, angle, "left"), nh.Line(4.0)))
    profile = nh.KnotProfile([0.0, 1.5, 5.0, 6.5], [0.0, 1.0, 1.0, 0.0])
    return nh.Scenario(path, profile)


T_SHORT = jnp.linspace(0.0, 6.5, 41)
run_jit = eqx.filter_jit(run)


# -- 4. how the axle shares its force ---------------------------------------------------------
@pytest.fixture(scope="module")
def c80_paper_loads(paper_three):
    """The C80's loads along the paper run (dt 10 ms) with and without load transfer."""
    f = eqx.filter_jit(loads)
    return {h_z: f(nh.robocar_c80(h_z=h_z), paper_three) for h_z in (0.0, 0.5)}


@pytest.mark.parametrize("h_z", [0.0, 0.5])
def test_differential_shares_the_drive_moment_equally(paper_three, c80_paper_loads, h_z):
    """Each rear wheel's spin balance with the differential's equal output moments M_n / 2,
    written out here: r F_i = M_n / 2 - I_z2 alpha_i'' - f N_i sgn(alpha_i'), with
    alpha_{2,3}'' = psi'' -+ (l2 / r) gamma'' and the rolling resistance on the static loads
    (as the model takes it). The circumferential forces do not depend on the loads, with or
    without load transfer (the old split by the loads moved them with h_z)."""
    robot = nh.robocar_c80(h_z=h_z)
    L, m = c80_paper_loads[h_z], paper_three
    moving = np.asarray(m.v_A) > 0.05  # the smooth sign saturated
    qdd = np.asarray(m.qdd)
    psi_dd, gamma_dd = qdd[:, 4], qdd[:, 2]
    ratio = float(robot.l2 / robot.r)
    N_static = np.asarray(robot.normal_loads())
    M_n = np.asarray(L.u[:, 0])
    for j, sign in ((0, -1.0), (1, 1.0)):
        alpha_dd = psi_dd + sign * ratio * gamma_dd
        F = (0.5 * M_n - float(robot.I_z2) * alpha_dd - float(robot.f) * N_static[j]) / float(
            robot.r
        )
        # measured 2.3e-13 N against forces of up to 433 N (the spin-inertia term that the
        # equal split of the lumped force lacked reaches 11.7 N on this run)
        assert_close(
            np.asarray(L.friction[:, j, 0])[moving],
            F[moving],
            atol=1e-11,
            name=f"circumferential friction of wheel {j + 2} (h_z = {h_z})",
            unit="N",
        )


@pytest.mark.parametrize("h_z", [0.0, 0.5])
def test_rigid_axle_shares_its_lateral_force_in_halves(paper_three, c80_paper_loads, h_z):
    """The substitute wheel 2z's transverse force, from the multipliers resolved across the
    frame, is shared in halves (with load transfer too: the old rule shared it by the
    loads), and wheel 4 carries its own multipliers."""
    L = c80_paper_loads[h_z]
    lam = np.asarray(L.lam)
    gamma, phi = np.asarray(paper_three.q[:, 2]), np.asarray(paper_three.q[:, 5])
    lateral = -lam[:, 0] * np.sin(gamma) + lam[:, 1] * np.cos(gamma)
    for j in (0, 1):
        assert_close(
            L.friction[:, j, 1],
            0.5 * lateral,
            atol=1e-12,  # measured 1.4e-14 N
            name=f"transverse friction of wheel {j + 2} (h_z = {h_z})",
            unit="N",
        )
    along = lam[:, 2] * np.cos(gamma + phi) + lam[:, 3] * np.sin(gamma + phi)
    assert_close(L.friction[:, 2, 0], along, atol=1e-11, name="circumferential friction of "
                 "wheel 4", unit="N")  # fmt: skip


def test_the_optimistic_bound_is_an_option_and_equalises_utilisation(paper_three):
    """axle_share = "optimistic_bound": the lumped force in proportion to the loads, so that
    wheels 2 and 3 have equal slip ratios; the same lumped force as the default."""
    robot = nh.robocar_c80(h_z=0.5, axle_share="optimistic_bound")
    L = eqx.filter_jit(loads)(robot, paper_three)
    ratio = np.asarray(L.slip_ratio)
    assert_close(ratio[:, 1], ratio[:, 0], rtol=1e-12, name="slip ratio of wheel 3 against 2",
                 unit="1")  # fmt: skip
    with pytest.raises(ValueError, match=r"axle_share: unknown rule 'by_load'; accepted: "
                                         r"equal, optimistic_bound"):  # fmt: skip
        nh.robocar_c80(axle_share="by_load")


def test_pioneer_wheels_keep_their_own_circumferential_forces(paper_two):
    """The Pioneer's wheels each have a motor: circumferential forces are their own
    multipliers; the axle's lateral force (multiplier 1) is shared in halves also with load
    transfer."""
    L = eqx.filter_jit(loads)(nh.pioneer_2dx(h_z=0.3), paper_two)
    lam = np.asarray(L.lam)
    assert_close(L.friction[:, 0, 0], lam[:, 1], atol=1e-12, name="wheel 2 circumferential",
                 unit="N")  # fmt: skip
    assert_close(L.friction[:, 1, 0], lam[:, 2], atol=1e-12, name="wheel 3 circumferential",
                 unit="N")  # fmt: skip
    for j in (0, 1):
        assert_close(L.friction[:, j, 1], 0.5 * lam[:, 0], atol=1e-12,
                     name=f"wheel {j + 2} transverse", unit="N")  # fmt: skip


def test_the_c80_motor_speed_is_the_differential_input():
    """The design's motor-speed limit bounds i_N psi' (the differential's input) for the C80
    and i_N alpha_{2,3}' for the Pioneer's two motors."""
    from nonholo._analyses.design import speed_actuators

    assert speed_actuators(nh.robocar_c80()) == [0]  # M_n drives psi
    assert speed_actuators(nh.pioneer_2dx()) == [0, 1]
    assert speed_actuators(nh.robocar_c80(), ["steer_motor_torque"]) == [1]


# -- 2. a wheel that lifts --------------------------------------------------------------------
def test_a_lifted_wheel_is_flagged_and_its_slip_ratio_is_infinite():
    """C80 with h_z = 1 m accelerating at 5 m/s^2 (mu = 0.8): the front wheel's load is
    m4 g + m1 (g h - a h_z) / l = -1958 N (written out here). It must be flagged lifted (run,
    sweep variable, the simulate warning), its slip ratio +inf, never negative."""
    robot = nh.robocar_c80(h_z=1.0, mu=0.8)
    sc = short_scenario()
    sc = eqx.tree_at(lambda s: s.profile, sc,
                     nh.KnotProfile([0.0, 0.2, 4.9, 6.5], [0.0, 1.0, 1.0, 0.0]))  # fmt: skip
    r = run_jit(robot, sc, T_SHORT, SETTINGS)
    s = r.summary
    assert STATUS[int(s.status)] == "ok"
    m1, m4, g, h, l = 980.0, 24.0, 9.81, 0.35, 0.70
    N4 = m4 * g + m1 * (g * h - 5.0 * 1.0) / l
    assert N4 == pytest.approx(-1958.0, abs=1.0)
    assert_close(float(s.min_load_ratio[2]) * float(robot.normal_loads()[2]), N4, rtol=1e-9,
                 name="smallest normal load of wheel 4", unit="N")  # fmt: skip
    assert np.asarray(s.lifted).tolist() == [False, False, True]
    assert float(s.peak_slip_ratio[2]) == np.inf
    ratio = np.asarray(r.loads.slip_ratio)[np.asarray(r.samples.valid)]
    assert np.all(ratio >= 0.0), "a slip ratio is never negative"
    lifted_samples = np.asarray(r.loads.normal_load)[np.asarray(r.samples.valid), 2] <= 0
    assert lifted_samples.any() and np.all(ratio[lifted_samples, 2] == np.inf)
    lines = slip_report(r, robot)
    assert any(line.startswith("wheel 4 lifts off (normal load <= 0) from t = 0.000 s")
               for line in lines), lines  # fmt: skip
    out = _summary_outputs(robot, s, 1.0)
    assert int(out["lifted"]) == 1


# -- 3. failures are not physics verdicts; NaN derivatives where no root exists ---------------
def test_the_closed_form_refuses_loads_that_are_not_affine():
    """An `AffineLoads` whose residual exceeds AFFINE_RTOL gives status not_affine and a NaN
    speed, never a number."""
    n, nc = 3, 2
    affine = AffineLoads(F0=jnp.zeros((n, nc, 2)), F1=jnp.ones((n, nc, 2)),
                         N0=jnp.full((n, nc), 100.0), N1=jnp.zeros((n, nc)),
                         T0=jnp.full((n, nc), 100.0), T1=jnp.zeros((n, nc)),
                         valid=jnp.ones(n, bool), residual=jnp.asarray(1e-3),
                         layer_points=jnp.asarray(0))  # fmt: skip
    cf = jax.jit(closed_form_envelope)(affine, 0.2)
    assert ENVELOPE_STATUS[int(cf.status)] == "not_affine" and np.isnan(float(cf.v_star))
    ok = eqx.tree_at(lambda a: a.residual, affine, jnp.asarray(1e-15))
    cf = jax.jit(closed_form_envelope)(ok, 0.2)
    # |F| = x sqrt(2) <= 0.2 * 100: x = 10 sqrt(2), v* = x^(1/2)
    assert ENVELOPE_STATUS[int(cf.status)] == "found"
    assert float(cf.v_star) == pytest.approx(np.sqrt(10.0 * np.sqrt(2.0)), rel=1e-14)


@pytest.mark.slow
def test_envelope_statuses_pass_failures_through_and_derivatives_are_nan_without_a_root():
    """One compiled program, vmapped over cases on the short path (C80): a found root (finite
    d v*/d mu), no slip up to the upper bound (v* = upper, d v*/d mu NaN: the bound is the
    caller's), slips at the lower bound (v* NaN), a failed geometry solve (tolerances 1e-300
    exhaust the step budget: solver_failed, not slips_at_lower), non-finite loads (a NaN
    frame mass: non_finite), a path too tight (a half circle of 0.3 m: infeasible)."""
    quarter, half = np.pi / 2, np.pi
    cases = {  # name: (mu, m1, R1, angle, rtol, lower, upper)
        "found": (0.3, 980.0, 1.2, quarter, 1e-10, 0.05, 5.0),
        "no_slip_up_to_upper": (0.3, 980.0, 1.2, quarter, 1e-10, 0.05, 0.5),
        "slips_at_lower": (0.3, 980.0, 1.2, quarter, 1e-10, 4.5, 5.0),
        "solver_failed": (0.3, 980.0, 1.2, quarter, 1e-300, 0.05, 5.0),
        "non_finite": (0.3, np.nan, 1.2, quarter, 1e-10, 0.05, 5.0),
        "infeasible": (0.3, 980.0, 0.3, half, 1e-10, 0.05, 5.0),
    }
    cols = [jnp.asarray(c) for c in zip(*cases.values(), strict=True)]

    def one(mu, m1, R1, angle, rtol, lower, upper):
        def v_star(mu):
            robot = eqx.tree_at(lambda r: (r.mu, r.m1), nh.robocar_c80(), (mu, m1))
            settings = eqx.tree_at(lambda s: (s.rtol, s.atol), SETTINGS, (rtol, rtol))
            e = speed_envelope(robot, short_scenario(R1, angle), settings, T_SHORT, lower, upper,
                               1e-10)  # fmt: skip
            return e.v_star, e.status

        (v, status), (dv, _) = jax.jvp(v_star, (mu,), (jnp.ones_like(mu),))
        return v, status, dv

    v, status, dv = jax.jit(jax.vmap(one))(*cols)
    for i, name in enumerate(cases):
        assert ENVELOPE_STATUS[int(status[i])] == name, (name, ENVELOPE_STATUS[int(status[i])])
        if name == "found":
            assert np.isfinite(float(v[i])) and np.isfinite(float(dv[i])) and float(dv[i]) > 0
        elif name == "no_slip_up_to_upper":
            assert float(v[i]) == 0.5 and np.isnan(float(dv[i]))
        else:
            assert np.isnan(float(v[i])) and np.isnan(float(dv[i])), name


# -- 1. the closed form on the friction cones, with load transfer -----------------------------
@pytest.mark.slow
@pytest.mark.parametrize("kind", ["three_wheel", "two_wheel"])
def test_closed_form_equals_the_search_with_load_transfer(kind):
    """h_z in {0, 0.5, 1.0} x mu in {0.2, 0.45} on the short path (41 samples): the closed
    form on the robot's friction cones (`affine_loads`) against the safeguarded search on
    the same sampled margin (`sampled_margin`), in one program vmapped over the six cases.
    The old closed form, which took the wheels' forces as affine where the split by the
    loads was not, gave 2.1511 against 2.2389 for the C80 on the paper path (R1 = 1.2 m,
    h_z = 1, mu = 0.45, 201 samples); both give 1.7443075 now, and on the paper path all
    twelve cases agreed within 2.4e-11 relative (the search's rtol 1e-10)."""
    from nonholo._analyses.envelope import affine_loads, envelope_on_family, sampled_margin
    from nonholo._evaluation.runs import speed_family
    from nonholo._model.geometry import solve_path_geometry

    make = nh.robocar_c80 if kind == "three_wheel" else nh.pioneer_2dx
    sc, t = short_scenario(), T_SHORT
    cases = [(h_z, mu) for h_z in (0.0, 0.5, 1.0) for mu in (0.2, 0.45)]

    def one(h_z, mu):
        robot = eqx.tree_at(lambda r: (r.h_z, r.mu), make(), (h_z, mu))
        end = sc.profile.distance(sc.profile.duration) * (1 + 1e-12)
        geometry = solve_path_geometry(robot, sc.path, end, SETTINGS)
        family = speed_family(robot, sc, geometry, t)
        cf = closed_form_envelope(affine_loads(robot, family), mu)
        env = envelope_on_family(robot, sc, geometry, family, 0.05, 5.0, 1e-10,
                                 margin_of=sampled_margin)  # fmt: skip
        return cf.v_star, cf.status, env.v_star, env.status

    h_z, mu = (jnp.asarray(c) for c in zip(*cases, strict=True))
    v_cf, s_cf, v_env, s_env = eqx.filter_jit(jax.vmap(one))(h_z, mu)
    for i, case in enumerate(cases):
        assert ENVELOPE_STATUS[int(s_cf[i])] == "found", (case, ENVELOPE_STATUS[int(s_cf[i])])
        assert ENVELOPE_STATUS[int(s_env[i])] == "found", case
    assert_close(v_cf, v_env, rtol=1e-9, name=f"{kind} closed-form v* against the search",
                 unit="1")  # fmt: skip


# -- 5. the smallest load is refined like the peaks: tip-bound v* independent of dt ----------
@pytest.mark.slow
def test_a_tip_bound_speed_does_not_move_with_dt():
    """The speed scale at which the tall C80 (h_z = 1.5 m) first lifts a wheel (the tip
    margin alone, `Summary.tip_margin`) on the short path, braking from 2 s on, as E enters
    the arc: the inner wheel's load is smallest inside that smooth piece (the speed falls as
    the turn builds up). On a 0.1 s grid and on an uneven one of the same shape (one program:
    25 ms steps over the first 1.6 s, then one step): equal to 1e-8 relative, because the
    smallest normal load is refined inside its piece and the summary's points do not depend
    on the grid (1.41858144081151 at dt 0.1 and 0.025 s before the summary rule, 1.1e-16
    apart). Taken on the samples alone it moved with dt: 1.41911 against 1.41861 (3.5e-4)."""
    robot = nh.robocar_c80(h_z=1.5)
    sc = eqx.tree_at(lambda s: s.profile, short_scenario(),
                     nh.KnotProfile([0.0, 1.5, 2.0, 6.5], [0.0, 1.0, 1.0, 0.0]))  # fmt: skip
    tip = lambda r: r.summary.tip_margin

    def v_star(t):
        e = speed_envelope(robot, sc, SETTINGS, t, 0.05, 5.0, 1e-12, margin_of=tip)
        return e.v_star, e.status, e.run.summary.min_load_ratio, e.run.summary.min_load_time

    f = eqx.filter_jit(v_star)
    # another grid of the same shape (one program): uneven, its first 65 steps 25 ms
    uneven = jnp.concatenate([jnp.linspace(0.0, 1.6, 65), jnp.array([6.5])])
    coarse, fine = f(jnp.linspace(0.0, 6.5, 66)), f(uneven)
    for r in (coarse, fine):
        assert ENVELOPE_STATUS[int(r[1])] == "found"
        assert int(jnp.argmin(r[2])) == 0, "the inner wheel 2 of the left arc lifts first"
    assert_close(coarse[0], fine[0], rtol=1e-8, name="tip-bound v* on two grids",
                 unit="1")  # fmt: skip
