r"""Planar guide paths for the sensor point E: lines, circular arcs and clothoids.

A path is parametrised by its arc length $s$ (m). Each segment contributes a heading change
and a curvature $\kappa(s) = d\theta_p/ds$ (1/m, positive for a left turn). Segments are
joined with continuous heading; the path starts at ``(x0, y0)`` with heading ``heading0``.
Beyond either end the path continues as a straight line (so that the point A, which trails
E, has a well-defined reference before the first segment): heading constant, curvature 0.

With joins $b_0 = 0 < b_1 < \dots < b_n = L$ (segment $i$ on $[b_i, b_{i+1}]$), a query at
$s$ uses one of $n + 2$ formulas: the extension before the start ($s < 0$), segment $i$ at
local arc length $u = s - b_i$, or the extension past the end ($s > L$):

$$\theta(s) = \theta_i + \Delta\theta_i(u), \qquad
p(s) = p_i + \int_0^u e(\theta(b_i + w))\,dw, \qquad e(\theta) = (\cos\theta, \sin\theta).$$

**Which side of a join.** An arc length exactly on a join belongs to the segment that *starts*
there (right-continuous, the default; the geometry solve picks its pieces the same way,
``piece = sum(sigma >= joins)``); with ``left=True`` it belongs to the segment that *ends* there
(at $s = 0$ that is the straight extension before the start, at $s = L$ the last segment).
The formula is chosen by comparisons of $s$ with the joins alone (no ``clip`` or ``where``
on $s$), so the value and every derivative, with respect to $s$ and to every parameter
(lengths, radii, angles, curvatures, start pose), are those of the chosen side: one-sided
derivatives. Heading and position are continuous across a join; the curvature jumps (except
where a clothoid meets its neighbour at equal curvature), and so does the derivative of the
heading with respect to parameters that move the join. ``left`` may be a traced boolean, so
it can be chosen per sample under ``jax.vmap``. Queries take one sample (a scalar ``s``).

Every number is an array leaf: a path can be swept with ``jax.vmap`` and differentiated with
``jax.grad``. Only the sequence of segment kinds and an arc's turn direction are structure.
"""

from __future__ import annotations

import abc
from typing import Literal

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._checks import as_float, check_positive, check_value, concrete
from .._types import Array, Bool, Float, Int, Scalar, ScalarLike, Vector2

BoolLike = bool | Bool[Array, ""]

# Gauss-Legendre rule on [0, 1], composite over panels, for the clothoid position integral.
_GL_NODES, _GL_WEIGHTS = np.polynomial.legendre.leggauss(12)
_GL_PANELS = 8


def _scalar(where: str, s) -> Array:
    s = as_float(s)
    if s.ndim != 0:
        raise ValueError(
            f"{where}: s must be a scalar arc length (one sample; batch with jax.vmap), got "
            f"shape {s.shape}"
        )
    return s


def _e(theta):
    return jnp.stack([jnp.cos(theta), jnp.sin(theta)], axis=-1)


def _chord(theta0, kappa, u):
    r"""$\int_0^u e(\theta_0 + \kappa w)\,dw = u\,\mathrm{sinc}(\kappa u/2)
    \,e(\theta_0 + \kappa u/2)$.

    Exact for lines ($\kappa = 0$) and arcs, and well conditioned for small $\kappa u$.
    """
    half = 0.5 * kappa * u
    return u * jnp.sinc(half / jnp.pi) * _e(theta0 + half)


#: Segment kinds of a `PathTable` row: constant curvature (a line or an arc, whose position
#: is in closed form), a clothoid, a Bloss transition (positions by quadrature).
CONSTANT, CLOTHOID, BLOSS = 0, 1, 2


def _clothoid_heading(kappa0, kappa1, length, u):
    """Heading change of a clothoid from ``kappa0`` to ``kappa1`` over ``length``, at ``u``."""
    return kappa0 * u + 0.5 * (kappa1 - kappa0) * u**2 / length


