"""The catalogue of bundled objects and :func:`make_object`.

Seven procedural stand-ins for the household objects of Laskey et al. (2015),
Fig. 4, plus ``glyph:<char>`` shapes from DejaVu Sans. Every object is drawn in
unit coordinates (workspace ``[0, 1]²``, object centred, its larger side
spanning 50–65 % of the width) and scaled to a workspace of side ``extent``
metres with origin (0, 0) and resolution ``extent/(n-1)``, so one object covers
the same physical region at every grid size ``n``.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from graspbandit.workers.errors import ValidationError
from graspbandit.workers.objects import shapes as sh
from graspbandit.workers.objects.glyphs import glyph_shape, has_glyph
from graspbandit.workers.objects.sensor import Patch, observe, occlusion_mask, unit_cell_centers
from graspbandit.workers.observations import GridObservations, Workspace

__all__ = [
    "DEFAULT_EXTENT",
    "DEFAULT_NOISE_STD",
    "GLYPH_EXAMPLES",
    "GLYPH_PREFIX",
    "MAX_N",
    "MIN_N",
    "OBJECT_NAMES",
    "BundledObject",
    "list_objects",
    "make_object",
]

DEFAULT_EXTENT = 0.3
"""Workspace side, metres."""
DEFAULT_NOISE_STD = 0.005
"""Base measurement-noise standard deviation (metres) at the default extent; it
scales with ``extent`` so a resized workspace is the same problem."""
MIN_N, MAX_N = 12, 128
GLYPH_PREFIX = "glyph:"
GLYPH_EXAMPLES = ("glyph:G", "glyph:S", "glyph:&")


@dataclass(frozen=True)
class _Spec:
    description: str
    camera: tuple[float, float]
    build: Callable[[], sh.Shape]
    patches: tuple[Patch, ...] = ()


# --------------------------------------------------------------- the objects
# Sizes are fractions of the workspace side (×0.3 m at the default extent).
def _tape_roll(p: np.ndarray) -> np.ndarray:
    return sh.ring(p, (0.5, 0.5), 0.25, 0.15)


def _squirt_bottle(p: np.ndarray) -> np.ndarray:
    body = sh.rounded_box(p, (0.5, 0.385), (0.13, 0.17), 0.05)
    shoulder = sh.trapezoid(p, (0.5, 0.59), 0.125, 0.055, 0.05)
    neck = sh.rounded_box(p, (0.5, 0.665), (0.05, 0.035), 0.01)
    nozzle = sh.trapezoid(p, (0.5, 0.735), 0.04, 0.012, 0.05)
    tip = sh.circle(p, (0.5, 0.785), 0.012)
    upper = sh.union(neck, nozzle, tip)
    return sh.smooth_union(sh.smooth_union(body, shoulder, 0.02), upper, 0.015)


def _stapler(p: np.ndarray) -> np.ndarray:
    base = sh.rounded_box(p, (0.5, 0.415), (0.28, 0.045), 0.03)
    arm = sh.capsule(p, (0.3, 0.52), (0.74, 0.49), 0.05)
    hinge = sh.circle(p, (0.285, 0.52), 0.095)
    return sh.smooth_union(sh.smooth_union(base, arm, 0.02), hinge, 0.03)


def _loofa(p: np.ndarray) -> np.ndarray:
    return sh.polar_blob(
        p,
        (0.5, 0.5),
        0.215,
        ((2, 0.06, 0.4), (3, 0.07, 0.7), (5, 0.05, 2.1), (8, 0.035, 4.0), (13, 0.025, 1.3)),
    )


_MARKER_ANGLE = math.radians(30.0)


def _along(t: float, c: tuple[float, float] = (0.5, 0.5)) -> tuple[float, float]:
    """Point at signed distance ``t`` from ``c`` along the marker's axis."""
    return (c[0] + t * math.cos(_MARKER_ANGLE), c[1] + t * math.sin(_MARKER_ANGLE))


def _marker(p: np.ndarray) -> np.ndarray:
    barrel = sh.capsule(p, _along(-0.19), _along(0.16), 0.045)
    cap = sh.rounded_box(p, _along(0.2), (0.09, 0.053), 0.03, angle=_MARKER_ANGLE)
    nib = sh.trapezoid(p, _along(-0.24), 0.03, 0.012, 0.035, angle=_MARKER_ANGLE + math.pi / 2)
    return sh.smooth_union(sh.union(barrel, cap), nib, 0.01)


