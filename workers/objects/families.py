"""Generated shape families: seeded random objects that nothing was tuned on.

The bundled objects (:mod:`.library`) are the ones the default policy and its
parameters were chosen on; a benchmark of a robot's real calls needs objects
from outside that set. Three families, each drawn from a seed in unit
coordinates (workspace ``[0, 1]²``, object near the centre, its larger side
spanning roughly 35–65 % of the width) and seen through the simulated depth
camera of :mod:`.sensor` from a random direction:

* ``superellipse``: ``|x/a|^p + |y/b|^p = 1`` rotated by a random angle, with
  ``p`` from 0.7 (pinched, concave sides) to 5 (boxy) and aspect ratios up to 3;
* ``star``: a star polygon of 3–8 points, inner-to-outer radius 0.35–0.8,
  every vertex radius jittered by up to 12 %;
* ``discs``: a union of 2–5 discs, each overlapping one drawn before it
  (a connected blob with concave necks).

The camera may also carry one sensor artefact (probability 1/2): a disc-shaped
patch on the object's outline with 2–5× the noise and up to 40 % lost returns
(a specular or transparent spot). :func:`make_family_object` returns a
:class:`~graspbandit.workers.objects.library.BundledObject`, so a generated
object is used exactly like a bundled one.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Callable
from typing import Any

import numpy as np

from graspbandit.workers.errors import ValidationError
from graspbandit.workers.objects import shapes as sh
from graspbandit.workers.objects.library import (
    DEFAULT_EXTENT,
    DEFAULT_NOISE_STD,
    MAX_N,
    MIN_N,
    BundledObject,
)
from graspbandit.workers.objects.sensor import Patch, observe, unit_cell_centers

__all__ = ["FAMILIES", "family_of", "family_shape", "make_family_object"]

FAMILIES: tuple[str, ...] = ("superellipse", "star", "discs")
"""The generated families; object ``i`` of a benchmark is ``FAMILIES[i % 3]``."""

_CENTER = np.array([0.5, 0.5])


Params = dict[str, Any]
"""A member's parameters (unit coordinates), as drawn."""


def _superellipse(rng: np.random.Generator) -> tuple[sh.Shape, Params]:
    p = float(np.exp(rng.uniform(math.log(0.7), math.log(5.0))))
    a = float(rng.uniform(0.13, 0.3))
    b = float(a / rng.uniform(1.0, 3.0))
    b = max(b, 0.06)
    angle = float(rng.uniform(0.0, math.pi))
    c = _CENTER + rng.uniform(-0.04, 0.04, 2)
    cos, sin = math.cos(angle), math.sin(angle)

    def field(q: np.ndarray) -> np.ndarray:
        d = q - c
        x = (cos * d[:, 0] + sin * d[:, 1]) / a
        y = (-sin * d[:, 0] + cos * d[:, 1]) / b
        # The p-norm minus one: sign-correct (only the sign and zero set are used).
        return (np.abs(x) ** p + np.abs(y) ** p) ** (1.0 / p) - 1.0

    params = {"p": p, "a": a, "b": b, "angle": angle, "center": c.tolist()}
    return sh.ImplicitShape(field), params


def _star(rng: np.random.Generator) -> tuple[sh.Shape, Params]:
    k = int(rng.integers(3, 9))
    outer = float(rng.uniform(0.2, 0.3))
    ratio = float(rng.uniform(0.35, 0.8))
    phase = float(rng.uniform(0.0, 2.0 * math.pi))
    theta = phase + np.arange(2 * k) * math.pi / k
    radius = np.where(np.arange(2 * k) % 2 == 0, outer, outer * ratio)
    radius = radius * rng.uniform(0.88, 1.12, 2 * k)
    c = _CENTER + rng.uniform(-0.04, 0.04, 2)
    loop = c + radius[:, None] * np.stack([np.cos(theta), np.sin(theta)], axis=1)
    loop = np.vstack([loop, loop[:1]])
    params = {"points": k, "outer": outer, "ratio": ratio, "center": c.tolist()}
    return sh.PolygonShape(loops=(loop,)), params


def _discs(rng: np.random.Generator) -> tuple[sh.Shape, Params]:
    count = int(rng.integers(2, 6))
    centres = [_CENTER + rng.uniform(-0.05, 0.05, 2)]
    radii = [float(rng.uniform(0.08, 0.16))]
    while len(centres) < count:
        j = int(rng.integers(len(centres)))
        r = float(rng.uniform(0.05, 0.13))
        # Centre at 0.5–0.95 of the two radii from disc j: overlapping, so connected.
        dist = rng.uniform(0.5, 0.95) * (radii[j] + r)
        ang = rng.uniform(0.0, 2.0 * math.pi)
        cand = centres[j] + dist * np.array([math.cos(ang), math.sin(ang)])
        if np.all(np.abs(cand - _CENTER) + r <= 0.33):
            centres.append(cand)
            radii.append(r)
    disc_list = [(tuple(ci), ri) for ci, ri in zip(centres, radii, strict=True)]

    def field(q: np.ndarray) -> np.ndarray:
        return sh.union(*(sh.circle(q, ci, ri) for ci, ri in disc_list))

    params = {"centers": [list(ci) for ci, _ in disc_list], "radii": radii}
    return sh.ImplicitShape(field), params