def _bloss_heading(kappa0, kappa1, length, u):
    """Heading change of a Bloss transition (`Bloss`) at ``u``."""
    x = u / length
    return kappa0 * u + (kappa1 - kappa0) * length * x**3 * (1.0 - 0.5 * x)


class AbstractSegment(eqx.Module):
    """A piece of guide path with local arc length ``u`` in ``[0, length]``."""

    length: eqx.AbstractVar[Array]  # arc length of the segment (m)

    @abc.abstractmethod
    def curvature(self, u) -> Scalar:
        """Curvature at local arc length ``u`` (1/m)."""

    @abc.abstractmethod
    def heading_change(self, u) -> Scalar:
        """Heading change from the segment start to ``u`` (rad)."""

    @abc.abstractmethod
    def displacement(self, theta0, u) -> Vector2:
        """Position at ``u`` relative to the segment start, given the start heading (m)."""

    @abc.abstractmethod
    def row(self) -> tuple:
        """The segment as a row of a `PathTable`: ``(kind, length, kappa0, kappa1)``."""


class Line(AbstractSegment):
    """A straight segment of the given ``length`` (m)."""

    length: Array

    def __init__(self, length: ScalarLike):
        self.length = as_float(length)

    def __check_init__(self):
        check_positive("Line", "length", self.length)

    def curvature(self, u):
        return jnp.zeros_like(u)

    def heading_change(self, u):
        return jnp.zeros_like(u)

    def displacement(self, theta0, u):
        return _chord(theta0, 0.0, u)

    def row(self):
        zero = jnp.zeros_like(self.length)
        return CONSTANT, self.length, zero, zero


class Arc(AbstractSegment):
    """A circular arc of ``radius`` (m) turning through ``angle`` (rad) to the left or right."""

    radius: Array
    angle: Array
    turn: Literal["left", "right"] = eqx.field(static=True)

    def __init__(self, radius: ScalarLike, angle: ScalarLike, turn: Literal["left", "right"]):
        if turn not in ("left", "right"):
            raise ValueError(f"Arc.turn must be 'left' or 'right', got {turn!r}")
        self.radius = as_float(radius)
        self.angle = as_float(angle)
        self.turn = turn

    def __check_init__(self):
        check_positive("Arc", "radius", self.radius)
        check_value("Arc", "angle", self.angle, low=0.0, high=2 * np.pi)

    @property
    def sign(self) -> float:
        return 1.0 if self.turn == "left" else -1.0

    @property
    def length(self):
        return self.radius * self.angle

    @property
    def kappa(self):
        return self.sign / self.radius

    def curvature(self, u):
        return jnp.full_like(u, self.kappa)

    def heading_change(self, u):
        return self.kappa * u

    def displacement(self, theta0, u):
        return _chord(theta0, self.kappa, u)

    def row(self):
        return CONSTANT, self.length, self.kappa, self.kappa


class AbstractTransition(AbstractSegment):
    """A transition whose curvature runs from ``kappa0`` to ``kappa1`` (1/m) over ``length``
    (m); a subclass says how (`curvature`, `heading_change`). Its position comes by
    quadrature of the heading."""

    length: Array
    kappa0: Array
    kappa1: Array

    def __init__(self, length: ScalarLike, kappa0: ScalarLike, kappa1: ScalarLike):
        self.length = as_float(length)
        self.kappa0 = as_float(kappa0)
        self.kappa1 = as_float(kappa1)

    def __check_init__(self):
        owner = type(self).__name__
        check_positive(owner, "length", self.length)
        check_value(owner, "kappa0", self.kappa0)
        check_value(owner, "kappa1", self.kappa1)

    def displacement(self, theta0, u):
        return _quadrature_displacement(self, theta0, u)


class Clothoid(AbstractTransition):
    """A clothoid (Euler spiral): curvature linear in arc length from ``kappa0`` to ``kappa1``.

    Used as a transition between lines and arcs, it makes the curvature, and so the
    robot's accelerations and torques, continuous (the paper's path has jumps instead); its
    curvature rate still jumps at both ends (see `Bloss`).
    """

    def curvature(self, u):
        return self.kappa0 + (self.kappa1 - self.kappa0) * u / self.length

    def heading_change(self, u):
        return _clothoid_heading(self.kappa0, self.kappa1, self.length, u)

    def row(self):
        return CLOTHOID, self.length, self.kappa0, self.kappa1


