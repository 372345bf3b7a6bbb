"""A depth camera in the plane: occlusion, measurement noise, sensor artefacts.

The camera looks along the unit vector ``camera`` (from the camera into the
scene; ``(0, 1)`` is a camera below the workspace looking up +y). Per cell of
the workspace grid (unit coordinates, see :mod:`.shapes`):

* **Occlusion.** Walk from the cell towards the camera. A free cell is observed
  when nothing of the object lies on that ray (it is in front of or beside the
  object); a cell inside the object is observed when the ray leaves the object
  within :data:`SKIN` of the cell and never re-enters (the truncation band of a
  TSDF behind the visible surface). Everything else — the far side of the
  object and its shadow — is unobserved. The outline facing the camera is thus
  constrained from both sides; the far side is left to the GPIS prior.
* **Noise.** The standard deviation is ``base_std`` times three factors: range
  (``1 + RANGE_GAIN·s``, ``s`` from 0 on the camera's side of the workspace to 1
  on the far side), grazing incidence (up to ``1 + EDGE_GAIN`` within
  ``EDGE_BAND`` of the outline where it runs parallel to the viewing
  direction: flying pixels at silhouettes) and the object's :class:`Patch` es
  (the largest ``std_factor`` among the patches holding the cell).
* **Patches** can also drop returns (``dropout``: probability a cell in the
  patch is unobserved, e.g. transparent plastic) or reveal a region the
  occlusion test hides (``visible``: the inside of a ring seen from above).

The measurement is ``sdf + std·z`` with ``z ~ N(0, 1)`` from the given
generator; the generator first draws the dropout uniforms, then the normals,
both for every cell, so the noise of a seeded object does not depend on
``occlusion``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from graspbandit.workers.objects.shapes import OccupancyRaster
from graspbandit.workers.observations import GridObservations

__all__ = [
    "EDGE_BAND",
    "EDGE_GAIN",
    "RANGE_GAIN",
    "SKIN",
    "Patch",
    "noise_factor",
    "observe",
    "occlusion_mask",
    "unit_cell_centers",
]

SKIN = 0.04
"""Depth (unit coordinates, ≈1.2 cm at 0.3 m) seen behind the visible surface."""
RANGE_GAIN = 0.5
EDGE_GAIN = 1.0
EDGE_BAND = 0.03
_MAX_STEP = 0.01  # ray-march step cap (unit coordinates): thinner than any part


@dataclass(frozen=True)
class Patch:
    """A region where the sensor misbehaves (transparent, specular or porous surface).

    Attributes
    ----------
    region : callable
        Unit points (N, 2) -> bool (N,), true in the patch.
    std_factor : float
        Multiplies the base noise standard deviation in the patch (≥ 1).
    dropout : float
        Probability that a cell of the patch is unobserved (lost returns).
    visible : bool
        The patch is seen even where the occlusion test hides it.
    label : str
        What the patch stands for, for pictures and docs.
    """

    region: Callable[[np.ndarray], np.ndarray]
    std_factor: float = 1.0
    dropout: float = 0.0
    visible: bool = False
    label: str = ""


def unit_cell_centers(n: int) -> np.ndarray:
    """Cell centres of the n×n unit workspace, row-major (row = y), shape (n², 2)."""
    ax = np.linspace(0.0, 1.0, n)
    gx, gy = np.meshgrid(ax, ax)
    return np.stack([gx.ravel(), gy.ravel()], axis=1)


def occlusion_mask(
    raster: OccupancyRaster, occupancy: np.ndarray, camera: np.ndarray, skin: float = SKIN
) -> np.ndarray:
    """Cells seen by a camera looking along ``camera`` (unit 2-vector).

    Parameters
    ----------
    raster : OccupancyRaster
        The object's fine occupancy, used along the rays.
    occupancy : ndarray of bool, shape (n, n)
        The object's occupancy at the cell centres (used at the rays' origins).
    camera : ndarray of shape (2,)
        Viewing direction.
    skin : float
        Depth behind the visible surface that is still observed, unit coordinates.

    Returns
    -------
    ndarray of bool, shape (n, n)
    """
    n = occupancy.shape[0]
    h = 1.0 / (n - 1)
    step = min(h / 4.0, _MAX_STEP)
    t = np.arange(int(np.ceil(1.6 / step)) + 1) * step  # covers the traced square's diagonal
    cells = unit_cell_centers(n)
    occ0 = occupancy.ravel()
    observed = np.empty(n * n, dtype=bool)
    chunk = max(1, 2_000_000 // t.size)
    for lo in range(0, n * n, chunk):
        p = cells[lo : lo + chunk]
        rays = p[:, None, :] - t[None, :, None] * camera  # (C, K, 2), towards the camera
        hit = raster.lookup(rays.reshape(-1, 2)).reshape(p.shape[0], t.size)
        hit[:, 0] = occ0[lo : lo + chunk]
        first_out = np.argmin(hit, axis=1)  # the ray always ends outside
        last_in = t.size - 1 - np.argmax(hit[:, ::-1], axis=1)
        clear = ~hit.any(axis=1)
        skin_seen = hit[:, 0] & (last_in < first_out) & (t[first_out] <= skin)
        observed[lo : lo + chunk] = clear | skin_seen
    return observed.reshape(n, n)


def noise_factor(sdf_unit: np.ndarray, camera: np.ndarray, patches: Sequence[Patch]) -> np.ndarray:
    """Multiplier (n, n) of the base noise standard deviation (range, grazing, patches)."""
    n = sdf_unit.shape[0]
    h = 1.0 / (n - 1)
    cells = unit_cell_centers(n)
    depth = cells @ camera
    corners = np.array([[0.0, 0.0], [0.0, 1.0], [1.0, 0.0], [1.0, 1.0]]) @ camera
    s = (depth - corners.min()) / max(float(np.ptp(corners)), 1e-12)
    factor = 1.0 + RANGE_GAIN * s.reshape(n, n)
    gy, gx = np.gradient(sdf_unit, h)
    norm = np.maximum(np.hypot(gx, gy), 1e-12)
    cos = np.abs(gx * camera[0] + gy * camera[1]) / norm
    factor *= 1.0 + EDGE_GAIN * (1.0 - cos) * np.exp(-((sdf_unit / EDGE_BAND) ** 2))
    patch = np.ones(n * n)
    for p in patches:
        patch = np.where(p.region(cells), np.maximum(patch, p.std_factor), patch)
    return factor * patch.reshape(n, n)


def observe(
    sdf_unit: np.ndarray,
    occupancy: np.ndarray,
    raster: OccupancyRaster,
    *,
    extent: float,
    camera: np.ndarray,
    patches: Sequence[Patch],
    base_std: float,
    occlusion: bool,
    rng: np.random.Generator,
    visible: np.ndarray | None = None,
) -> GridObservations:
    """Simulate one depth-camera view of an object as grid observations (SPEC §1).

    Parameters
    ----------
    sdf_unit : ndarray of shape (n, n)
        True signed distance in unit coordinates (metres / ``extent``).
    occupancy : ndarray of bool, shape (n, n)
    raster : OccupancyRaster
    extent : float
        Workspace side, metres; the grid has origin (0, 0), resolution ``extent/(n-1)``.
    camera : ndarray of shape (2,)
        Unit viewing direction.
    patches : sequence of Patch
    base_std : float
        Base measurement-noise standard deviation, metres.
    occlusion : bool
        False: every cell is observed (no occlusion, no dropout).
    rng : numpy.random.Generator
    visible : ndarray of bool, shape (n, n), optional
        A precomputed :func:`occlusion_mask` (it depends on geometry only).
    """
    n = sdf_unit.shape[0]
    cells = unit_cell_centers(n)
    uniform = rng.random((n, n))
    normal = rng.standard_normal((n, n))
    if occlusion:
        observed = occlusion_mask(raster, occupancy, camera) if visible is None else visible.copy()
        for p in patches:
            if p.visible:
                observed |= p.region(cells).reshape(n, n)
        for p in patches:
            if p.dropout > 0.0:
                observed &= ~(p.region(cells).reshape(n, n) & (uniform < p.dropout))
    else:
        observed = np.ones((n, n), dtype=bool)
    std = base_std * noise_factor(sdf_unit, camera, patches)
    sdf = sdf_unit * extent
    return GridObservations.create(
        sdf=sdf + std * normal,
        origin=(0.0, 0.0),
        resolution=extent / (n - 1),
        observed=observed,
        noise=std**2,
    )