def _describe(family: str, q: Params) -> str:
    if family == "superellipse":
        return (
            f"superellipse p={q['p']:.2f}, half axes {q['a']:.3f}×{q['b']:.3f}, "
            f"angle {math.degrees(q['angle']):.0f}°"
        )
    if family == "star":
        return (
            f"star polygon, {q['points']} points, outer radius {q['outer']:.3f}, "
            f"inner/outer {q['ratio']:.2f}"
        )
    return f"union of {len(q['radii'])} discs, radii {', '.join(f'{r:.3f}' for r in q['radii'])}"


_BUILDERS: dict[str, Callable[[np.random.Generator], tuple[sh.Shape, Params]]] = {
    "superellipse": _superellipse,
    "star": _star,
    "discs": _discs,
}


def family_of(index: int) -> str:
    """The family of benchmark object ``index`` (round robin over :data:`FAMILIES`)."""
    return FAMILIES[int(index) % len(FAMILIES)]


def _check_seed(seed: object) -> int:
    if isinstance(seed, bool) or not isinstance(seed, numbers.Integral) or seed < 0:
        raise ValidationError("object.seed", f"must be a non-negative integer, got {seed!r}")
    return int(seed)


def _streams(family: str, seed: int) -> tuple[np.random.Generator, np.random.Generator]:
    """Independent generators for the geometry and for the camera (direction, noise)."""
    tag = FAMILIES.index(family)
    geometry, camera = np.random.SeedSequence([seed, tag]).spawn(2)
    return np.random.default_rng(geometry), np.random.default_rng(camera)


def family_shape(family: str, seed: int) -> tuple[sh.Shape, Params]:
    """The shape (unit coordinates) of one seeded member of ``family`` and its parameters.

    Raises
    ------
    ValidationError
        ``object.family`` for an unknown family, ``object.seed`` for a bad seed.
    """
    if family not in _BUILDERS:
        raise ValidationError(
            "object.family", f"unknown family {family!r}; known: {', '.join(FAMILIES)}"
        )
    rng, _ = _streams(family, _check_seed(seed))
    shape, params = _BUILDERS[family](rng)
    shape.outline()  # trace once; raises if the shape reached the tracing border
    return shape, params


def _artefact(shape: sh.Shape, rng: np.random.Generator) -> tuple[Patch, ...]:
    """At most one patch: a disc on the outline with more noise and lost returns."""
    if rng.random() < 0.5:
        return ()
    loop = max(shape.outline(), key=len)
    at = loop[int(rng.integers(len(loop) - 1))]
    r = float(rng.uniform(0.05, 0.1))
    std_factor = float(rng.uniform(2.0, 5.0))
    dropout = float(rng.uniform(0.0, 0.4))
    return (
        Patch(
            lambda p: sh.circle(p, at, r) < 0,
            std_factor=std_factor,
            dropout=dropout,
            label=f"specular spot ×{std_factor:.1f}, {100 * dropout:.0f} % lost",
        ),
    )


def make_family_object(
    family: str,
    seed: int,
    n: int = 25,
    *,
    extent: float = DEFAULT_EXTENT,
    noise: float | None = None,
    occlusion: bool = True,
) -> BundledObject:
    """One generated object and its simulated depth-camera observations.

    Parameters
    ----------
    family : str
        One of :data:`FAMILIES`.
    seed : int
        Non-negative; fixes the geometry, the camera direction, its artefact
        and the measurement noise (independent streams of one ``SeedSequence``).
    n : int, default=25
        Grid size, ``MIN_N <= n <= MAX_N``.
    extent : float, default=DEFAULT_EXTENT
        Workspace side, metres; origin (0, 0), resolution ``extent/(n-1)``.
    noise : float, optional
        Base noise standard deviation, metres (default scales
        ``DEFAULT_NOISE_STD`` with ``extent``, as for bundled objects).
    occlusion : bool, default=True
        False: every cell observed.

    Returns
    -------
    BundledObject
        Named ``"<family>#<seed>"``.
    """
    shape, params = family_shape(family, seed)
    desc = _describe(family, params)
    if isinstance(n, bool) or not isinstance(n, numbers.Integral) or not MIN_N <= n <= MAX_N:
        raise ValidationError("object.n", f"must be an integer from {MIN_N} to {MAX_N}, got {n!r}")
    n = int(n)
    if not math.isfinite(extent) or extent <= 0:
        raise ValidationError("object.extent", f"must be positive, got {extent}")
    noise_std = DEFAULT_NOISE_STD * extent / DEFAULT_EXTENT if noise is None else float(noise)
    if not math.isfinite(noise_std) or noise_std < 0:
        raise ValidationError("object.noise", f"must be a finite value >= 0, got {noise}")
    _, cam_rng = _streams(family, int(seed))
    ang = cam_rng.uniform(0.0, 2.0 * math.pi)
    camera = np.array([math.cos(ang), math.sin(ang)])
    patches = _artefact(shape, cam_rng)
    sdf_unit = sh.signed_distance(shape, unit_cell_centers(n)).reshape(n, n)
    occ = sdf_unit < 0
    observations = observe(
        sdf_unit,
        occ,
        shape.raster(),
        extent=extent,
        camera=camera,
        patches=patches,
        base_std=noise_std,
        occlusion=occlusion,
        rng=cam_rng,
    )
    artefact = f"; {patches[0].label}" if patches else ""
    return BundledObject(
        name=f"{family}#{int(seed)}",
        sdf=sdf_unit * extent,
        occupancy=occ,
        observations=observations,
        camera=camera,
        description=f"{desc}; camera at {math.degrees(ang):.0f}°{artefact}",
        outline=tuple(loop * extent for loop in shape.outline()),
        extent=extent,
        noise_std=noise_std,
        seed=int(seed),
        _shape=shape,
    )
