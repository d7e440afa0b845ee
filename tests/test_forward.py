"""Forward dynamics driven by the inverse-dynamics torques keeps E on the path, and clothoid
transitions make the two-wheeled robot's torques continuous."""

import dataclasses

import diffrax as dfx
import equinox as eqx
import jax
import jax.numpy as jnp
import pytest

import nonholo as nh
from conftest import assert_close
from nonholo._evaluation.metrics import peak_rate
from nonholo._model.forward import simulate_forward
from nonholo._model.loads import loads

SETTINGS = nh.SolverSettings(rtol=1e-8, atol=1e-8, max_steps=100_000)
TS = jnp.linspace(0.0, 40.0, 401)


# Each forward run compiles an implicit solver over the whole chain (~2 min on 2 cores):
# the integrated checks are slow or heavy; tests/test_dynamics.py checks pointwise, on every
# default run, that the forward dynamics of the inverse-dynamics torques gives the kinematic
# accelerations.
@pytest.mark.slow
def test_three_wheel_open_loop_forward_dynamics_stays_on_path():
    """Measured over the paper run: drift 4.3e-6 m, no-slip residual 3.1e-7 m/s."""
    run = eqx.filter_jit(simulate_forward)(nh.robocar_c80(), nh.paper_scenario(), TS, SETTINGS)
    assert bool(run.ok), f"forward run failed: {run.result}"
    assert bool(run.result == dfx.RESULTS.successful), run.result
    assert_close(run.drift, 0.0, atol=5e-5, name="open-loop drift of E (three-wheeled)",
                 unit="m")  # fmt: skip
    assert_close(run.constraint_residual, 0.0, atol=4e-6, name="no-slip residual, forward run",
                 unit="m/s")  # fmt: skip


@pytest.mark.heavy
def test_failed_forward_run_says_so_and_is_nan():
    """A run that exhausts its step budget is not ok, keeps the solver's verdict, and every
    float output is NaN (diffrax alone leaves inf after the failure, which reads as a drift)."""
    few_steps = nh.SolverSettings(rtol=1e-8, atol=1e-8, max_steps=5)
    run = eqx.filter_jit(simulate_forward)(nh.robocar_c80(), nh.paper_scenario(), TS, few_steps)
    assert not bool(run.ok), "a run stopped after 5 steps reports ok"
    assert bool(run.result == dfx.RESULTS.max_steps_reached), run.result
    assert int(run.num_steps) == 5, int(run.num_steps)
    floats = [f.name for f in dataclasses.fields(run) if eqx.is_inexact_array(getattr(run, f.name))]
    assert {"q", "qd", "p_E", "drift", "constraint_residual"} <= set(floats), floats
    for name in floats:
        assert bool(jnp.all(jnp.isnan(getattr(run, name)))), f"{name} of a failed run is not NaN"


@pytest.mark.heavy
@pytest.mark.parametrize("transition", [None, 0.5])
def test_two_wheel_forward_dynamics_with_pd_on_the_actuated_coordinates(transition):
    """Open loop, the zero-offset caster's swivel (a double integrator of tiny inertia) drifts
    (23 cm at 40 s even with clothoids); a light PD term on the actuated coordinates keeps E
    within micrometres. On the paper path beta' jumps at every line-arc join, which needs an
    impulsive swivel moment that no sampled torque supplies: the drift is larger there.
    Measured over 40 s: 3.2e-9 m with clothoids, 3.7e-5 m with joins."""
    robot = nh.pioneer_2dx()
    sc = nh.Scenario(nh.paper_path(transition=transition), nh.paper_profile())
    kp, kd = jnp.array([3.0, 3.0, 0.02]), jnp.array([0.35, 0.35, 0.004])
    run = eqx.filter_jit(simulate_forward)(robot, sc, TS, SETTINGS, kp, kd)
    assert bool(run.ok), f"forward run failed: {run.result}"
    bound = 5e-8 if transition else 4e-4
    assert_close(run.drift, 0.0, atol=bound, name="drift of E with PD (two-wheeled)", unit="m")


