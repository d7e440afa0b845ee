"""Design sensitivities (`nonholo.sensitivities`): every gradient against central finite
differences of an independent evaluation (`nonholo.run` and, for v*,
`nonholo.envelope.speed_envelope` at a 1e4 times tighter search, with the parameters set by
`nonholo.params.apply`, jitted on their own), the elasticity against a central
difference in log space, and bad names refused before any compile.

The gradient checks of both robots (one forward-mode program through the geometry solve per
robot and its reference: ~2.5 min each on 2 cores) are slow checks, so CI runs them; forward
against reverse mode and the design optimisations are heavy; the default suite runs the
compile-free ones."""

import subprocess
import sys

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest

import nonholo as nh
from conftest import assert_close
from nonholo import sensitivities as S
from nonholo._analyses.envelope import FOUND, speed_envelope
from nonholo._evaluation.runs import run
from nonholo._files.scenario_file import ConfigError
from nonholo._model.params import apply

#: Tight tolerances, so that the solver's error stays far below the finite differences'.
SETTINGS = nh.SolverSettings(rtol=1e-12, atol=1e-12)
#: s. Not 0.2: on the paper's scenario E reaches its first join at t = 6 s, on a 0.2 s grid
#: instant, and the C80 its third 7e-6 s from one. Where an event crosses a grid instant the
#: quadrature's intervals swap and the discrete run's derivative steps (by about the
#: quadrature's error over an interval; measured on the C80's energy against R1: central
#: differences spread by 2e-4 of the scale below between steps 1e-4 and 2e-4), so a central
#: difference across it is no derivative. On this grid every event is >= 0.023 s from the
#: grid; a parameter step moves an event by < 1e-3 s.
DT = 0.23

CASES = {
    "three_wheel": (
        nh.robocar_c80,
        ["robot.r", "robot.l", "robot.k", "path.segments.1.radius",
         "robot.m1", "robot.i_N", "robot.I_z1", "robot.M_o", "robot.mu"],
        ["peak_drive_motor_torque", "rms_drive_motor_torque", "peak_steer_torque",
         "peak_steer_motor_torque", "energy", "peak_slip_ratio_2", "peak_slip_ratio_3",
         "peak_slip_ratio_4", "travel_time", "v_star"],
    ),
    "two_wheel": (
        nh.pioneer_2dx,
        ["robot.r", "robot.l1", "robot.l2", "robot.l", "path.segments.1.radius",
         "robot.m1", "robot.i_N", "robot.I_z1", "robot.mu"],
        ["peak_motor_torque_2", "peak_motor_torque_3", "rms_motor_torque_2",
         "rms_motor_torque_3", "peak_swivel_torque", "energy", "peak_slip_ratio_2",
         "peak_slip_ratio_3", "peak_slip_ratio_4", "travel_time", "v_star"],
    ),
}  # fmt: skip


def _reference(robot, scenario, params, metrics):
    """Metrics as a function of the parameter vector, evaluated apart from the API (v*: the
    envelope search to rtol 1e-12, the API's is 1e-8)."""
    table = S.summary_metrics(robot)
    n = S.num_samples(float(scenario.profile.duration), DT)

    @eqx.filter_jit
    def f(x):
        r, s = apply(robot, scenario, dict(zip(params, x, strict=True)))
        t = jnp.linspace(0.0, s.profile.duration, n)
        summ = run(r, s, t, SETTINGS).summary
        out = []
        for m in metrics:
            if m == "v_star":
                env = speed_envelope(r, s, SETTINGS, t, rtol=1e-12, max_iterations=200)
                out.append(jnp.where(env.status == FOUND, env.v_star, jnp.nan))
            else:
                out.append(table[m][0](summ))
        return jnp.stack(out)

    return f


