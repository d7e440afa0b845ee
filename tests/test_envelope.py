"""Slip-safe speed envelopes (`nonholo.envelope`): the implicit derivatives against central
finite differences, every status and the tip-over cause through the command line, and the
command line's config checks (the search against the closed form and a bisection over a
grid: tests/test_envelope_grid.py)."""

import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import nonholo as nh
from nonholo._analyses.envelope import (
    speed_envelope,
)
from nonholo._model.geometry import SolverSettings
from nonholo._model.params import apply

ROOT = Path(__file__).resolve().parents[1]
SETTINGS = SolverSettings(1e-10, 1e-10)
N = 201  # 0.2 s steps over the paper's 40 s at scale 1


def _robot(kind):
    return nh.robocar_c80() if kind == "three_wheel" else nh.pioneer_2dx()


def _case(kind, values):
    robot, sc = apply(_robot(kind), nh.paper_scenario(), values)
    return robot, sc, jnp.linspace(0.0, sc.profile.duration, N)


def _envelope(kind, values, lower=0.05, upper=5.0, rtol=1e-12):
    robot, sc, t = _case(kind, values)
    return speed_envelope(robot, sc, SETTINGS, t, lower, upper, rtol)


#: The differentiated parameters and the relative steps of their central differences.
DERIVATIVES = {"robot.mu": 1e-3, "robot.m1": 1e-3, "path.segments.1.radius": 1e-2,
               "robot.h_z": 1e-2}  # fmt: skip


@pytest.mark.heavy  # ~3-6 min on 2 cores
def test_derivatives_match_central_differences():
    """d v*/d(mu, m1, R1, h_z) by implicit differentiation (one reverse pass) against central
    differences with Richardson extrapolation (steps h and h/2: the O(h^2) truncation of a
    1e-2 step was 7e-4 of d v*/d R1), all perturbed envelopes in one compiled program.
    R1 = 1.2 m, mu = 0.3: the binding peak sits in the first arc, so R1 matters; h_z = 0.5 m:
    load transfer on, the slip limit still binding."""
    names = list(DERIVATIVES)
    base = {"path.segments.1.radius": 1.2, "robot.mu": 0.3, "robot.h_z": 0.5}
    robot, _, _ = _case("three_wheel", base)
    x0 = np.array([{**base, "robot.m1": float(robot.m1)}[n] for n in names])
    f = lambda x: _envelope("three_wheel", {**base, **dict(zip(names, x, strict=True))}).v_star
    grad = np.asarray(jax.jit(jax.grad(f))(jnp.asarray(x0)))
    steps = np.array([DERIVATIVES[n] for n in names]) * np.abs(x0)
    rows = [
        x0 + sign * frac * steps[j] * np.eye(len(names))[j]
        for j in range(len(names))
        for frac in (1.0, 0.5)
        for sign in (1.0, -1.0)
    ]
    vals = np.asarray(jax.jit(lambda X: jax.lax.map(f, X))(jnp.asarray(np.stack(rows))))
    vals = vals.reshape(len(names), 2, 2)
    fd_h = (vals[:, 0, 0] - vals[:, 0, 1]) / (2 * steps)
    fd_h2 = (vals[:, 1, 0] - vals[:, 1, 1]) / steps
    fd = (4 * fd_h2 - fd_h) / 3
    rel = np.abs(grad - fd) / np.abs(fd)
    for j, n in enumerate(names):
        print(
            f"d v*/d {n}: implicit {grad[j]!r}, central {fd_h[j]!r} (h), {fd_h2[j]!r} (h/2), "
            f"extrapolated {fd[j]!r}, rel {rel[j]:.1e}"
        )
    assert rel.max() < 1e-4


