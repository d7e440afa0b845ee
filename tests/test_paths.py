import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.flatten_util import ravel_pytree
from scipy.integrate import quad

import nonholo as nh
from conftest import assert_close, one_sided_derivatives

# One-sided finite differences: relative step (of each parameter's magnitude, at least 1).
# Measured (x86-64 CPU, jax 0.10.2), the second-order stencil's error is truncation-limited:
# worst 9.6e-10 relative on the paper path and 4.7e-10 on the clothoid path at 1e-5, 6.6e-9 at
# 3e-5 (the error goes as the step squared).
FD_STEP = 1e-5
# Tolerance of autodiff against one-sided finite differences: 20-50x the worst error measured.
FD_RTOL = 2e-8

CLOTHOID_PATH = nh.Path(
    [nh.Clothoid(1.5, 0.3, 0.8), nh.Arc(1.25, 1.2, "left"), nh.Clothoid(2.0, 0.8, -0.5),
     nh.Arc(2.0, 2.0, "right"), nh.Line(3.0)],
    x0=0.3, y0=-0.2, heading0=0.4,
)  # fmt: skip


def _numeric_position(path, s):
    """Reference: integrate e(heading(s)) numerically with scipy quad, segment by segment."""
    bounds = np.asarray(path.boundaries)
    pts = [b for b in bounds if 0 < b < s]
    x = quad(
        lambda u: float(jnp.cos(path.heading(u))),
        0.0,
        s,
        points=pts,
        limit=200,
        epsabs=1e-13,
        epsrel=1e-13,
    )[0]
    y = quad(
        lambda u: float(jnp.sin(path.heading(u))),
        0.0,
        s,
        points=pts,
        limit=200,
        epsabs=1e-13,
        epsrel=1e-13,
    )[0]
    return np.array([float(path.x0) + x, float(path.y0) + y])


def test_paper_path_geometry():
    path = nh.paper_path()
    assert_close(
        path.length,
        1.75 + np.pi + 6.439 + 1.5 * np.pi + 8.0,
        rtol=1e-14,
        name="paper path length",
        unit="m",
    )
    # After the left quarter turn the heading is pi/2, after the right one it is back to 0.
    assert_close(
        path.heading(1.75 + np.pi + 1.0), np.pi / 2, atol=1e-14, name="heading on S2", unit="rad"
    )
    assert_close(path.heading(path.length - 1.0), 0.0, atol=1e-14, name="heading on S3", unit="rad")
    assert_close(path.curvature(3.0), 0.5, rtol=1e-14, name="curvature on A1", unit="1/m")
    assert_close(path.curvature(14.0), -1 / 3, rtol=1e-14, name="curvature on A2", unit="1/m")
    # End of A1: centre of A1 at (1.75, 2); E at (1.75 + 2, 2).
    assert_close(path.position(1.75 + np.pi), [3.75, 2.0], atol=1e-13, name="end of A1", unit="m")


@pytest.mark.parametrize("s", [0.3, 2.5, 5.0, 11.7, 17.0, 23.9])
def test_position_matches_quadrature_of_heading(s):
    path = nh.Path(
        [nh.Line(1.0), nh.Clothoid(1.5, 0.0, 0.8), nh.Arc(1.25, 1.2, "left"),
         nh.Clothoid(2.0, 0.8, -0.5), nh.Arc(2.0, 2.0, "right"), nh.Line(10.0)],
        x0=0.3, y0=-0.2, heading0=0.4,
    )  # fmt: skip
    assert_close(
        path.position(s),
        _numeric_position(path, s),
        atol=1e-13,  # measured 1.8e-15 m
        name=f"path position at s={s}",
        unit="m",
    )