#: Central differences by least squares: a cubic fitted to 9 values at steps k h,
#: k = -4..4, h = 2.5e-4 theta (the slope of the fit is a central-difference stencil whose
#: truncation is O(h^4) and which averages the solver's noise). A plain two-point difference
#: at 1e-4 theta was noise-limited where a metric is small: the two-wheeled robot's RMS motor
#: moment of wheel 2 (1.7e-3 N m) scatters by 4e-11 of itself from run to run, which a
#: 2e-5 m step in l1 turns into 4.5e-5 of the scale below; the fit agrees with autodiff to
#: 1.5e-6 there.
STEPS = np.arange(-4, 5)
REL_STEP = 2.5e-4


def _slopes(f, x0, j):
    h = REL_STEP * abs(x0[j])
    values = []
    for k in STEPS:
        x = x0.copy()
        x[j] += k * h
        values.append(np.asarray(f(jnp.asarray(x))))
    values = np.stack(values)  # (9, metrics)
    basis = np.vander(STEPS * h, 4, increasing=True)  # 1, d, d^2, d^3
    coef, *_ = np.linalg.lstsq(basis, values, rcond=None)
    return coef[1]


RTOL = 1e-5
#: v*: bounded by the envelope search's tolerance, not by the run.
RTOL_V_STAR = 1e-4


@pytest.mark.slow
@pytest.mark.parametrize("kind", list(CASES))
def test_gradients_match_central_differences(kind):
    make, params, metrics = CASES[kind]
    robot, scenario = make(), nh.paper_scenario()
    ds = S.sensitivities(robot, scenario, metrics, params, dt=DT, settings=SETTINGS)
    # forward mode through the geometry solve (diffrax.ForwardMode): 9 parameters, 10+ metrics
    assert ds.attrs["status"] == "ok" and ds.attrs["mode"] == "forward"
    f = _reference(robot, scenario, params, metrics)
    x0 = S.base_values(robot, scenario, params)
    value = np.asarray(f(jnp.asarray(x0)))
    assert np.all(np.isfinite(value)), dict(zip(metrics, value, strict=True))
    # v* of the API (search to rtol 1e-8) against the tight reference
    vrtol = [1e-7 if m == "v_star" else 1e-9 for m in metrics]
    assert_close(ds.value.values, value, rtol=np.asarray(vrtol), name=f"{kind} metric values",
                 unit="mixed")  # fmt: skip
    failures, worst = [], {}
    for j, p in enumerate(params):
        fd = _slopes(f, x0, j)
        g = ds.gradient.sel(parameter=p).values
        # Relative to |fd|, floored at 1e-2 |J| / theta (an elasticity of 0.01): a gradient
        # that is zero in exact arithmetic (the steering moment against the wheel radius)
        # differences to the solver's noise.
        scale = np.abs(value) / abs(x0[j])
        err = np.abs(g - fd) / np.maximum(np.abs(fd), 1e-2 * scale)
        for i, m in enumerate(metrics):
            print(f"{kind} d {m} / d {p}: ad {g[i]:.10g} fd {fd[i]:.10g} rel {err[i]:.2e}")
            worst[m] = max(worst.get(m, 0.0), float(err[i]))
            if not err[i] <= (RTOL_V_STAR if m == "v_star" else RTOL):
                failures.append(
                    f"d {m} [{ds.metric_units.values[i]}] / d {p} "
                    f"[{ds.parameter_units.values[j]}]: autodiff {g[i]!r}, central difference "
                    f"{fd[i]!r}, relative error {err[i]:.2e}"
                )
    print(f"{kind}: worst relative gradient error per metric", worst)
    assert not failures, "\n".join(failures)

    # Elasticity: d ln J / d ln theta by a central difference in log space (step 1e-3).
    for j, p in enumerate(params):
        up, down = x0.copy(), x0.copy()
        up[j], down[j] = x0[j] * np.exp(1e-3), x0[j] * np.exp(-1e-3)
        fu, fdn = np.asarray(f(jnp.asarray(up))), np.asarray(f(jnp.asarray(down)))
        el_fd = (np.log(fu) - np.log(fdn)) / 2e-3
        el = ds.elasticity.sel(parameter=p).values
        assert_close(el, el_fd, atol=1e-4, name=f"{kind} elasticity w.r.t. {p}", unit="1")
        # (value: the reference run's, equal to the API's to ~4e-11, asserted above)
        assert_close(el, ds.gradient.sel(parameter=p).values * x0[j] / ds.value.values,
                     rtol=1e-12, name=f"{kind} elasticity = theta g / J w.r.t. {p}",
                     unit="1")  # fmt: skip