def _cli(*args, cwd):
    return subprocess.run([sys.executable, "-m", "nonholo.cli", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=1200)  # fmt: skip


@pytest.mark.parametrize("table,key", [
    ("", "envelope"),
    ('[envelope]\nspeed = "profile.cruise_speed"\n', "envelope.speed"),
    ("[envelope]\nfastest = 1\n", "envelope.fastest"),
    ("[envelope]\nlower = 2.0\nupper = 1.0\n", "envelope.lower"),
    ('[envelope]\nderivatives = ["robot.nope"]\n', "envelope.derivatives"),
])  # fmt: skip
def test_bad_envelope_tables_exit_2_naming_the_key(tmp_path, table, key):
    text = (ROOT / "sweeps" / "envelope.toml").read_text()
    text = text[: text.index("[envelope]")] + table
    (tmp_path / "c.toml").write_text(text)
    r = _cli("envelope", str(tmp_path / "c.toml"), "--out", str(tmp_path / "o"), cwd=tmp_path)
    assert r.returncode == 2, r.stderr
    assert key in r.stderr and "Traceback" not in r.stderr


_STATUS_CONFIG = """
[robot]
kind = "three_wheel"
preset = "robocar_c80"
[scenario]
preset = "paper"
[sampling]
dt = 0.4
[solver]
rtol = 1e-8
atol = 1e-8
{axes}
[envelope]
lower = 0.5
upper = 5.0
rtol = 1e-8
max_iterations = {iterations}
{derivatives}
"""


def _status_run(tmp_path, name, axes, iterations, derivatives):
    import xarray as xr

    (tmp_path / f"{name}.toml").write_text(_STATUS_CONFIG.format(
        axes=axes, iterations=iterations, derivatives=derivatives))  # fmt: skip
    r = _cli("envelope", str(tmp_path / f"{name}.toml"), "--out", str(tmp_path / name),
             "--no-figures", cwd=tmp_path)  # fmt: skip
    assert r.returncode == 0, r.stderr
    ds = xr.open_zarr(tmp_path / name / "envelope.zarr")
    meanings = ds.status.attrs["flag_meanings"].split()
    return ds, [meanings[int(k)] for k in np.ravel(ds.status.values)]


# With a derivative column the command compiles the reverse pass too (about twice the time):
# heavy; the statuses alone are slow.
@pytest.mark.parametrize(
    "with_derivative",
    [pytest.param(False, marks=pytest.mark.slow), pytest.param(True, marks=pytest.mark.heavy)],
)
def test_every_status_through_the_cli(tmp_path, with_derivative):
    """Each status of `ENVELOPE_STATUS` from `nonholo envelope`: a first arc too tight for the
    C80 (infeasible), a floor too slippery for any speed (slips_at_lower: wheel 4's rolling
    resistance alone exceeds mu N), the paper's floor (found), a grippy one that never slips
    up to 5x (no_slip_up_to_upper), a tall C80 whose unloading wheel slips before it lifts
    (found, cause slip). Not converged: test_search_from_the_closed_form_on_known_margins."""
    axes = (
        '[sweep]\nmode = "zip"\n'
        '[[axes]]\nparam = "path.segments.1.radius"\nlabel = "R1"\n'
        "values = [0.3, 2.0, 2.0, 2.0, 2.0]\n"
        '[[axes]]\nparam = "path.segments.1.angle"\nlabel = "angle"\n'
        f"values = [{np.pi!r}, {np.pi / 2!r}, {np.pi / 2!r}, {np.pi / 2!r}, {np.pi / 2!r}]\n"
        '[[axes]]\nparam = "robot.mu"\nlabel = "mu"\nvalues = [0.2, 0.01, 0.2, 5.0, 0.6]\n'
        '[[axes]]\nparam = "robot.h_z"\nlabel = "h_z"\nvalues = [0, 0, 0, 0, 1.5]\n'
    )
    derivatives = 'derivatives = ["robot.mu"]' if with_derivative else ""
    ds, statuses = _status_run(tmp_path, "a", axes, 60, derivatives)
    # a half circle of 0.3 m is too tight for the C80 (tests/test_status.py)
    assert statuses == ["infeasible", "slips_at_lower", "found", "no_slip_up_to_upper", "found"]
    v = ds.v_star.values
    assert np.isnan(v[0]) and np.isnan(v[1]) and v[3] == 5.0
    assert v[2] == pytest.approx(1.3488, rel=1e-3)  # the paper floor (docs: 1.34878)
    # a tall C80 (centre of gravity 1.5 m up) on a grippy floor: its unloading inner wheel
    # keeps half the axle's lateral force (the default split), so it slips before it lifts
    # (at speed scale 1.8 it already slips: tests/test_load_transfer.py)
    causes = ds.binding_cause.attrs["flag_meanings"].split()
    assert causes[int(ds.binding_cause.values[4])] == "slip" and causes[
        int(ds.binding_cause.values[2])] == "slip"  # fmt: skip
    assert 1.0 < v[4] < 1.8 and 0.0 < float(ds.tip_margin.values[4]) < 1.0
    if with_derivative:
        # none without an envelope, nor at v* = upper (the caller's bound, not a root)
        d = ds.d_v_star_d_robot_mu.values
        assert np.isnan(d[0]) and np.isnan(d[1]) and d[2] > 0 and np.isnan(d[3])
    else:
        assert "d_v_star_d_robot_mu" not in ds


# -- the search from the closed form, on margins known in closed form ---------------------------
def _margins(c, root, nan_above):
    """1 - (c / root)^2: zero at ``root``; NaN above ``nan_above`` (a run that fails there)."""
    m = 1.0 - (c / root) ** 2
    return jnp.where(c > nan_above, jnp.nan, m)


def test_search_from_the_closed_form_on_known_margins():
    """`_search` from a closed-form start against the scan (`start=None`) on margins with a
    known root, all cases in one vmapped call (as `nonholo envelope` batches its points):
    a start on the root, one above it (the ladder walks down), no slip up to upper with and
    without a root below it, a start that does not apply (the scan's speeds, walked up),
    slipping at lower, a failure before any unsafe speed, and one Newton step allowed."""
    from nonholo._analyses.envelope import (
        FOUND,
        NO_SLIP,
        NOT_AFFINE,
        NOT_CONVERGED,
        SLIPS_AT_LOWER,
        _search,
    )

    lower, upper, rtol = 0.05, 5.0, 1e-10
    F = jnp.inf
    #            root   nan above  start v   start status    max iterations
    cases = [(1.3, F, 1.3, FOUND, 60), (1.3, F, 1.3 * (1 + 3e-4), FOUND, 60),
             (9.0, F, 5.0, NO_SLIP, 60), (4.0, F, 5.0, NO_SLIP, 60),
             (2.2, F, jnp.nan, NOT_AFFINE, 60), (0.01, F, jnp.nan, SLIPS_AT_LOWER, 60),
             (2.2, 1.0, jnp.nan, NOT_AFFINE, 60), (2.2, F, jnp.nan, NOT_AFFINE, 1),
             (1.3, F, 1.3 * (1 + 0.2), FOUND, 1)]  # fmt: skip
    root, nan_above, v, st, its = (jnp.asarray(x) for x in zip(*cases, strict=True))

    def one(root, nan_above, v, st, its, with_start):
        margin = lambda c: _margins(c, root, nan_above)
        start = (v, st) if with_start else None
        return _search(margin, lower, upper, rtol, its, start)

    c_new, s_new, it_new = jax.jit(jax.vmap(lambda *a: one(*a, True)))(root, nan_above, v, st, its)
    c_old, s_old, _ = jax.jit(jax.vmap(lambda *a: one(*a, False)))(root, nan_above, v, st, its)
    c_new, s_new, it_new, c_old, s_old = map(np.asarray, (c_new, s_new, it_new, c_old, s_old))
    expected = [FOUND, FOUND, NO_SLIP, FOUND, FOUND, SLIPS_AT_LOWER, -1, NOT_CONVERGED,
                NOT_CONVERGED]  # fmt: skip
    np.testing.assert_array_equal(s_new, expected)
    np.testing.assert_array_equal(s_old[:8], expected[:8])  # the scan from lower
    found = s_new == FOUND
    r = np.asarray(root)
    # a found root within rtol of the true one, on its safe side; so is the scan's
    assert np.all((c_new[found] <= r[found]) & (c_new[found] >= r[found] * (1 - 2 * rtol)))
    assert np.all(np.abs(c_old[found] - c_new[found]) <= 2 * rtol * r[found])
    assert c_new[2] == upper
    assert c_new[6] > 1.0  # the failure is reported where it is (above 1.0)
    # not converged: the bracket's safe end, below the root
    assert np.all(c_new[7:] < r[7:]) and np.all(it_new[7:] == 1)
    # from the closed form's root no Newton step is needed; from above it, a few
    assert it_new[0] == 0 and it_new[1] <= 6, it_new  # measured 0 and 4