@pytest.mark.heavy
def test_two_wheel_forward_dynamics_with_pd_over_the_first_clothoids():
    """A shorter share of the check above: the clothoid path from rest through
    S1, A1 and both its clothoids (0 .. 15 s, sigma to 6.25 m), the same gains and sampling.
    Measured: drift 1.6e-9 m (at E's entry into the first clothoid), no-slip residual
    1.3e-7 m/s."""
    robot = nh.pioneer_2dx()
    sc = nh.Scenario(nh.paper_path(transition=0.5), nh.paper_profile())
    kp, kd = jnp.array([3.0, 3.0, 0.02]), jnp.array([0.35, 0.35, 0.004])
    ts = jnp.linspace(0.0, 15.0, 151)
    run = eqx.filter_jit(simulate_forward)(robot, sc, ts, SETTINGS, kp, kd)
    assert bool(run.ok), f"forward run failed: {run.result}"
    assert_close(run.drift, 0.0, atol=3e-8, name="drift of E with PD (two-wheeled, 15 s)",
                 unit="m")  # fmt: skip
    assert_close(run.constraint_residual, 0.0, atol=2e-6, name="no-slip residual, forward run",
                 unit="m/s")  # fmt: skip


def _transition_rates(paths, sizes=(4001, 8001)):
    """Sampled peak rates of the differential torque (tau_3 - tau_2) / 2 and of the swivel
    moment tau_beta of the two-wheeled robot on the paper's run, per path and sample count.
    One run per path on the finest grid; a coarser grid of ``n`` samples is every k-th of its
    samples ((finest - 1) / (n - 1) = k)."""
    robot = nh.pioneer_2dx()
    f = eqx.filter_jit(lambda sc, ts: loads(robot, nh.simulate(robot, sc, ts, nh.PRECISE)))
    finest = max(sizes)
    ts = jnp.linspace(0.0, 40.0, finest)
    rates, swivel = {}, {}
    for name, path in paths.items():
        u = f(nh.Scenario(path, nh.paper_profile()), ts).u
        for n in sizes:
            k, rest = divmod(finest - 1, n - 1)
            assert rest == 0, (finest, n)
            rates[name, n] = float(peak_rate(0.5 * (u[::k, 1] - u[::k, 0]), ts[::k]))
            swivel[name, n] = float(peak_rate(u[::k, 2], ts[::k]))
    return rates, swivel


def test_clothoid_transitions_make_torques_continuous():
    """Differential torque (tau_3 - tau_2) / 2, which turns the two-wheeled robot: a jump at
    each line-arc join (its sampled peak rate doubles when the sampling is halved); with
    0.5 m clothoids its peak rate converges. The swivel moment tau_beta contains
    d kappa / ds, which still jumps at each clothoid end: its peak rate doubles with
    clothoids too (measured 0.0133, 0.0266 N m/s at 4001, 8001 samples)."""
    rates, swivel = _transition_rates(
        {"joins": nh.paper_path(), "clothoids": nh.paper_path(transition=0.5)}
    )
    assert rates["joins", 8001] / rates["joins", 4001] > 1.9, rates
    assert_close(rates["clothoids", 8001], rates["clothoids", 4001], rtol=0.05,
                 name="peak differential torque rate with clothoids", unit="N m/s")  # fmt: skip
    assert rates["clothoids", 4001] < 0.05 * rates["joins", 4001], rates
    assert swivel["clothoids", 8001] / swivel["clothoids", 4001] > 1.9, swivel


@pytest.mark.heavy
def test_bloss_transitions_make_the_swivel_moment_continuous():
    """With Bloss transitions (curvature rate continuous) the swivel moment's sampled peak
    rate converges (measured 0.00148, 0.00154 N m/s at 4001, 8001 samples)."""
    _, swivel = _transition_rates({"bloss": nh.paper_path(transition=0.5, transition_kind="bloss")})
    assert_close(swivel["bloss", 8001], swivel["bloss", 4001], rtol=0.1,
                 name="peak swivel moment rate with Bloss transitions", unit="N m/s")  # fmt: skip
    assert swivel["bloss", 4001] < 0.2 * 0.0133, swivel


def test_paper_path_transition_keeps_the_turns():
    path = nh.paper_path(transition=0.5)
    assert_close(path.heading(path.length), 0.0, atol=1e-13, name="final heading", unit="rad")
    with pytest.raises(ValueError, match=r"paper_path\.transition must be shorter"):
        nh.paper_path(transition=4.0)
    g = jax.grad(lambda L: nh.paper_path(transition=L).position(30.0)[1])(0.5)
    assert bool(jnp.isfinite(g))