def test_heading_is_continuous_and_curvature_is_its_derivative():
    path = nh.Path(
        [
            nh.Line(1.0),
            nh.Clothoid(1.0, 0.0, 0.5),
            nh.Arc(2.0, 1.0, "left"),
            nh.Clothoid(1.0, 0.5, 0.0),
        ]
    )
    for b in np.asarray(path.boundaries):
        # The formulas of the two pieces meeting at a join agree there, to rounding: a
        # segment's start pose is the previous one's end (measured: equal, error 0).
        assert_close(
            path.heading(b, left=True), path.heading(b), atol=1e-15,
            name=f"heading jump at join s={b}", unit="rad",
        )  # fmt: skip
        assert_close(
            path.position(b, left=True), path.position(b), atol=1e-15,
            name=f"position jump at join s={b}", unit="m",
        )  # fmt: skip
    s = jnp.linspace(0.05, float(path.length) - 0.05, 37)
    dtheta = jax.vmap(jax.grad(path.heading))(s)
    assert_close(dtheta, jax.vmap(path.curvature)(s), atol=1e-12, name="dheading/ds", unit="1/m")


def test_extensions_are_straight():
    path = nh.paper_path()
    end = path.position(path.length)
    assert_close(
        path.position(path.length + 2.0),
        end + jnp.array([2.0, 0.0]),
        atol=1e-12,
        name="extension beyond the end",
        unit="m",
    )
    assert_close(
        path.position(-1.0), [-1.0, 0.0], atol=1e-14, name="extension before start", unit="m"
    )
    assert float(path.curvature(-0.5)) == 0.0


def test_path_is_differentiable_in_radius():
    g = jax.grad(lambda R: nh.paper_path(R1=R).position(1.75 + np.pi * R / 2)[0])(2.0)
    # End of A1 is at x = 1.75 + R: derivative 1.
    assert_close(g, 1.0, rtol=1e-12, name="d x_end(A1) / d R1", unit="-")


def test_heading_derivative_at_the_first_join_takes_a_side():
    """grad(heading) at s = 1.75 m of the paper path takes a side: not 0.25 1/m, the average of
    the line's 0 and the arc's 0.5."""
    path = nh.paper_path()
    assert float(jax.grad(path.heading)(1.75)) == 0.5  # the arc that starts there
    assert float(jax.grad(path.heading)(1.75, True)) == 0.0  # the line that ends there
    assert float(path.curvature(1.75)) == 0.5 and float(path.curvature(1.75, True)) == 0.0
    # d heading / d R1 at the end of A1 (s = 1.75 + pi): on A1 theta = (s - 1.75) / R1, so
    # -pi / 4 rad/m; on S2 theta = pi / 2, so 0
    s_end = 1.75 + np.pi
    dR = jax.grad(lambda R, left: nh.paper_path(R1=R).heading(s_end, left))
    assert_close(dR(2.0, True), -np.pi / 4, rtol=1e-15, name="d heading / d R1, left", unit="1/m")
    assert float(dR(2.0, False)) == 0.0


@pytest.mark.parametrize("name", ["paper", "clothoids"])
def test_one_sided_derivatives_at_every_join(name):
    """At every join (and both ends), both sides: d(heading, curvature, position)/d(s and
    every parameter: lengths, radii, angles, clothoid curvatures, start pose) by autodiff
    equal the one-sided finite differences of the side the sample belongs to."""
    path = nh.paper_path() if name == "paper" else CLOTHOID_PATH
    x, unravel = ravel_pytree(path)

    def f(x, s, left):
        p = unravel(x)
        return jnp.concatenate(
            [p.heading(s, left)[None], p.curvature(s, left)[None], p.position(s, left)]
        )

    @eqx.filter_jit
    def check(x, s, left, k):
        return one_sided_derivatives(f, x, s, left, lambda x: unravel(x).boundaries[k], FD_STEP)

    n = len(path.segments)
    for k, s in enumerate(np.asarray(path.boundaries)):
        for left in (False, True):
            auto, fd, b = check(x, jnp.asarray(s), jnp.asarray(left), jnp.asarray(k))
            assert float(b) == s, "the sample must sit exactly on the join"
            # the piece numbering of the geometry solve: sum(s >= joins)
            assert int(path.piece_index(s, left)) == (max(k - 1, 0) if left else min(k, n))
            scale = np.maximum(np.abs(np.asarray(fd)), 1.0)
            side = "left" if left else "right"
            assert_close(
                np.asarray(auto) / scale, np.asarray(fd) / scale, atol=FD_RTOL,
                name=f"{name}: d(heading, kappa, x, y) at join {k} (s = {s:.4f} m), {side}",
                unit="-",
            )  # fmt: skip


