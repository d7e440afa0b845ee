"""Test configuration: float64 and strict dtype promotion, shared compiled fixtures, and one
tolerance helper whose failure messages name the physical quantity and its unit."""

import os
import tempfile

os.environ.setdefault("JAX_ENABLE_X64", "1")
# One persistent compilation cache for the whole test session, shared with the subprocesses
# the CLI tests start: the same program compiled from different jit wrappers, test modules
# or processes is compiled once. Equinox's runtime checks are host callbacks, which the cache
# refuses; with EQX_ON_ERROR=nan they are compiled out (the package never relies on them to
# raise: solver failures are data).
os.environ.setdefault("EQX_ON_ERROR", "nan")
os.environ.setdefault(
    "JAX_COMPILATION_CACHE_DIR", tempfile.mkdtemp(prefix="nonholo-test-jax-cache-")
)
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "1")
# The suite's cost is compilation: most programs run once, on a few points. XLA's CPU backend
# at optimisation level 0 compiles them in about 60 % of the time (a run of the C80 on the
# paper path: 14 s against 23 s) and runs them about 4x slower (64 runs vmapped: 0.13 s
# against 0.03 s). No level uses fast-math; the roundings differ (fused multiply-adds), which
# the adaptive solvers' step choices carry to about 1e-10 relative (the RMS moments of the
# Pioneer on the clothoid S-curve: 1.3e-10). A user's XLA_FLAGS that choose a level are kept.
# `import nonholo` below adds XLA's CPU loop emitters (src/nonholo/__init__.py), which halve
# the compile time again.
if "xla_backend_optimization_level" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (
        os.environ.get("XLA_FLAGS", "") + " --xla_backend_optimization_level=0"
    ).strip()

import equinox as eqx  # noqa: E402
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_dtype_promotion", "strict")

import nonholo as nh  # noqa: E402


def assert_close(actual, expected, *, rtol=0.0, atol=0.0, name="value", unit=""):
    """``|actual - expected| <= atol + rtol |expected|`` elementwise, else a message naming the
    quantity, its unit, the worst sample and the worst error."""
    actual = np.asarray(actual, dtype=float)
    expected = np.broadcast_to(np.asarray(expected, dtype=float), actual.shape)
    err = np.abs(actual - expected)
    bound = atol + rtol * np.abs(expected)
    bad = ~(err <= bound)
    if np.any(bad):
        i = np.unravel_index(np.argmax(np.where(bad, err - bound, -np.inf)), err.shape)
        raise AssertionError(
            f"{name} [{unit}]: {int(bad.sum())} of {err.size} samples out of tolerance "
            f"(rtol={rtol:g}, atol={atol:g}); worst at index {tuple(int(j) for j in i)}: "
            f"got {actual[i]!r}, expected {expected[i]!r}, error {err[i]:.3e}"
        )


def one_sided_derivatives(f, x, s, left, boundary, step):
    r"""Autodiff and one-sided finite differences of ``f(x, s, left)`` (a vector) with respect
    to the parameter vector ``x`` and the sample ``s``, where ``s`` lies exactly on the moving
    boundary ``boundary(x)`` (a knot time, a knot distance, a join).

    The finite differences stay on the side ``left`` selects: in ``s`` forward for the right
    side and backward for the left; in each parameter ``x_i`` in the direction that keeps the
    sample inside the chosen piece (the boundary moving away from it, forward when it does
    not move). Stencil $f'(x) \approx (-3 f(x) + 4 f(x + \delta) - f(x + 2\delta)) /
    (2\delta)$, $\delta$ signed, error $O(\delta^2)$. The boundary's derivative (autodiff of
    the code under test) only picks the direction: a wrong direction makes the check fail.
    Returns the Jacobians ``(m, p + 1)`` (last column: ``s``) and the boundary's value."""
    jx, js = jax.jacfwd(f, argnums=(0, 1))(x, s, left)
    b, db = jax.value_and_grad(boundary)(x)
    away = jnp.where(left, jnp.sign(db), -jnp.sign(db))
    steps = jnp.where(db == 0, 1.0, away) * step * jnp.maximum(jnp.abs(x), 1.0)
    k = jnp.arange(3.0)
    X = x + k[:, None, None] * jnp.diag(steps)[None]
    F = jax.vmap(jax.vmap(lambda xx: f(xx, s, left)))(X)
    fd_x = ((-3.0 * F[0] + 4.0 * F[1] - F[2]) / (2.0 * steps[:, None])).T
    ds = jnp.where(left, -step, step)
    Fs = jax.vmap(lambda kk: f(x, s + kk * ds, left))(k)
    fd_s = (-3.0 * Fs[0] + 4.0 * Fs[1] - Fs[2]) / (2.0 * ds)
    return jnp.concatenate([jx, js[:, None]], 1), jnp.concatenate([fd_x, fd_s[:, None]], 1), b


TS = np.linspace(0.0, 40.0, 4001)  # the paper's 40 s run, dt = 10 ms


@pytest.fixture(autouse=True)
def _keep_the_sessions_cache():
    """A command run in-process (`nonholo.cli`) points JAX's persistent cache at its own
    folder for the rest of the process: put the session's back after each test."""
    before = (jax.config.jax_compilation_cache_dir,
              jax.config.jax_persistent_cache_min_compile_time_secs)  # fmt: skip
    yield
    if (jax.config.jax_compilation_cache_dir,
            jax.config.jax_persistent_cache_min_compile_time_secs) != before:  # fmt: skip
        jax.config.update("jax_compilation_cache_dir", before[0])
        jax.config.update("jax_persistent_cache_min_compile_time_secs", before[1])


@pytest.fixture(scope="session")
def ts():
    return jnp.asarray(TS)


@pytest.fixture(scope="session")
def simulate_jit():
    return eqx.filter_jit(nh.simulate)


@pytest.fixture(scope="session")
def paper_three(simulate_jit, ts):
    return simulate_jit(nh.robocar_c80(), nh.paper_scenario(), ts, nh.PRECISE)


@pytest.fixture(scope="session")
def paper_two(simulate_jit, ts):
    return simulate_jit(nh.pioneer_2dx(), nh.paper_scenario(), ts, nh.PRECISE)


@pytest.fixture(scope="session", params=["three_wheel", "two_wheel"])
def paper_run(request, paper_three, paper_two):
    robot = nh.robot_preset(request.param)
    return robot, (paper_three if request.param == "three_wheel" else paper_two)