def _water_bottle(p: np.ndarray) -> np.ndarray:
    body = sh.rounded_box(p, (0.5, 0.43), (0.14, 0.21), 0.1)
    shoulder = sh.trapezoid(p, (0.5, 0.65), 0.125, 0.07, 0.05)
    cap = sh.rounded_box(p, (0.5, 0.735), (0.08, 0.045), 0.012)
    return sh.union(sh.smooth_union(body, shoulder, 0.03), cap)


_CUP_BODY = ((0.37, 0.5), 0.18)
_CUP_HANDLE = ((0.66, 0.5), 0.14, 0.07)


def _measuring_cup(p: np.ndarray) -> np.ndarray:
    body = sh.circle(p, *_CUP_BODY)
    spout = sh.trapezoid(p, (0.2, 0.5), 0.06, 0.025, 0.035, angle=math.pi / 2)
    handle = sh.ring(p, *_CUP_HANDLE)
    return sh.smooth_union(sh.smooth_union(body, spout, 0.02), handle, 0.015)


def _cup_handle_zone(p: np.ndarray) -> np.ndarray:
    center, r_out, _ = _CUP_HANDLE
    return (sh.circle(p, center, r_out + 0.03) < 0) & (sh.circle(p, *_CUP_BODY) > 0.01)


def _implicit(func: Callable[[np.ndarray], np.ndarray]) -> Callable[[], sh.Shape]:
    return lambda: sh.ImplicitShape(func)


_CATALOGUE: dict[str, _Spec] = {
    "tape_roll": _Spec(
        description="roll of tape seen from above: a ring 15 cm across with a 9 cm hole; "
        "the hole is seen from above, its edge is specular",
        camera=(0.0, 1.0),
        build=_implicit(_tape_roll),
        patches=(
            Patch(
                lambda p: sh.circle(p, (0.5, 0.5), 0.15 + 0.035) < 0,
                std_factor=1.0,
                visible=True,
                label="hole seen from above",
            ),
            Patch(
                lambda p: np.abs(sh.circle(p, (0.5, 0.5), 0.15)) < 0.04,
                std_factor=4.0,
                label="specular inner edge",
            ),
        ),
    ),
    "squirt_bottle": _Spec(
        description="squirt bottle from the side: rounded body, shoulder, narrow neck and "
        "pointed nozzle; a specular highlight on the body, a noisy nozzle tip",
        camera=(1.0, 0.0),
        build=_implicit(_squirt_bottle),
        patches=(
            Patch(
                lambda p: sh.rounded_box(p, (0.39, 0.37), (0.05, 0.08), 0.03) < 0,
                std_factor=4.0,
                dropout=0.3,
                label="specular highlight",
            ),
            Patch(
                lambda p: sh.circle(p, (0.5, 0.76), 0.06) < 0, std_factor=3.0, label="thin nozzle"
            ),
        ),
    ),
    "stapler": _Spec(
        description="stapler from the side: a long rounded bar (base and arm) with the "
        "hinge bump at the back; the metal hinge is specular",
        camera=(0.0, -1.0),
        build=_implicit(_stapler),
        patches=(
            Patch(
                lambda p: sh.circle(p, (0.28, 0.52), 0.12) < 0,
                std_factor=3.0,
                dropout=0.2,
                label="metal hinge",
            ),
        ),
    ),
    "loofa": _Spec(
        description="bath loofa: an irregular round blob with a wavy outline; its fuzzy, "
        "porous surface is noisy and loses returns",
        camera=(-1.0, 0.0),
        build=_implicit(_loofa),
        patches=(
            Patch(
                lambda p: np.abs(_loofa(p)) < 0.04,
                std_factor=2.5,
                dropout=0.15,
                label="fuzzy surface",
            ),
        ),
    ),
    "marker": _Spec(
        description="marker pen lying at 30°: a thin capsule barrel (2.7 cm), a wider "
        "cap and a nib; the cap is glossy",
        camera=(0.0, 1.0),
        build=_implicit(_marker),
        patches=(
            Patch(
                lambda p: (
                    sh.rounded_box(p, _along(0.2), (0.11, 0.08), 0.03, angle=_MARKER_ANGLE) < 0
                ),
                std_factor=3.0,
                label="glossy cap",
            ),
        ),
    ),
    "water_bottle": _Spec(
        description="water bottle from the side: capsule body, shoulder and an opaque cap; "
        "the camera sees into the transparent body, with very noisy, patchy "
        "returns",
        camera=(-1.0, 0.0),
        build=_implicit(_water_bottle),
        patches=(
            Patch(
                lambda p: sh.rounded_box(p, (0.5, 0.45), (0.175, 0.245), 0.12) < 0,
                std_factor=6.0,
                dropout=0.35,
                visible=True,
                label="transparent body",
            ),
        ),
    ),
    "measuring_cup": _Spec(
        description="measuring cup from above: round body with a spout and a loop handle "
        "with a hole between handle and body (paper Fig. 6); the handle is "
        "noisy and partly unobserved",
        camera=(0.0, 1.0),
        build=_implicit(_measuring_cup),
        patches=(Patch(_cup_handle_zone, std_factor=5.0, dropout=0.4, label="handle"),),
    ),
}

