"""Gradients through a kinematic parameter (a path radius: the geometry solve's tangent,
`Geometry.state` and the peak refinement) and the friction coefficient, against central
differences, for both robots, on a short path (line, arc, line; 41 samples). Each robot's
check is one compiled program: `jax.jvp` of the run's summary, whose primal outputs at the
perturbed points give the differences."""

import diffrax as dfx
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import nonholo as nh
from nonholo._evaluation.runs import run
from test_edges import T_SHORT, short_scenario

FORWARD = nh.SolverSettings(1e-10, 1e-10, adjoint=dfx.ForwardMode())
#: Relative central-difference steps of (R1, mu), with Richardson extrapolation (h, h/2).
FD_STEP = 1e-3
#: Tolerances, 14-23x the worst error measured (2.2e-6 and 7.2e-5, both d energy / d R1,
#: whose elasticity is ~1e-3: the floor of the relative error below).
RTOL_GRADIENT = {"three_wheel": 5e-5, "two_wheel": 1e-3}


def _outputs(kind):
    """Outputs of one short run as a function of (R1, mu): every contact's peak slip ratio
    (refined inside its piece: its derivative needs the polished peak location), the
    energy and every actuator's RMS motor moment (the quadrature on the moving events)."""
    make = nh.robocar_c80 if kind == "three_wheel" else nh.pioneer_2dx

    def f(x):
        robot = eqx.tree_at(lambda r: r.mu, make(), x[1])
        # gentler acceleration, faster on the arc: the peaks sit on the arc and move with R1
        sc = eqx.tree_at(
            lambda s: s.profile,
            short_scenario(x[0]),
            nh.KnotProfile([0.0, 2.5, 5.0, 6.5], [0.0, 1.2, 1.2, 0.0]),
        )
        s = run(robot, sc, T_SHORT, FORWARD).summary
        return jnp.concatenate([s.peak_slip_ratio, s.energy[None], s.rms_motor_torque])

    return f


@pytest.mark.parametrize("kind", ["three_wheel", "two_wheel"])
def test_gradients_through_a_radius_and_mu_match_central_differences(kind):
    """d(outputs)/d(R1, mu) by forward mode through the geometry solve (diffrax.ForwardMode)
    against central differences of the same outputs, Richardson-extrapolated from steps
    1e-3 and 5e-4 relative. R1 changes the geometry: the solve's tangent, the join's time
    and `Geometry.state` all enter."""
    f = _outputs(kind)
    jvp = eqx.filter_jit(lambda x, v: jax.jvp(f, (x,), (v,)))
    x0 = jnp.asarray([1.2, 0.3])
    eye = np.eye(2)
    value, _ = jvp(x0, jnp.asarray(eye[0]))
    J = np.stack([np.asarray(jvp(x0, jnp.asarray(eye[j]))[1]) for j in range(2)], 1)
    steps = FD_STEP * np.asarray(x0)
    pts = [np.asarray(x0) + s * frac * steps[j] * eye[j]
           for j in range(2) for frac in (1.0, 0.5) for s in (1.0, -1.0)]  # fmt: skip
    F = np.stack([np.asarray(jvp(jnp.asarray(p), jnp.asarray(eye[0]))[0])
                  for p in pts]).reshape(2, 2, 2, -1)  # fmt: skip
    central = (F[:, :, 0] - F[:, :, 1]) / (
        2.0 * np.array([1.0, 0.5])[None, :, None] * steps[:, None, None]
    )  # (param, h, out)
    fd = (4.0 * central[:, 1] - central[:, 0]) / 3.0  # Richardson: O(h^4)
    value = np.asarray(value)
    # relative to |fd|, floored at 1e-3 |output| / theta (an elasticity of 1e-3)
    scale = np.maximum(np.abs(fd.T), 1e-3 * np.abs(value)[:, None] / np.asarray(x0)[None, :])
    err = np.abs(J - fd.T) / scale
    print(kind, "worst relative gradient error", err.max(), "\n", err)
    assert np.all(np.isfinite(J))
    assert err.max() <= RTOL_GRADIENT[kind], err