class Bloss(AbstractTransition):
    r"""A Bloss transition: curvature from ``kappa0`` to ``kappa1`` along the cubic
    $\kappa(u) = \kappa_0 + (\kappa_1 - \kappa_0)(3x^2 - 2x^3)$, $x = u / L$, whose rate
    $d\kappa/ds = 6 (\kappa_1 - \kappa_0) x (1 - x) / L$ vanishes at both ends.

    A clothoid makes the curvature continuous, but its rate jumps at each end, and so does
    whatever contains $d\kappa/ds$ (the two-wheeled robot's swivel moment). Between lines and
    arcs (both of constant curvature) a Bloss transition keeps the curvature rate continuous
    too. It turns through $(\kappa_0 + \kappa_1) L / 2$, as a clothoid of the same length does.
    """

    def curvature(self, u):
        x = u / self.length
        return self.kappa0 + (self.kappa1 - self.kappa0) * x**2 * (3.0 - 2.0 * x)

    def heading_change(self, u):
        return _bloss_heading(self.kappa0, self.kappa1, self.length, u)

    def row(self):
        return BLOSS, self.length, self.kappa0, self.kappa1


def _quadrature_displacement(seg: AbstractSegment, theta0, u):
    """Composite Gauss-Legendre quadrature of e(theta(w)) over [0, u] (m)."""
    return _quadrature(seg.heading_change, theta0, u)


def _quadrature(heading_change, theta0, u):
    """Composite Gauss-Legendre quadrature of e(theta0 + heading_change(w)) over [0, u]."""
    edges = jnp.linspace(0.0, 1.0, _GL_PANELS + 1)
    lo, hi = edges[:-1, None], edges[1:, None]
    tau = lo + (hi - lo) * (0.5 * (jnp.asarray(_GL_NODES) + 1.0))  # (panels, nodes)
    w = (hi - lo) * 0.5 * jnp.asarray(_GL_WEIGHTS)
    theta = theta0 + heading_change(u * tau)
    return u * jnp.sum(w[..., None] * _e(theta), axis=(0, 1))


