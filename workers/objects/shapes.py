"""Occupancy and signed-distance primitives of the bundled objects.

Shapes live in *unit* coordinates: the workspace square is ``[0, 1]²`` and the
library scales by the workspace extent (distances scale linearly, so a unit
signed distance times the extent is the signed distance in metres).

A shape is either

* an :class:`ImplicitShape`: a continuous function of the plane, negative
  inside, built from the primitives below (``circle``, ``capsule``,
  ``rounded_box``, ``trapezoid``, ``ring``, ``polar_blob``) and the set
  operations (``union``, ``smooth_union``, ``subtract``); only its sign and
  zero set matter, so smooth unions and star-shaped blobs are fine; or
* a :class:`PolygonShape`: closed polygons under the even–odd rule (font
  outlines).

Both expose ``inside(points)`` and ``outline()`` (closed polylines). The true
signed distance (:func:`signed_distance`) is the exact distance to the outline,
negative where ``inside`` holds. An implicit shape's outline is its zero
contour, traced with linear interpolation on a fixed :data:`TRACE_SAMPLES`²
grid independent of any workspace grid, so one object has the same outline at
every ``n`` (chord error ~1e-6 of the extent on our curvatures).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import contourpy
import numpy as np
from matplotlib.path import Path

__all__ = [
    "TRACE_BOUNDS",
    "TRACE_SAMPLES",
    "ImplicitShape",
    "OccupancyRaster",
    "PolygonShape",
    "Shape",
    "capsule",
    "circle",
    "distance_to_polylines",
    "loop_areas",
    "polar_blob",
    "ring",
    "rounded_box",
    "signed_distance",
    "smooth_union",
    "subtract",
    "trapezoid",
    "union",
]

TRACE_BOUNDS = (-0.05, 1.05)
"""Unit-coordinate square on which outlines are traced and rasters are built."""
TRACE_SAMPLES = 701
"""Samples per side of the tracing grid (spacing ≈ 1.6e-3 of the extent)."""

Field = Callable[[np.ndarray], np.ndarray]
"""An implicit function: points (N, 2) -> values (N,), negative inside."""


# ---------------------------------------------------------------- primitives
def _local(p: np.ndarray, center: Sequence[float], angle: float) -> np.ndarray:
    """Points (N, 2) in the frame centred at ``center`` rotated by ``angle`` (rad)."""
    q = p - np.asarray(center, dtype=float)
    if angle == 0.0:
        return q
    c, s = np.cos(angle), np.sin(angle)
    return np.stack([c * q[:, 0] + s * q[:, 1], -s * q[:, 0] + c * q[:, 1]], axis=1)


def circle(p: np.ndarray, center: Sequence[float], radius: float) -> np.ndarray:
    """Exact signed distance to a disk; ``p`` (N, 2) -> (N,)."""
    q = p - np.asarray(center, dtype=float)
    return np.hypot(q[:, 0], q[:, 1]) - radius


def ring(p: np.ndarray, center: Sequence[float], r_out: float, r_in: float) -> np.ndarray:
    """Exact signed distance to an annulus ``r_in <= |p - center| <= r_out``."""
    mid, half = 0.5 * (r_out + r_in), 0.5 * (r_out - r_in)
    return np.abs(circle(p, center, mid)) - half


def capsule(p: np.ndarray, a: Sequence[float], b: Sequence[float], radius: float) -> np.ndarray:
    """Exact signed distance to the segment ``a``–``b`` thickened by ``radius``."""
    a_ = np.asarray(a, dtype=float)
    ab = np.asarray(b, dtype=float) - a_
    ap = p - a_
    t = np.clip(ap @ ab / (ab @ ab), 0.0, 1.0)
    d = ap - t[:, None] * ab
    return np.hypot(d[:, 0], d[:, 1]) - radius


def rounded_box(
    p: np.ndarray,
    center: Sequence[float],
    half: Sequence[float],
    radius: float = 0.0,
    angle: float = 0.0,
) -> np.ndarray:
    """Exact signed distance to a box of half sizes ``half`` with corners rounded by ``radius``.

    ``half`` is the outer half size (the rounding stays inside it); ``angle`` in radians.
    """
    q = np.abs(_local(p, center, angle)) - (np.asarray(half, dtype=float) - radius)
    outside = np.hypot(np.maximum(q[:, 0], 0.0), np.maximum(q[:, 1], 0.0))
    return outside + np.minimum(np.maximum(q[:, 0], q[:, 1]), 0.0) - radius


def trapezoid(
    p: np.ndarray,
    center: Sequence[float],
    bottom: float,
    top: float,
    half_height: float,
    angle: float = 0.0,
) -> np.ndarray:
    """Exact signed distance to an isosceles trapezoid.

    Half widths ``bottom`` at local y = -half_height and ``top`` at +half_height
    (Quilez's formula); ``angle`` rotates it about ``center`` (rad).
    """
    q = _local(p, center, angle)
    x, y = np.abs(q[:, 0]), q[:, 1]
    k1 = np.array([top, half_height])
    k2 = np.array([top - bottom, 2.0 * half_height])
    ca = np.stack(
        [x - np.minimum(x, np.where(y < 0.0, bottom, top)), np.abs(y) - half_height], axis=1
    )
    pk = np.stack([x, y], axis=1)
    h = np.clip((k1 - pk) @ k2 / (k2 @ k2), 0.0, 1.0)
    cb = pk - k1 + h[:, None] * k2
    sign = np.where((cb[:, 0] < 0.0) & (ca[:, 1] < 0.0), -1.0, 1.0)
    return sign * np.sqrt(np.minimum(np.sum(ca**2, axis=1), np.sum(cb**2, axis=1)))


def polar_blob(
    p: np.ndarray,
    center: Sequence[float],
    radius: float,
    harmonics: Sequence[tuple[int, float, float]],
) -> np.ndarray:
    """Star-shaped blob ``|p - c| - r(θ)``, ``r(θ) = radius (1 + Σ a_k cos(k θ + φ_k))``.

    ``harmonics`` holds ``(k, a_k, φ_k)``. Sign-correct, not a distance.
    """
    q = p - np.asarray(center, dtype=float)
    theta = np.arctan2(q[:, 1], q[:, 0])
    r = np.ones_like(theta)
    for k, amp, phase in harmonics:
        r += amp * np.cos(k * theta + phase)
    return np.hypot(q[:, 0], q[:, 1]) - radius * r


def union(*fields: np.ndarray) -> np.ndarray:
    """Set union of implicit values (elementwise minimum)."""
    return np.minimum.reduce(fields)


def smooth_union(a: np.ndarray, b: np.ndarray, k: float) -> np.ndarray:
    """Union with a fillet of size ~``k`` where the two shapes meet (polynomial smin)."""
    h = np.clip(0.5 + 0.5 * (b - a) / k, 0.0, 1.0)
    return b + (a - b) * h - k * h * (1.0 - h)


def subtract(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a`` minus ``b``."""
    return np.maximum(a, -b)


# -------------------------------------------------------------------- shapes
def _trace_axis() -> np.ndarray:
    return np.linspace(*TRACE_BOUNDS, TRACE_SAMPLES)


def _trace_points() -> np.ndarray:
    """Tracing-grid points, row-major (row = y), shape (TRACE_SAMPLES², 2)."""
    ax = _trace_axis()
    gx, gy = np.meshgrid(ax, ax)
    return np.stack([gx.ravel(), gy.ravel()], axis=1)


@dataclass(frozen=True)
class OccupancyRaster:
    """The shape's occupancy on the tracing grid, for fast nearest-sample look-ups.

    Attributes
    ----------
    occupied : ndarray of bool, shape (TRACE_SAMPLES, TRACE_SAMPLES)
        Row = y, column = x.
    """

    occupied: np.ndarray

    def lookup(self, points: np.ndarray) -> np.ndarray:
        """Occupancy at the nearest raster sample of each point (N, 2) -> (N,) bool.

        Points outside :data:`TRACE_BOUNDS` are free space.
        """
        lo, hi = TRACE_BOUNDS
        scale = (TRACE_SAMPLES - 1) / (hi - lo)
        idx = np.rint((points - lo) * scale)
        ok = np.all((idx >= 0) & (idx <= TRACE_SAMPLES - 1), axis=1)
        out = np.zeros(points.shape[0], dtype=bool)
        ij = idx[ok].astype(np.intp)
        out[ok] = self.occupied[ij[:, 1], ij[:, 0]]
        return out


class Shape:
    """A planar object in unit coordinates: an inside test and its closed outline."""

    def inside(self, points: np.ndarray) -> np.ndarray:
        """Points (N, 2) -> bool (N,), true inside the object."""
        raise NotImplementedError

    def outline(self) -> tuple[np.ndarray, ...]:
        """Closed polylines (first vertex repeated last), each of shape (k, 2)."""
        raise NotImplementedError

    def raster(self) -> OccupancyRaster:
        """Occupancy on the tracing grid (built once)."""
        cached = self.__dict__.get("_raster")
        if cached is None:
            occ = self.inside(_trace_points()).reshape(TRACE_SAMPLES, TRACE_SAMPLES)
            cached = OccupancyRaster(occupied=occ)
            self.__dict__["_raster"] = cached
        return cached


@dataclass(eq=False)
class ImplicitShape(Shape):
    """Shape given by an implicit function, negative inside.

    The function must be continuous and positive on the border of
    :data:`TRACE_BOUNDS`, so that every outline loop is closed.
    """

    func: Field
    _loops: tuple[np.ndarray, ...] | None = field(default=None, init=False, repr=False)

    def inside(self, points: np.ndarray) -> np.ndarray:
        return self.func(np.asarray(points, dtype=float)) < 0.0

    def outline(self) -> tuple[np.ndarray, ...]:
        if self._loops is None:
            ax = _trace_axis()
            values = self.func(_trace_points()).reshape(TRACE_SAMPLES, TRACE_SAMPLES)
            if (
                np.any(values[0] <= 0)
                or np.any(values[-1] <= 0)
                or np.any(values[:, 0] <= 0)
                or np.any(values[:, -1] <= 0)
            ):
                raise ValueError("implicit shape reaches the border of the tracing grid")
            gen = contourpy.contour_generator(
                x=ax, y=ax, z=values, line_type=contourpy.LineType.Separate
            )
            loops = []
            for line in gen.lines(0.0):
                line = np.asarray(line, dtype=float)
                if len(line) < 4:
                    continue  # a contour around a single tracing sample: below resolution
                if not np.allclose(line[0], line[-1]):
                    line = np.vstack([line, line[:1]])
                loops.append(line)
            if not loops:
                raise ValueError("implicit shape has an empty outline")
            self._loops = tuple(loops)
        return self._loops


@dataclass(eq=False)
class PolygonShape(Shape):
    """Closed polygons under the even–odd rule (outer contours and holes).

    Attributes
    ----------
    loops : tuple of ndarray, each of shape (k, 2)
        Closed polylines, first vertex repeated last.
    """

    loops: tuple[np.ndarray, ...]

    def inside(self, points: np.ndarray) -> np.ndarray:
        pts = np.asarray(points, dtype=float)
        parity = np.zeros(pts.shape[0], dtype=bool)
        for loop in self.loops:
            parity ^= Path(loop, closed=True).contains_points(pts)
        return parity

    def outline(self) -> tuple[np.ndarray, ...]:
        return self.loops


# ----------------------------------------------------------------- distances
def distance_to_polylines(
    points: np.ndarray, loops: Sequence[np.ndarray], chunk: int = 2048
) -> np.ndarray:
    """Exact Euclidean distance from points (N, 2) to the union of polylines -> (N,)."""
    a = np.concatenate([loop[:-1] for loop in loops])  # (M, 2) segment starts
    ab = np.concatenate([loop[1:] - loop[:-1] for loop in loops])  # (M, 2)
    ab2 = np.maximum(np.sum(ab**2, axis=1), 1e-300)
    out = np.empty(points.shape[0])
    for lo in range(0, points.shape[0], chunk):
        p = points[lo : lo + chunk]
        ap_x = p[:, 0, None] - a[None, :, 0]  # (C, M)
        ap_y = p[:, 1, None] - a[None, :, 1]
        t = np.clip((ap_x * ab[:, 0] + ap_y * ab[:, 1]) / ab2, 0.0, 1.0)
        dx = ap_x - t * ab[:, 0]
        dy = ap_y - t * ab[:, 1]
        out[lo : lo + chunk] = np.sqrt(np.min(dx * dx + dy * dy, axis=1))
    return out


def signed_distance(shape: Shape, points: np.ndarray) -> np.ndarray:
    """True signed distance (N,) at points (N, 2): distance to the outline, negative inside."""
    pts = np.asarray(points, dtype=float)
    d = distance_to_polylines(pts, shape.outline())
    return np.where(shape.inside(pts), -d, d)


def loop_areas(loops: Sequence[np.ndarray]) -> float:
    """Area enclosed by closed loops under the even–odd rule (nested loops are holes)."""
    total = 0.0
    for i, loop in enumerate(loops):
        x, y = loop[:, 0], loop[:, 1]
        area = 0.5 * abs(float(np.dot(x[:-1], y[1:]) - np.dot(x[1:], y[:-1])))
        depth = sum(
            Path(other, closed=True).contains_point(loop[0])
            for j, other in enumerate(loops)
            if j != i
        )
        total += -area if depth % 2 else area
    return total