def test_locate_and_piece_index():
    path = nh.paper_path()
    b = np.asarray(path.boundaries)
    n = len(path.segments)
    idx, u = path.locate(b[2])
    assert (int(idx), float(u)) == (2, 0.0)
    idx, u = path.locate(b[2], left=True)
    assert (int(idx), float(u)) == (1, b[2] - b[1])
    idx, u = path.locate(-0.5)
    assert (int(idx), float(u)) == (0, -0.5)
    idx, u = path.locate(b[-1] + 2.0)
    assert int(idx) == n
    assert_close(u, 2.0, rtol=1e-14, name="u past the end", unit="m")
    # left may be traced: chosen per sample under vmap
    sides = jnp.array([False, True, False, True])
    pieces = jax.vmap(path.piece_index)(jnp.asarray(b[[1, 1, 3, 3]]), sides)
    assert pieces.tolist() == [1, 0, 3, 2]
    kappa = jax.vmap(path.curvature)(jnp.asarray(b[[1, 1]]), sides[:2])
    assert kappa.tolist() == [0.5, 0.0]


@pytest.mark.parametrize(
    "make, match",
    [
        (lambda: nh.Arc(-1.0, 1.0, "left"), r"Arc\.radius"),
        (lambda: nh.Arc(1.0, 1.0, "up"), r"Arc\.turn"),
        (lambda: nh.Arc(1.0, float("nan"), "left"), r"Arc\.angle must be finite"),
        (lambda: nh.Line(0.0), r"Line\.length"),
        (lambda: nh.Clothoid(1.0, 0.0, float("inf")), r"Clothoid\.kappa1"),
        (lambda: nh.Path([]), r"Path\.segments must hold at least one segment"),
        (lambda: nh.Path([nh.Line(1.0), 3.0]), r"Path\.segments\[1\]"),
        (lambda: nh.paper_path().heading(jnp.ones(2)), r"Path\.heading: s must be a scalar"),
    ],
)
def test_bad_path_input_raises(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def test_bloss_transition_has_continuous_curvature_rate():
    """Bloss: kappa = kappa0 + (kappa1 - kappa0)(3x^2 - 2x^3); its rate is zero at both ends,
    and it turns through (kappa0 + kappa1) L / 2 like a clothoid."""
    seg = nh.Bloss(2.0, 0.1, 0.6)
    assert_close(seg.heading_change(2.0), 0.5 * (0.1 + 0.6) * 2.0, rtol=1e-15,
                 name="Bloss heading change", unit="rad")  # fmt: skip
    rate = jax.vmap(jax.grad(seg.curvature))(jnp.array([0.0, 2.0]))
    assert_close(rate, 0.0, atol=1e-15, name="Bloss d kappa / ds at its ends", unit="1/m^2")
    path = nh.paper_path(transition=0.5, transition_kind="bloss")
    joins = jnp.asarray(path.boundaries)[1:-1]
    for left in (False, True):
        r = jax.vmap(jax.grad(lambda s, left=left: path.curvature(s, left=left)))(joins)
        assert_close(r, 0.0, atol=1e-14, name=f"d kappa / ds at the joins (left={left})",
                     unit="1/m^2")  # fmt: skip
    assert_close(path.heading(path.length), 0.0, atol=1e-13, name="final heading", unit="rad")
    s = jnp.array([1.9, 2.3, 5.0, 14.0])  # inside and past the first transitions
    ref = [_numeric_position(path, float(x))[0] for x in s]
    assert_close(jax.vmap(path.position)(s)[:, 0], ref, atol=1e-10, name="Bloss path position",
                 unit="m")  # fmt: skip