class PathTable(eqx.Module):
    """A guide path as data: one row per segment (`CONSTANT`, `CLOTHOID` or `BLOSS` in
    `kind`, with its `lengths` (m) and the curvatures `kappa0`, `kappa1` at its ends (1/m)),
    and the start pose. Rows from `count` on are padding: lines of zero length after the end,
    which no query selects. The sequence of segment kinds and their number are data here,
    not structure: paths of up to as many rows run the same compiled program (`Path.table`).

    Queries as `Path`'s (`heading`, `curvature`, `position`, `piece_heading`, `piece_index`,
    `locate`, `boundaries`, `length`); `Path` answers through its own table. The extension past
    the end is piece ``num_segments`` (the number of rows)."""

    kind: Int[Array, " n"]
    lengths: Float[Array, " n"]
    kappa0: Float[Array, " n"]
    kappa1: Float[Array, " n"]
    count: Int[Array, ""]
    x0: Array
    y0: Array
    heading0: Array

    @property
    def num_segments(self) -> int:
        """The number of rows, padding included (static)."""
        return self.kind.shape[0]

    @property
    def num_pieces(self) -> int:
        """Number of smooth pieces: the rows and the straight extension past the end."""
        return self.num_segments + 1

    @property
    def segment_valid(self) -> Bool[Array, " n"]:
        """Which rows are segments of the path (the rest is padding)."""
        return jnp.arange(self.num_segments) < self.count

    # -- per-row formulas (vectorised over the rows) ------------------------------------------
    def _safe_lengths(self):
        return jnp.where(self.lengths > 0, self.lengths, 1.0)  # padding: no division by 0

    def _polynomials(self):
        """Each row's heading change as a polynomial in its local arc length u (`PieceHeadings`):
        (dkappa, c2, c3, c4), each (n,)."""
        L = self._safe_lengths()
        zero = jnp.zeros(self.num_segments)
        clothoid, bloss = self.kind == CLOTHOID, self.kind == BLOSS
        c2 = jnp.where(clothoid, 0.5 / L, zero)
        c3, c4 = jnp.where(bloss, 1.0 / L**2, zero), jnp.where(bloss, -0.5 / L**3, zero)
        return self.kappa1 - self.kappa0, c2, c3, c4

    def _heading_change(self, u):
        """Heading change of each row from its start to its local arc length ``u`` (n,)."""
        d, c2, c3, c4 = self._polynomials()
        return u * (self.kappa0 + d * u * (c2 + u * (c3 + u * c4)))

    def _curvature(self, u):
        k0, k1, L = self.kappa0, self.kappa1, self._safe_lengths()
        x = u / L
        return jnp.where(
            self.kind == CONSTANT, k0 + jnp.zeros_like(u),
            jnp.where(self.kind == CLOTHOID, k0 + (k1 - k0) * u / L,
                      k0 + (k1 - k0) * x**2 * (3.0 - 2.0 * x)),
        )  # fmt: skip

    def _displacement(self, theta0, u):
        """Position of each row's point at local arc length ``u`` (n,) relative to the row's
        start, given the rows' start headings ``theta0`` (n,): closed form for constant
        curvature, quadrature of the heading for a transition (m), (n, 2)."""

        def one(kind, L, k0, k1, theta0, u):
            Ls = jnp.where(L > 0, L, 1.0)
            h = lambda w: jnp.where(kind == CLOTHOID, _clothoid_heading(k0, k1, Ls, w),
                                    _bloss_heading(k0, k1, Ls, w))  # fmt: skip
            return jnp.where(kind == CONSTANT, _chord(theta0, k0, u), _quadrature(h, theta0, u))

        return jax.vmap(one)(self.kind, self.lengths, self.kappa0, self.kappa1, theta0, u)

    # -- cumulative quantities -------------------------------------------------------------
    def _starts(self):
        starts = jnp.concatenate([jnp.zeros(1), jnp.cumsum(self.lengths)[:-1]])
        return starts, self.lengths

    def _start_headings(self):
        """Headings at the start of each row and at the end of the path (rad): the rows'
        heading changes added in order."""
        turns = self._heading_change(self.lengths)
        theta = self.heading0
        thetas = []
        for i in range(self.num_segments):
            thetas.append(theta)
            theta = theta + turns[i]
        return jnp.stack(thetas), theta

    def _start_poses(self):
        thetas, theta_end = self._start_headings()
        steps = self._displacement(thetas, self.lengths)
        p = jnp.stack([self.x0, self.y0])
        points = []
        for i in range(self.num_segments):
            points.append(p)
            p = p + steps[i]
        return thetas, jnp.stack(points), theta_end, p

    @property
    def boundaries(self) -> Array:
        """Arc lengths of the segment joins, including 0 and the total length (m); padding
        rows repeat the total length."""
        starts, lengths = self._starts()
        return jnp.concatenate([starts, (starts[-1] + lengths[-1])[None]])

    @property
    def length(self) -> Scalar:
        """Total arc length (m)."""
        return self.boundaries[-1]

    def _region(self, s, left):
        left = jnp.asarray(left, dtype=bool)
        b = self.boundaries
        return jnp.sum(jnp.where(left, s > b, s >= b))

    def piece_index(self, s: ScalarLike, left: BoolLike = False) -> Array:
        """As `Path.piece_index`; the extension past the end is piece ``num_segments``."""
        s = _scalar("PathTable.piece_index", s)
        left = jnp.asarray(left, dtype=bool)
        joins = self.boundaries[1:]
        return jnp.sum(jnp.where(left, s > joins, s >= joins))

    def locate(self, s: ScalarLike, left: BoolLike = False) -> tuple[Array, Scalar]:
        """As `Path.locate`."""
        s = _scalar("PathTable.locate", s)
        idx = self.piece_index(s, left)
        return idx, s - self.boundaries[idx]

    def heading(self, s: ScalarLike, left: BoolLike = False) -> Scalar:
        """Heading of the path at arc length ``s`` (rad)."""
        s = _scalar("Path.heading", s)
        thetas, theta_end = self._start_headings()
        starts, _ = self._starts()
        values = jnp.concatenate([(self.heading0 + jnp.zeros_like(s))[None],
                                  thetas + self._heading_change(s - starts),
                                  (theta_end + jnp.zeros_like(s))[None]])  # fmt: skip
        return values[self._region(s, left)]

    def pieces(self) -> PieceHeadings:
        """The heading formula of every piece, with each row's start heading, formed once
        (`PieceHeadings`): hoist it out of loops that query `piece_heading` many times."""
        thetas, theta_end = self._start_headings()
        starts, _ = self._starts()
        d, c2, c3, c4 = self._polynomials()
        ext = lambda x: jnp.concatenate([x, jnp.zeros(1)])  # the extension: a line
        return PieceHeadings(jnp.stack([
            jnp.concatenate([starts, self.boundaries[-1:]]),
            jnp.concatenate([thetas, theta_end[None]]),
            ext(self.kappa0), ext(d), ext(c2), ext(c3), ext(c4),
        ], axis=-1))  # fmt: skip

    def piece_heading(self, i, s) -> Scalar:
        """As `Path.piece_heading`: row ``i``'s formula, or the extension for ``i`` =
        ``num_segments``."""
        return self.pieces().heading(s, i)

    def curvature(self, s: ScalarLike, left: BoolLike = False) -> Scalar:
        """Curvature at arc length ``s`` (1/m); zero on the straight extensions."""
        s = _scalar("Path.curvature", s)
        starts, _ = self._starts()
        zero = jnp.zeros_like(s)[None]
        values = jnp.concatenate([zero, self._curvature(s - starts), zero])
        return values[self._region(s, left)]

    def position(self, s: ScalarLike, left: BoolLike = False) -> Vector2:
        """Position ``(x, y)`` of the path point at arc length ``s`` (m)."""
        s = _scalar("Path.position", s)
        thetas, points, theta_end, p_end = self._start_poses()
        starts, _ = self._starts()
        p0 = jnp.stack([self.x0, self.y0])
        n = self.num_segments
        values = jnp.concatenate([
            (p0 + s * _e(self.heading0))[None],
            points + self._displacement(thetas, jnp.full(n, s) - starts),
            (p_end + (s - self.boundaries[-1]) * _e(theta_end))[None],
        ])  # fmt: skip
        return values[self._region(s, left)]


