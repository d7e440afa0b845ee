"""Static normal loads: the moment balance about the driving axle, written out by hand from
Table 1 (three-wheeled) and the `pioneer_2dx` preset (two-wheeled), never through the code
under test; the paper's friction limits; refusal of designs whose centre of gravity leaves the
support; no check (and the plain formula) under tracing."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import nonholo as nh
from conftest import assert_close
from nonholo._model.loads import loads

loads_jit = eqx.filter_jit(loads)

G = 9.81
# Table 1: frame m1 = 980 kg at h ahead of the rear axle A, two driving wheels m2 = 16 kg
# each at A, wheel 4 (with steering wheel 5) m4 = 24 kg at l.
M1, M2, M4 = 980.0, 16.0, 24.0
# pioneer_2dx: body 7.4 kg at h (ahead of A for h > 0), wheels 0.6 kg each at A, caster
# 0.4 kg at -l.
P1, P2, P4 = 7.4, 0.6, 0.4


def _three_wheel_by_hand(h, l):
    """(N_2, N_3, N_4) (N): moments about A, N_4 l = m4 g l + m1 g h; vertical forces,
    N_2z + N_4 = (m1 + 2 m2 + m4) g; the axle's N_2z split equally (roll balance: the
    centre of gravity on the body axis), N_2 = N_3 = N_2z / 2."""
    N_4 = (M4 + M1 * h / l) * G
    N_2z = (M1 + 2 * M2 + M4) * G - N_4
    return N_2z / 2, N_2z / 2, N_4


@pytest.mark.parametrize("l", [0.5, 0.7, 1.2])
@pytest.mark.parametrize("h", [0.05, 0.35, 0.65])
def test_three_wheel_loads_follow_moment_balance(h, l):
    N_2, N_3, N_4 = _three_wheel_by_hand(h, l)
    if min(N_2, N_4) <= 0.0:  # h = 0.65 > l (1 + 2 m2 / m1) = 0.5163 for l = 0.5
        with pytest.raises(ValueError, match=r"ThreeWheelRobot\.h must lie in"):
            nh.robocar_c80(h=h, l=l)
        return
    robot = nh.robocar_c80(h=h, l=l)
    assert_close(robot.normal_loads(), [N_2, N_3, N_4], rtol=1e-12,
                 name=f"normal loads (2, 3, 4) for h = {h} m, l = {l} m", unit="N")  # fmt: skip


def test_friction_limits_of_loads_follow_the_design(paper_three):
    """`loads` compares friction with mu N of the robot's own design (h = 0.05 m here):
    mu N_2z = 0.2 (32 + 980 - 70) 9.81 = 0.2 * 942 * 9.81 = 1848.204 N on the axle, half on
    each of wheels 2 and 3 (924.102 N), mu N_4 = 0.2 (24 + 980 * 0.05 / 0.7) 9.81 =
    0.2 * 94 * 9.81 = 184.428 N (h_z = 0: no load transfer)."""
    limits = loads_jit(nh.robocar_c80(h=0.05), paper_three).friction_limit
    assert_close(limits, [924.102, 924.102, 184.428], rtol=1e-12,
                 name="friction limits mu N (2, 3, 4)", unit="N")  # fmt: skip


def test_three_wheel_preset_loads_and_paper_limits():
    # h = l / 2: N_2z = (2 * 16 + 980 / 2) * 9.81 = 522 * 9.81 = 5120.82 N (axle),
    #            N_2 = N_3 = 2560.41 N,
    #            N_4  = (24 + 980 / 2) * 9.81     = 514 * 9.81 = 5042.34 N.
    robot = nh.robocar_c80()
    assert_close(robot.normal_loads(), [2560.41, 2560.41, 5042.34], rtol=1e-12,
                 name="preset normal loads (2, 3, 4)", unit="N")  # fmt: skip
    mu_N = np.asarray(robot.mu * robot.normal_loads())
    limits = np.array([mu_N[0] + mu_N[1], mu_N[2]])  # the paper's: axle (2z) and wheel 4
    assert_close(limits, [1024.164, 1008.468], rtol=1e-12, name="mu N (2z = 2 + 3, 4)",
                 unit="N")  # fmt: skip
    assert np.round(limits, 1).tolist() == [1024.2, 1008.5], f"paper's limits, got {limits}"


@pytest.mark.parametrize(
    "overrides",
    [
        dict(h=-0.0172),  # N_4 < 0: 24 + 980 h / 0.7 < 0 for h < -24 * 0.7 / 980 = -0.0171429
        dict(h=-24.0 * 0.7 / 980.0),  # N_4 = 0 exactly: refused too
        dict(h=0.723),  # N_2z < 0: h > 0.7 (1 + 32 / 980) = 0.722857
        dict(h=0.65, l=0.5),  # N_2z < 0: h > 0.5 (1 + 32 / 980) = 0.516327
    ],
)
def test_three_wheel_refuses_centre_of_gravity_outside_support(overrides):
    with pytest.raises(
        ValueError,
        match=r"ThreeWheelRobot\.h must lie in \(-m4 l / m1, l \(1 \+ 2 m2 / m1\)\) = \(",
    ):
        nh.robocar_c80(**overrides)


def test_three_wheel_support_range_follows_the_masses():
    # m1 = 400 kg: (-24 * 0.7 / 400, 0.7 (1 + 32 / 400)) = (-0.042, 0.756) m.
    nh.robocar_c80(h=0.755, m1=400.0)
    with pytest.raises(ValueError, match=r"= \(-0\.042, 0\.756\) m .* got 0\.757"):
        nh.robocar_c80(h=0.757, m1=400.0)


def test_three_wheel_centre_of_gravity_on_the_axle_is_admissible():
    # h = 0: wheel 4 carries only its own weight, 24 * 9.81 = 235.44 N; the axle the rest,
    # (980 + 32) * 9.81 = 9927.72 N, half on each wheel. Just inside the lower bound N_4
    # stays positive.
    assert_close(nh.robocar_c80(h=0.0).normal_loads(), [4963.86, 4963.86, 235.44], rtol=1e-12,
                 name="normal loads (2, 3, 4) for h = 0", unit="N")  # fmt: skip
    # h = -0.017: N_4 = (24 - 980 * 0.017 / 0.7) * 9.81 = 0.2 * 9.81 = 1.962 N.
    assert_close(nh.robocar_c80(h=-0.017).normal_loads()[2], 1.962, rtol=1e-12,
                 name="N_4 for h = -0.017 m", unit="N")  # fmt: skip


def test_three_wheel_loads_traced_and_differentiable():
    """Under vmap/jit there is no host check (h = 0.9 would tip: the loads say so), and the
    loads differentiate: dN_4/dh = m1 g / l = 980 * 9.81 / 0.7 = 13734 N/m."""
    hs = jnp.array([0.05, 0.35, 0.9])
    got = jax.jit(jax.vmap(lambda h: nh.robocar_c80(h=h).normal_loads()))(hs)
    expected = np.array([_three_wheel_by_hand(float(h), 0.7) for h in hs])
    assert_close(got, expected, rtol=1e-12, name="vmapped normal loads", unit="N")
    assert float(got[2, 0]) < 0.0, "h = 0.9 m: the axle would have to pull the robot down"
    dN_4 = jax.grad(lambda h: eqx.tree_at(lambda r: r.h, nh.robocar_c80(), h).normal_loads()[2])
    assert_close(dN_4(0.35), 13734.0, rtol=1e-12, name="dN_4/dh", unit="N/m")


# -- two-wheeled robot ------------------------------------------------------------------------
def _two_wheel_by_hand(h, l):
    """(N_2, N_3, N_4) (N): moments about A, -N_4 l = m1 g h - m4 g l; vertical forces,
    N_2 + N_3 + N_4 = (m1 + 2 m2 + m4) g, split equally between wheels 2 and 3."""
    N_4 = (P4 - P1 * h / l) * G
    N_2 = 0.5 * ((P1 + 2 * P2 + P4) * G - N_4)
    return N_2, N_2, N_4


@pytest.mark.parametrize("l", [0.2, 0.35])
@pytest.mark.parametrize("h", [-0.2, -0.03, 0.0, 0.01])
def test_two_wheel_loads_follow_moment_balance(h, l):
    robot = nh.pioneer_2dx(h=h, l=l)
    assert_close(robot.normal_loads(), _two_wheel_by_hand(h, l), rtol=1e-12,
                 name=f"normal loads (2, 3, 4) for h = {h} m, l = {l} m", unit="N")  # fmt: skip


def test_two_wheel_preset_loads():
    # h = -0.03, l = 0.2: the caster carries 7.4 * 0.03 / 0.2 = 1.11 kg of the body,
    # N_4 = (0.4 + 1.11) * 9.81 = 14.8131 N; N_2 = N_3 = (0.6 + (7.4 - 1.11) / 2) * 9.81
    # = 3.745 * 9.81 = 36.73845 N.
    assert_close(nh.pioneer_2dx().normal_loads(), [36.73845, 36.73845, 14.8131], rtol=1e-12,
                 name="preset normal loads (2, 3, 4)", unit="N")  # fmt: skip


@pytest.mark.parametrize(
    "overrides",
    [
        dict(h=0.0109),  # N_4 < 0: h > 0.4 * 0.2 / 7.4 = 0.0108108
        dict(h=0.1),
        dict(h=-0.2325),  # N_2 < 0: h < -0.2 (1 + 1.2 / 7.4) = -0.232432
        dict(h=0.02, l=0.35, m4=0.4),  # 0.4 * 0.35 / 7.4 = 0.0189189
    ],
)
def test_two_wheel_refuses_centre_of_gravity_outside_support(overrides):
    with pytest.raises(
        ValueError,
        match=r"TwoWheelRobot\.h must lie in \(-l \(1 \+ 2 m2 / m1\), m4 l / m1\) = \(",
    ):
        nh.pioneer_2dx(**overrides)
