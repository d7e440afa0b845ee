"""`nonholo envelope`'s factored grid (`compute_envelopes`: each geometry solved once, its
points searched together from the closed form, derivatives in forward mode) against an
independent reference: `speed_envelope` point by point (its own geometry solve and the
24-speed scan), and central differences of that reference for the derivatives. A file of
its own, so that the test workers share the slow checks evenly."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import nonholo as nh
from nonholo._analyses.envelope import FOUND, speed_envelope
from nonholo._files.sweep_file import sweep_from_dict
from nonholo._model.params import apply, current_value
from nonholo._runners.envelope_grid import compute_envelopes, envelope_options

#: The differentiated parameters: a friction axis, a geometry axis, a dynamics axis, and a
#: dynamic parameter that is no axis; with each one's relative central-difference step.
STEPS = {"robot.mu": 1e-3, "path.segments.1.radius": 1e-2, "robot.m1": 1e-3, "robot.h_z": 1e-2}
M1 = float(nh.robocar_c80().m1)
CONFIG = {
    "robot": {"kind": "three_wheel", "overrides": {"h_z": 0.4}},  # load transfer on
    "scenario": {"preset": "paper"},
    "sampling": {"dt": 0.4},
    "solver": {"rtol": 1e-10, "atol": 1e-10},
    "axes": [
        {"param": "path.segments.1.radius", "label": "R1", "values": [1.2, 3.0]},
        {"param": "robot.m1", "label": "m1", "values": [M1, 1.3 * M1]},
        {"param": "robot.mu", "label": "mu", "values": [0.25, 0.5]},
    ],
    "envelope": {"rtol": 1e-12, "derivatives": list(STEPS)},
}


@pytest.mark.slow  # three programs: the factored values and derivatives, the reference
def test_factored_grid_equals_point_by_point_searches_and_their_differences():
    """Over R1 x m1 x mu (2 x 2 x 2, the C80 at h_z = 0.4 m): v* and the status of every
    point equal the reference's, every derivative column equals the central differences of
    the reference (Richardson-extrapolated from steps h and h/2), and the binding wheel and
    cause agree."""
    plan = sweep_from_dict(CONFIG)
    opts = envelope_options(plan)
    info: dict = {}
    got, _, _ = compute_envelopes(plan, opts, info=info)
    assert info["geometries"] == 2 and info["points_per_call"] == 4  # R1 outer; m1, mu inner

    names = list(STEPS)
    values = plan.run_values()
    x0 = np.stack([values[n] if n in values else
                   np.full(plan.num_runs, current_value(plan.robot, plan.scenario, n))
                   for n in names], -1)  # fmt: skip
    n = int(round(float(plan.scenario.profile.duration) / plan.dt)) + 1

    def reference(x):
        robot, sc = apply(plan.robot, plan.scenario, dict(zip(names, x, strict=True)))
        t = jnp.linspace(0.0, sc.profile.duration, n)
        env = speed_envelope(robot, sc, plan.settings, t, 0.05, 5.0, 1e-12)
        return env.v_star, env.status, env.binding_cause, jnp.argmax(env.run.summary.peak_slip_ratio)

    steps = np.array([STEPS[k] for k in names]) * np.abs(x0)  # (runs, params)
    rows = [x0]
    for j in range(len(names)):
        for frac in (1.0, 0.5):
            for sign in (1.0, -1.0):
                rows.append(x0 + sign * frac * steps[:, j : j + 1] * np.eye(len(names))[j])
    X = np.concatenate(rows)  # (runs * (1 + 4 p), p)
    v, status, cause, wheel = (np.asarray(a) for a in
                               jax.jit(lambda X: jax.lax.map(reference, X))(jnp.asarray(X)))  # fmt: skip
    R = plan.num_runs
    v_ref, status_ref = v[:R], status[:R]
    np.testing.assert_array_equal(got["status"], status_ref)
    found = status_ref == FOUND
    assert found.sum() >= 6, status_ref  # most points have a root in [0.05, 5]
    rel = np.abs(got["v_star"][found] - v_ref[found]) / v_ref[found]
    np.testing.assert_array_equal(got["binding_cause"][found], cause[:R][found])
    np.testing.assert_array_equal(got["binding_wheel"][found], wheel[:R][found])
    V = v[R:].reshape(len(names), 2, 2, R)  # (param, frac, sign, run)
    fd_h = (V[:, 0, 0] - V[:, 0, 1]) / (2 * steps.T)
    fd_h2 = (V[:, 1, 0] - V[:, 1, 1]) / steps.T
    fd = (4 * fd_h2 - fd_h) / 3  # (param, run)
    # each derivative as an elasticity, x dv*/dx / v*: within 1e-3 relative or 1e-5 absolute
    # (measured: 5e-7 absolute at worst, m1's; 1.3e-6 relative for mu)
    worst = {}
    for j, name in enumerate(names):
        d = got[f"d_v_star_d_{name.replace('.', '_')}"]
        assert np.all(np.isnan(d[~found]))
        scale = np.abs(x0[found, j]) / v_ref[found]
        e, e_ref = d[found] * scale, fd[j, found] * scale
        worst[name] = float(np.max(np.abs(e - e_ref) / (1e-3 * np.abs(e_ref) + 1e-5)))
    print("v* against the reference:", rel.max(), "derivatives (of the bound):", worst)
    assert rel.max() < 5e-9  # measured 5.9e-11
    assert max(worst.values()) < 1.0  # measured 0.05 of the bound