class PieceHeadings(eqx.Module):
    """The heading formula of each smooth piece of a `PathTable` (its rows, then the straight
    extension past the end) as one polynomial in the arc length u from the piece's start,
    formed once: theta = theta0 + u (kappa0 + dkappa u (c2 + u (c3 + u c4))), dkappa =
    kappa1 - kappa0. A line or an arc has c = 0; a clothoid c2 = 1 / (2 L) (curvature linear
    in u); a Bloss transition c3 = 1 / L^2, c4 = -1 / (2 L^3) (curvature
    kappa0 + dkappa x^2 (3 - 2 x), x = u / L). `at` gathers one piece's numbers (do it once,
    outside derivatives), `heading` evaluates its polynomial; the table's own queries
    evaluate every row and select one."""

    #: per piece (last axis): start, theta0, kappa0, dkappa, c2, c3, c4 (one array, so that
    #: `at` is one gather)
    numbers: Float[Array, "*p 7"]

    def at(self, i) -> PieceHeadings:
        """Piece ``i``'s numbers alone."""
        return PieceHeadings(jnp.take(self.numbers, i, axis=0, mode="clip"))

    def heading(self, s, i=None) -> Scalar:
        """Heading at arc length ``s`` by the formula of piece ``i`` (default: the piece of
        `at`), continued past its ends."""
        start, theta0, k0, d, c2, c3, c4 = jnp.moveaxis(
            (self if i is None else self.at(i)).numbers, -1, 0)
        u = as_float(s) - start
        return theta0 + u * (k0 + d * u * (c2 + u * (c3 + u * c4)))