@pytest.mark.heavy
def test_forward_and_reverse_mode_agree_and_series_jacobian():
    """Forward mode (diffrax.ForwardMode through the geometry solve) and reverse mode
    (RecursiveCheckpointAdjoint) must give the same gradients, geometry parameters included
    (measured 1.8e-10 without them), and the series Jacobian's column for a parameter must
    match a central difference."""
    robot, scenario = nh.robocar_c80(), nh.paper_scenario()
    params = ["robot.m1", "robot.i_N", "robot.M_o", "profile.speed_scale", "robot.r",
              "path.segments.1.radius"]  # fmt: skip
    metrics = ["peak_drive_motor_torque", "rms_drive_motor_torque", "peak_steer_torque",
               "energy", "peak_slip_ratio_4", "travel_time"]  # fmt: skip
    fwd = S.sensitivities(robot, scenario, metrics, params, dt=DT, settings=SETTINGS)
    rev = S.sensitivities(robot, scenario, metrics, params, dt=DT, settings=SETTINGS,
                          mode="reverse")  # fmt: skip
    assert fwd.attrs["mode"] == "forward" and rev.attrs["mode"] == "reverse"
    assert_close(fwd.gradient.values, rev.gradient.values, rtol=1e-8, atol=1e-12,
                 name="forward vs reverse gradients", unit="mixed")  # fmt: skip
    # travel time T / c: d/dc at c = 1 is -T
    assert_close(fwd.gradient.sel(metric="travel_time", parameter="profile.speed_scale"),
                 -40.0, rtol=1e-12, name="d travel time / d speed scale", unit="s")  # fmt: skip

    da = S.series_jacobian(robot, scenario, "drive_motor_torque", ["robot.m1"], dt=DT,
                           settings=SETTINGS)  # fmt: skip
    assert da.dims == ("t", "parameter")
    n = S.num_samples(40.0, DT)

    @eqx.filter_jit
    def series(m1):
        r = eqx.tree_at(lambda b: b.m1, robot, m1)
        res = run(r, scenario, jnp.linspace(0.0, 40.0, n), SETTINGS)
        return res.grid()[1].drive_motor

    h = 1e-4 * 980.0
    fd = (np.asarray(series(980.0 + h)) - np.asarray(series(980.0 - h))) / (2 * h)
    # M_n is affine in m1: the central difference is exact up to rounding.
    assert_close(da.values[:, 0], fd, rtol=1e-7, atol=1e-12,
                 name="d drive_motor_torque(t) / d m1", unit="N m / kg")  # fmt: skip


# -- compile-free checks ------------------------------------------------------------------------
def test_metric_names_follow_the_declarations():
    c80, p2 = nh.robocar_c80(), nh.pioneer_2dx()
    assert {"peak_slip_ratio_2", "peak_slip_ratio_3", "peak_slip_ratio_4", "peak_steer_torque",
            "rms_drive_motor_torque", "energy", "travel_time", "v_star"} <= set(
        S.metric_names(c80))  # fmt: skip
    assert {"peak_slip_ratio_2", "peak_slip_ratio_3", "peak_motor_torque_2",
            "rms_motor_torque_3", "peak_swivel_torque"} <= set(S.metric_names(p2))  # fmt: skip
    assert "peak_steer_torque" not in S.metric_names(p2)