OBJECT_NAMES: tuple[str, ...] = tuple(_CATALOGUE)
"""The seven household objects; any ``glyph:<char>`` is available as well."""


def list_objects() -> list[str]:
    """The household objects followed by example glyphs (any ``glyph:<char>`` works)."""
    return [*OBJECT_NAMES, *GLYPH_EXAMPLES]


def _spec(name: str) -> _Spec:
    if not isinstance(name, str):
        raise ValidationError("object", f"must be a string naming an object, got {name!r}")
    if name in _CATALOGUE:
        return _CATALOGUE[name]
    if name.startswith(GLYPH_PREFIX):
        char = name[len(GLYPH_PREFIX) :]
        if len(char) != 1:
            raise ValidationError(
                "object",
                f"{name!r}: write exactly one character after {GLYPH_PREFIX!r}, e.g. 'glyph:G'",
            )
        if not has_glyph(char) or char.isspace():
            raise ValidationError(
                "object",
                f"{name!r}: DejaVu Sans has no outline for {char!r}; try a letter, digit or '&'",
            )
        return _Spec(
            description=f"the glyph {char!r} of DejaVu Sans (font outline)",
            camera=(0.0, 1.0),
            build=lambda: glyph_shape(char),
        )
    raise ValidationError(
        "object", f"unknown object {name!r}; known: {', '.join(OBJECT_NAMES)}, or 'glyph:<char>'"
    )


@lru_cache(maxsize=32)
def _shape(name: str) -> sh.Shape:
    shape = _spec(name).build()
    shape.outline()  # trace once, at construction
    return shape


@lru_cache(maxsize=64)
def _geometry(name: str, n: int) -> tuple[np.ndarray, np.ndarray]:
    """True unit signed distance (n, n) and occupancy (n, n), read-only."""
    shape = _shape(name)
    sdf = sh.signed_distance(shape, unit_cell_centers(n)).reshape(n, n)
    occ = sdf < 0
    sdf.setflags(write=False)
    occ.setflags(write=False)
    return sdf, occ


@lru_cache(maxsize=64)
def _visible(name: str, n: int, camera: tuple[float, float]) -> np.ndarray:
    _, occ = _geometry(name, n)
    mask = occlusion_mask(_shape(name).raster(), occ, np.array(camera))
    mask.setflags(write=False)
    return mask


@dataclass(frozen=True, eq=False)
class BundledObject:
    """One bundled object on an n×n workspace grid, with simulated observations.

    Attributes
    ----------
    name : str
    sdf : ndarray of shape (n, n)
        True signed distance at the cell centres, metres, positive outside.
    occupancy : ndarray of bool, shape (n, n)
        ``sdf < 0``.
    observations : GridObservations
        What the simulated depth camera measured (noisy SDF, observed mask,
        noise-variance map).
    camera : ndarray of shape (2,)
        Unit viewing direction (from the camera into the scene).
    description : str
    outline : tuple of ndarray, each of shape (k, 2)
        The true outline as closed polylines, metres.
    extent : float
        Workspace side, metres.
    noise_std : float
        Base measurement-noise standard deviation used, metres.
    seed : int
    """

    name: str
    sdf: np.ndarray
    occupancy: np.ndarray
    observations: GridObservations
    camera: np.ndarray
    description: str
    outline: tuple[np.ndarray, ...]
    extent: float
    noise_std: float
    seed: int
    _shape: sh.Shape = field(repr=False)

    @property
    def workspace(self) -> Workspace:
        return self.observations.workspace

    @property
    def n(self) -> int:
        return self.sdf.shape[0]

    @property
    def area(self) -> float:
        """Exact area enclosed by the outline, m²."""
        return sh.loop_areas(self.outline)

    def inside(self, points: np.ndarray) -> np.ndarray:
        """True occupancy at arbitrary points (N, 2) in metres -> bool (N,)."""
        return self._shape.inside(np.asarray(points, dtype=float) / self.extent)

    def signed_distance(self, points: np.ndarray) -> np.ndarray:
        """True signed distance (N,) in metres at arbitrary points (N, 2) in metres."""
        pts = np.asarray(points, dtype=float) / self.extent
        return sh.signed_distance(self._shape, pts) * self.extent