class Path(eqx.Module):
    """A guide path: segments joined with continuous heading.

    **Arguments:**

    - `segments`: a non-empty sequence of `Line`, `Arc` and `Clothoid`.
    - `x0`, `y0`: start point (m); `heading0`: start heading (rad).

    Queries take one arc length ``s`` (m) of the path and an optional ``left`` (which side of
    a join, module docstring): `heading`, `curvature`, `position`, `piece_index`, `locate`.
    Each is answered by the path's `table` (one row per segment), the form in which a
    compiled program takes a path of any segment kinds.
    """

    segments: tuple[AbstractSegment, ...]
    x0: Array
    y0: Array
    heading0: Array

    def __init__(
        self, segments, x0: ScalarLike = 0.0, y0: ScalarLike = 0.0, heading0: ScalarLike = 0.0
    ):
        segments = tuple(segments)
        if len(segments) == 0:
            raise ValueError("Path.segments must hold at least one segment (got an empty path)")
        for i, seg in enumerate(segments):
            if not isinstance(seg, AbstractSegment):
                raise ValueError(
                    f"Path.segments[{i}] must be a path segment (Line, Arc, Clothoid, Bloss), got "
                    f"{type(seg).__name__}"
                )
        self.segments = segments
        self.x0 = as_float(x0)
        self.y0 = as_float(y0)
        self.heading0 = as_float(heading0)

    def __check_init__(self):
        check_value("Path", "x0", self.x0)
        check_value("Path", "y0", self.y0)
        check_value("Path", "heading0", self.heading0)

    def table(self, rows: int | None = None) -> PathTable:
        """The path as a `PathTable`, padded to ``rows`` rows (default: one per segment).
        Differentiable: each row is computed from its segment's parameters."""
        n = len(self.segments)
        rows = n if rows is None else rows
        if rows < n:
            raise ValueError(f"Path.table: rows must be >= the {n} segments, got {rows}")
        kinds, lengths, k0s, k1s = zip(*(seg.row() for seg in self.segments), strict=True)
        zero = jnp.zeros(rows - n)
        lengths = jnp.concatenate([jnp.stack([as_float(x) for x in lengths]), zero])
        k0s = jnp.concatenate([jnp.stack([as_float(x) for x in k0s]), zero])
        k1s = jnp.concatenate([jnp.stack([as_float(x) for x in k1s]), zero])
        kind = jnp.asarray(list(kinds) + [CONSTANT] * (rows - n))
        return PathTable(kind=kind, lengths=lengths, kappa0=k0s, kappa1=k1s,
                         count=jnp.asarray(n), x0=self.x0, y0=self.y0,
                         heading0=self.heading0)  # fmt: skip

    @property
    def length(self) -> Scalar:
        """Total arc length (m)."""
        return sum(seg.length for seg in self.segments)

    @property
    def boundaries(self) -> Array:
        """Arc lengths of the segment joins, including 0 and the total length (m)."""
        return self.table().boundaries

    @property
    def segment_valid(self) -> Bool[Array, " n"]:
        """Which segments are the path's (all of them: a `Path` has no padding)."""
        return jnp.ones(len(self.segments), dtype=bool)

    def piece_index(self, s: ScalarLike, left: BoolLike = False) -> Array:
        """Index of the smooth piece at arc length ``s``, in ``0..len(segments)``: segment
        ``i``, or ``len(segments)`` for the straight extension past the end (the extension
        before the start belongs to piece 0). Exactly on a join: the segment that starts
        there, or with ``left=True`` the one that ends there. The numbering of
        `piece_heading` and of `nonholo`."""
        s = _scalar("Path.piece_index", s)
        return self.table().piece_index(s, left)

    def locate(self, s: ScalarLike, left: BoolLike = False) -> tuple[Array, Scalar]:
        """``(idx, u)``: the piece index ``idx = piece_index(s, left)`` and the arc length
        ``u = s - b_idx`` from the start of that piece (m), not clipped: ``u < 0`` only before
        the start (piece 0), ``u = 0`` on a join by default and ``u`` = the segment's length
        there with ``left=True``; for ``idx = len(segments)``, ``u = s - length``."""
        s = _scalar("Path.locate", s)
        return self.table().locate(s, left)

    def heading(self, s: ScalarLike, left: BoolLike = False) -> Scalar:
        """Heading of the path at arc length ``s`` (rad)."""
        return self.table().heading(s, left)

    @property
    def num_pieces(self) -> int:
        """Number of smooth pieces: the segments and the straight extension past the end."""
        return len(self.segments) + 1

    def pieces(self) -> PieceHeadings:
        """As `PathTable.pieces`."""
        return self.table().pieces()

    def piece_heading(self, i, s) -> Scalar:
        """Heading at ``s`` by the formula of piece ``i`` alone (``i`` may be traced), continued
        analytically past the piece's ends: segment ``i`` for ``i < len(segments)``, else the
        straight extension. Within its piece it equals `heading`; it is smooth in ``s``, which
        is what a Runge-Kutta step that overshoots a join needs (`nonholo`)."""
        return self.table().piece_heading(i, s)

    def curvature(self, s: ScalarLike, left: BoolLike = False) -> Scalar:
        """Curvature at arc length ``s`` (1/m); zero on the straight extensions."""
        return self.table().curvature(s, left)

    def position(self, s: ScalarLike, left: BoolLike = False) -> Vector2:
        """Position ``(x, y)`` of the path point at arc length ``s`` (m)."""
        return self.table().position(s, left)