def test_bad_names_are_refused():
    robot, sc = nh.robocar_c80(), nh.paper_scenario()
    with pytest.raises(ConfigError, match="unknown metric 'peak_nothing'.*accepted: "):
        S.validate(robot, sc, ["peak_nothing"], ["robot.m1"])
    with pytest.raises(ConfigError, match="unknown parameter 'robot.zz'.*robot.m1"):
        S.validate(robot, sc, ["energy"], ["robot.zz"])
    S.validate(robot, sc, ["v_star", "energy"], ["robot.m1"])  # the envelope's v* is a metric
    # forward mode while there are no more parameters than outputs
    assert S.choose_mode(robot, ["robot.m1", "robot.r"], num_outputs=2) == "forward"
    assert S.choose_mode(robot, ["robot.m1", "robot.r", "robot.l"], num_outputs=2) == "reverse"
    assert S.choose_mode(robot, ["robot.m1"], "reverse", num_outputs=9) == "reverse"
    with pytest.raises(ValueError, match="mode must be auto, forward or reverse"):
        S.choose_mode(robot, ["robot.m1"], "sideways")
    # T* of the fastest profile: forward mode only, and only where the loads are cones
    with pytest.raises(ConfigError, match="'fastest_travel_time' differentiates in forward "
                                          "mode only; accepted modes for it: auto, forward"):
        S.sensitivities(robot, sc, ["fastest_travel_time", "energy"], ["robot.m1"], dt=0.2,
                        settings=SETTINGS, mode="reverse")  # fmt: skip
    leaky = nh.pioneer_2dx(h_z=0.1, axle_share="optimistic_bound")
    with pytest.raises(ConfigError, match="metric 'fastest_travel_time': .*h_z"):
        S.validate(leaky, sc, ["fastest_travel_time"], ["robot.m1"])


@pytest.mark.parametrize(
    "args, message",
    [(["--metric", "bogus"], "--metric: unknown metric 'bogus'; accepted: "),
     (["--param", "robot.zz"], "--param: unknown parameter 'robot.zz'"),
     (["--param", "robot.m1", "--param", "robot.m1"], "--param: parameters repeated")],
)  # fmt: skip
def test_cli_bad_names_exit_2(tmp_path, args, message):
    cfg = tmp_path / "one.toml"
    cfg.write_text('[robot]\nkind = "three_wheel"\npreset = "robocar_c80"\n[scenario]\n'
                   'preset = "paper"\n[sampling]\ndt = 0.2\n[solver]\nrtol = 1e-8\n'
                   'atol = 1e-8\n')  # fmt: skip
    proc = subprocess.run([sys.executable, "-m", "nonholo.cli", "sensitivities", str(cfg), *args],
                          capture_output=True, text=True, timeout=120)  # fmt: skip
    assert proc.returncode == 2, proc.stderr
    assert message in " ".join(proc.stderr.split()), proc.stderr
    assert "Traceback" not in proc.stderr


@pytest.mark.heavy
def test_design_optimisation_improves_and_a_fresh_run_meets_the_limits():
    """The C80 design (i_N, r, speed scale; r changes the geometry) shortens the travel time,
    and a fresh `nonholo.run` of the optimum, read through its `Summary` alone,
    meets every limit. Measured: 40 s -> 24.34 s in 15 BFGS steps (r grows to 0.39 m: no
    bound here; notebook 04 bounds it). This and the two-wheeled design: 85 s here together."""
    from nonholo import design

    settings = nh.SolverSettings(rtol=1e-8, atol=1e-8)
    problem = design.DesignProblem(
        nh.robocar_c80(), nh.paper_scenario(), ("robot.i_N", "robot.r", "profile.speed_scale"),
        slip_limit=0.9, torque_limits={"drive_motor_torque": 4.5}, motor_speed_limit=480.0,
        dt=0.2, settings=settings,
    )  # fmt: skip
    res = design.optimise(problem, max_steps=15)
    assert res.travel_time < 0.9 * res.travel_time0, (res.travel_time, res.travel_time0)
    values = dict(zip(problem.params, res.theta, strict=True))
    robot, scenario = apply(problem.robot, problem.scenario,
                            {k: jnp.asarray(v) for k, v in values.items()})  # fmt: skip
    T = float(scenario.profile.duration)
    t = jnp.linspace(0.0, T, S.num_samples(40.0, 0.2))
    fresh = eqx.filter_jit(run)(robot, scenario, t, settings)
    s = fresh.summary
    assert bool(s.ok)
    assert_close(T, res.travel_time, rtol=1e-12, name="travel time of the optimum", unit="s")
    assert np.all(np.asarray(s.peak_slip_ratio) <= 0.9), np.asarray(s.peak_slip_ratio)
    assert float(s.peak_drive_motor_torque) <= 4.5
    omega = np.asarray(fresh.grid()[0].omega)[:, :2]
    assert float(robot.i_N) * np.max(np.abs(omega)) <= 480.0


