"""The small dense solve in plain XLA operations (`nonholo._model.linalg`): values against numpy's
LAPACK solve, derivatives against the closed form, singular systems non-finite, and no
LAPACK custom call left in a robot's compiled inverse dynamics (batched LAPACK calls
deadlocked XLA:CPU's thread pool inside vmapped runs)."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import nonholo as nh
from nonholo._model import linalg as _linalg


def _systems(n, count=300, seed=0):
    rng = np.random.default_rng(seed + n)
    a = rng.normal(size=(count, n, n)) + 2.0 * np.eye(n)  # condition numbers ~1-1e3
    return a, rng.normal(size=(count, n))


@pytest.mark.parametrize("n", [1, 2, 3, 6, 7, 13])
def test_solve_matches_lapack(n):
    a, b = _systems(n)
    x = np.asarray(jax.jit(jax.vmap(_linalg.solve))(a, b))
    ref = np.linalg.solve(a, b[..., None])[..., 0]
    cond = np.linalg.cond(a)
    # Backward stable: error within a small multiple of cond * eps (measured: <= 0.1).
    err = np.max(np.abs(x - ref), axis=1) / np.max(np.abs(ref), axis=1)
    assert np.all(err <= 5.0 * cond * np.finfo(float).eps), np.max(err / cond)
    inv = np.asarray(jax.vmap(_linalg.inv)(a))
    np.testing.assert_allclose(inv, np.linalg.inv(a), rtol=0, atol=1e-9 * np.max(np.abs(inv)))


def test_solve_derivatives_are_the_closed_form():
    a, b = _systems(7, count=1, seed=3)
    a, b = a[0], b[0]
    x = np.linalg.solve(a, b)
    f = lambda a, b: jnp.sum(jnp.sin(_linalg.solve(a, b)))
    ga, gb = jax.grad(f, (0, 1))(a, b)
    gb_ref = np.linalg.solve(a.T, np.cos(x))  # d/db = A^-T cos(x); d/dA = -(d/db) x^T
    np.testing.assert_allclose(gb, gb_ref, rtol=1e-12, atol=1e-13)
    np.testing.assert_allclose(ga, -np.outer(gb_ref, x), rtol=1e-12, atol=1e-13)
    da = np.random.default_rng(1).normal(size=a.shape)
    _, tangent = jax.jvp(lambda a: _linalg.solve(a, b), (a,), (da,))
    np.testing.assert_allclose(tangent, -np.linalg.solve(a, da @ x), rtol=1e-12, atol=1e-13)


def test_singular_is_non_finite_and_pivoting_handles_zero_diagonals():
    sing = np.array([[1.0, 2.0, 3.0], [2.0, 4.0, 6.0], [0.0, 1.0, 1.0]])
    assert not np.all(np.isfinite(_linalg.solve(sing, np.ones(3))))
    perm = np.array([[0.0, 0.0, 2.0], [0.0, 3.0, 0.0], [4.0, 0.0, 0.0]])
    np.testing.assert_allclose(_linalg.solve(perm, np.array([2.0, 3.0, 4.0])), [1.0, 1.0, 1.0])
    with pytest.raises(ValueError, match="square"):
        _linalg.solve(np.ones((2, 3)), np.ones(2))


@pytest.mark.parametrize(
    "make", [nh.robocar_c80, pytest.param(nh.pioneer_2dx, marks=pytest.mark.heavy)]
)
def test_no_lapack_call_in_a_robots_batched_run(make):
    """A whole run (geometry, loads, peaks, the speed family's reaction inverses), vmapped
    over two dynamic variants, compiles without a LAPACK custom call."""
    from nonholo._evaluation.runs import run_on_geometry, run_scaled, speed_family
    from nonholo._model.geometry import solve_path_geometry

    robot, scenario = make(), nh.paper_scenario()
    t = jnp.linspace(0.0, 40.0, 41)
    settings = nh.SolverSettings(rtol=1e-8, atol=1e-8)

    def both(m1):
        r = eqx.tree_at(lambda x: x.m1, robot, m1)
        geometry = solve_path_geometry(r, scenario.path, scenario.profile.distance(t[-1]),
                                       settings)  # fmt: skip
        family = speed_family(r, scenario, geometry, t)
        return (run_on_geometry(r, scenario, geometry, t).summary,
                run_scaled(r, scenario, geometry, family, 1.1).summary)  # fmt: skip

    text = jax.jit(jax.vmap(both)).lower(jnp.array([robot.m1, 2.0 * robot.m1])).as_text()
    assert "lapack" not in text.lower() and "getrf" not in text.lower()


@pytest.mark.parametrize("kind", ["three_wheel", "two_wheel"])
def test_reduced_reaction_solve_equals_the_whole_system(kind):
    """Each robot's actuators drive coordinates of their own (`actuated_coordinates`, checked
    against `actuation`), so the inverse dynamics eliminates only the multipliers' square
    system (`nonholo._model.dynamics.solve_reactions`): the same solution as numpy's LAPACK solve of
    the whole system [B A^T] x = b, and the assembled inverse the whole system's inverse, on
    random configurations (measured: 9e-16 relative; condition numbers up to 90)."""
    from nonholo._model.dynamics import reaction_inverse_matrix, reaction_matrix, solve_reactions

    robot = nh.robocar_c80() if kind == "three_wheel" else nh.pioneer_2dx()
    actuated = robot.actuated_coordinates  # derived from `actuation` itself
    B = np.asarray(robot.actuation())
    assert np.array_equal(B, np.eye(B.shape[0])[:, list(actuated)])
    rng = np.random.default_rng(3)
    nq = B.shape[0]
    q = rng.uniform(-1.2, 1.2, size=(200, nq))  # angles within +-70 deg: A_R^T regular
    rhs = rng.normal(size=(200, nq)) * 100.0
    C = np.asarray(jax.vmap(lambda q: reaction_matrix(robot.load_constraints, B, q))(q))
    ref = np.linalg.solve(C, rhs[..., None])[..., 0]
    solve = jax.jit(jax.vmap(lambda q, b: solve_reactions(robot.load_constraints, B, q, b,
                                                          actuated)))  # fmt: skip
    x = np.asarray(solve(q, rhs))
    scale = np.max(np.abs(ref), axis=1, keepdims=True)
    assert np.max(np.abs(x - ref) / scale) <= 1e-13
    inv = np.asarray(
        jax.jit(
            jax.vmap(lambda q: reaction_inverse_matrix(robot.load_constraints, B, q, actuated))
        )(q)
    )
    ref_inv = np.linalg.inv(C)
    assert np.max(np.abs(inv - ref_inv)) <= 1e-13 * np.max(np.abs(ref_inv))
    with pytest.raises(ValueError, match="actuated coordinates"):
        solve_reactions(robot.load_constraints, B, q[0], rhs[0], actuated[:-1])