def paper_path(
    R1: ScalarLike = 2.0,
    R2: ScalarLike = 3.0,
    S1: ScalarLike = 1.75,
    S2: ScalarLike = 6.439,
    S3: ScalarLike = 8.0,
    transition: ScalarLike | None = None,
    transition_kind: Literal["clothoid", "bloss"] = "clothoid",
) -> Path:
    """The paper's guide path (docs/models.md): line S1, left arc A1 of radius R1 through
    90 deg, line S2, right arc A2 of radius R2 through 90 deg, line S3. Lengths in m.

    S2 = 6.439 m makes E of the three-wheeled robot enter A2 at t = 22.4 s, as in the paper;
    S3 = 8 m (the paper needs at least 7.8 m for the run to end on S3).

    ``transition`` (m), if given, puts a clothoid of that length on each side of both arcs,
    curvature ramping from 0 to 1/R and back; each arc is shortened so that it still turns
    through 90 deg in total (not in the paper: it makes the curvature, and so the robot's
    accelerations and torques, continuous at the joins). ``transition_kind = "bloss"`` uses
    `Bloss` transitions instead, whose curvature rate is continuous as well.
    """
    if transition_kind not in ("clothoid", "bloss"):
        raise ValueError(
            f"paper_path.transition_kind must be 'clothoid' or 'bloss', got {transition_kind!r}"
        )
    ramp = Clothoid if transition_kind == "clothoid" else Bloss
    quarter = np.pi / 2
    if transition is None:
        return Path(
            (Line(S1), Arc(R1, quarter, "left"), Line(S2), Arc(R2, quarter, "right"), Line(S3))
        )
    check_positive("paper_path", "transition", transition)
    segs = [Line(S1)]
    for R, turn, after in ((R1, "left", S2), (R2, "right", S3)):
        kappa = (1.0 if turn == "left" else -1.0) / as_float(R)
        angle = quarter - jnp.abs(kappa) * transition  # the two clothoids turn kappa L / 2 each
        if concrete(angle) is not None and float(angle) <= 0.0:
            raise ValueError(
                f"paper_path.transition must be shorter than R pi / 2 = {float(R) * quarter:.4g}"
                f" m for the arc of radius {float(R):g} m, got {float(transition):g}"
            )
        segs += [ramp(transition, 0.0, kappa), Arc(R, angle, turn),
                 ramp(transition, kappa, 0.0), Line(after)]  # fmt: skip
    return Path(segs)