@pytest.mark.heavy
def test_two_wheel_design_lowers_rms_torque_and_a_fresh_run_meets_the_limits():
    """The Pioneer's track and wheel radius (both change the geometry) lower the mean of
    its wheel motors' RMS torques; a fresh run of the optimum meets every limit and bound.
    Measured: RMS 1.712 / 1.791 mN m -> 1.684 / 1.750 mN m (l2 0.165 -> 0.196 m,
    r 0.0825 -> 0.0799 m, the motor speed limit nearly active) in 15 BFGS steps."""
    from nonholo import design

    settings = nh.SolverSettings(rtol=1e-8, atol=1e-8)
    problem = design.DesignProblem(
        nh.pioneer_2dx(), nh.paper_scenario(), ("robot.l2", "robot.r"), slip_limit=0.9,
        torque_limits={"motor_torque_2": 0.006, "motor_torque_3": 0.006},
        motor_speed_limit=520.0, dt=0.2, settings=settings,
        objective=("rms_motor_torque_2", "rms_motor_torque_3"),
        bounds={"robot.l2": (0.12, 0.25)},
    )  # fmt: skip
    res = design.optimise(problem, max_steps=15)
    assert np.mean(res.objective / res.objective0) < 0.995, (res.objective, res.objective0)
    values = dict(zip(problem.params, res.theta, strict=True))
    assert 0.12 < values["robot.l2"] < 0.25
    robot, scenario = apply(problem.robot, problem.scenario,
                            {k: jnp.asarray(v) for k, v in values.items()})  # fmt: skip
    t = jnp.linspace(0.0, 40.0, S.num_samples(40.0, 0.2))
    fresh = eqx.filter_jit(run)(robot, scenario, t, settings)
    s = fresh.summary
    assert bool(s.ok)
    assert_close(np.asarray(s.rms_motor_torque[:2]), res.objective, rtol=1e-9,
                 name="RMS motor torques of the optimum", unit="N m")  # fmt: skip
    assert np.all(np.asarray(s.peak_slip_ratio) <= 0.9)
    assert np.all(np.asarray(s.peak_motor_torque[:2]) <= 0.006)
    omega = np.asarray(fresh.grid()[0].omega)[:, :2]
    assert float(robot.i_N) * np.max(np.abs(omega)) <= 520.0


def test_design_problem_refuses_bad_input():
    from nonholo import design

    base = dict(slip_limit=0.9, torque_limits={}, motor_speed_limit=None, dt=0.2,
                settings=nh.SolverSettings(rtol=1e-8, atol=1e-8))  # fmt: skip
    robot, sc = nh.pioneer_2dx(), nh.paper_scenario()
    with pytest.raises(ValueError, match="objective: unknown metric 'speed'"):
        design.DesignProblem(robot, sc, ("robot.r",), objective=("speed",), **base)
    with pytest.raises(ValueError, match="bounds: 'robot.l2' is not a design variable"):
        design.DesignProblem(robot, sc, ("robot.r",), bounds={"robot.l2": (0.1, 0.2)}, **base)
    with pytest.raises(ValueError, match="bounds: robot.r needs low < high"):
        design.DesignProblem(robot, sc, ("robot.r",), bounds={"robot.r": (0.2, 0.1)}, **base)
    with pytest.raises(ValueError, match="torque_limits: unknown motor 'steer_motor_torque'"):
        design.DesignProblem(robot, sc, ("robot.r",), **{
            **base, "torque_limits": {"steer_motor_torque": 1.0}})  # fmt: skip