def _check_number(value: object, field_name: str) -> float:
    if (
        isinstance(value, bool)
        or not isinstance(value, numbers.Real)
        or not math.isfinite(float(value))
    ):
        raise ValidationError(field_name, f"must be a finite number, got {value!r}")
    return float(value)


def make_object(
    name: str,
    n: int = 25,
    *,
    seed: int = 0,
    extent: float = DEFAULT_EXTENT,
    noise: float | None = None,
    occlusion: bool = True,
    camera: Sequence[float] | None = None,
) -> BundledObject:
    """Build a bundled object and its simulated depth-camera observations.

    Parameters
    ----------
    name : str
        One of :data:`OBJECT_NAMES` or ``"glyph:<char>"``.
    n : int
        Grid size, ``MIN_N <= n <= MAX_N``; the grid is n×n.
    seed : int
        Seeds ``numpy.random.default_rng`` for dropout and measurement noise.
    extent : float
        Workspace side, metres; origin (0, 0), resolution ``extent/(n-1)``.
    noise : float, optional
        Base noise standard deviation, metres (default
        ``DEFAULT_NOISE_STD · extent / DEFAULT_EXTENT``); object patches and the
        range and grazing factors multiply it, so 0 gives exact measurements.
    occlusion : bool
        False: every cell observed (no occlusion, no dropout; noise unchanged).
    camera : sequence of 2 floats, optional
        Viewing direction, normalised (default: the object's own).

    Raises
    ------
    ValidationError
        ``object`` for an unknown name or glyph, ``object.n``, ``object.seed``,
        ``object.extent``, ``object.noise``, ``object.camera`` for bad values.
    """
    spec = _spec(name)
    if isinstance(n, bool) or not isinstance(n, numbers.Integral) or not MIN_N <= n <= MAX_N:
        raise ValidationError("object.n", f"must be an integer from {MIN_N} to {MAX_N}, got {n!r}")
    n = int(n)
    if isinstance(seed, bool) or not isinstance(seed, numbers.Integral) or seed < 0:
        raise ValidationError("object.seed", f"must be a non-negative integer, got {seed!r}")
    extent = _check_number(extent, "object.extent")
    if extent <= 0:
        raise ValidationError("object.extent", f"must be positive, got {extent}")
    if noise is None:
        noise_std = DEFAULT_NOISE_STD * extent / DEFAULT_EXTENT
    else:
        noise_std = _check_number(noise, "object.noise")
        if noise_std < 0:
            raise ValidationError(
                "object.noise", f"is a standard deviation, must be >= 0, got {noise_std}"
            )
    if camera is None:
        cam = spec.camera
    else:
        try:
            arr = np.asarray(camera, dtype=float)
        except (TypeError, ValueError):
            raise ValidationError("object.camera", "must be a direction [dx, dy]") from None
        norm = float(np.hypot(*arr)) if arr.shape == (2,) and np.all(np.isfinite(arr)) else 0.0
        if norm == 0.0:
            raise ValidationError(
                "object.camera", f"must be a finite non-zero direction [dx, dy], got {camera!r}"
            )
        cam = (float(arr[0] / norm), float(arr[1] / norm))

    shape = _shape(name)
    sdf_unit, occ = _geometry(name, n)
    observations = observe(
        sdf_unit,
        occ,
        shape.raster(),
        extent=extent,
        camera=np.array(cam),
        patches=spec.patches,
        base_std=noise_std,
        occlusion=occlusion,
        rng=np.random.default_rng(int(seed)),
        visible=_visible(name, n, cam) if occlusion else None,
    )
    return BundledObject(
        name=name,
        sdf=sdf_unit * extent,
        occupancy=occ.copy(),
        observations=observations,
        camera=np.array(cam),
        description=spec.description,
        outline=tuple(loop * extent for loop in shape.outline()),
        extent=extent,
        noise_std=noise_std,
        seed=int(seed),
        _shape=shape,
    )
