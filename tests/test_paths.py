import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import quad

import nonholo as nh
from conftest import assert_close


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
        atol=1e-10,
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
    for b in np.asarray(path.boundaries)[1:-1]:
        eps = 1e-9
        assert_close(
            path.heading(b + eps),
            path.heading(b - eps),
            atol=1e-8,
            name=f"heading jump at join s={b}",
            unit="rad",
        )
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
    ],
)
def test_bad_path_input_raises(make, match):
    with pytest.raises(ValueError, match=match):
        make()
