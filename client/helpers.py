"""Build API inputs from raw sensor data, numpy only (no SciPy, no core import).

* :func:`observations_from_mask` — a binary occupancy image → grid observations
  (a signed-distance image on the workspace grid, SPEC §1).
* :func:`observations_from_points` — a 2-D point cloud of the surface → point
  observations (on-surface zeros plus off-surface points along the normals).
* :func:`random_grasps` — seeded two-finger grasp plans, drawn exactly as the
  server's ``generate`` does.

Frames follow the SPEC: cell ``(r, c)`` of a ``rows×cols`` grid is centred at
``origin + (c·h, r·h)`` — row index = y, so row 0 is the *bottom* row. An image
stored top row first (PNG, camera frames) must be flipped: ``mask[::-1]``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from graspbandit.api import grasps as api_grasps
from graspbandit.api.models import GraspIn, GridObservationsIn, PointObservationsIn, WorkspaceIn

__all__ = [
    "estimate_normals",
    "grasp_array",
    "observations_from_mask",
    "observations_from_points",
    "random_grasps",
    "signed_distance_from_mask",
]

_EDT_CHUNK = 1 << 22  # elements per (rows, cols, cols) block of the second EDT pass


# ------------------------------------------------------------------------ masks
def _edt(features: NDArray[np.bool_]) -> NDArray[np.float64]:
    """Exact Euclidean distance, in cells, from every cell centre to the nearest feature cell.

    Two separable passes: along each column the distance ``g`` to the nearest
    feature in that column (two cumulative scans), then along each row
    ``D²(r, c) = min_c' (c - c')² + g(r, c')²`` by brute force over ``c'``.
    Exact, ``O(rows · cols²)`` time, ``inf`` where there is no feature at all.

    Parameters
    ----------
    features : ndarray of bool, shape (rows, cols)

    Returns
    -------
    ndarray of shape (rows, cols)
    """
    if features.shape[1] > features.shape[0]:
        return _edt(features.T).T  # the brute-force pass is quadratic in cols: keep them few
    rows, cols = features.shape
    r = np.arange(rows, dtype=float)[:, None]
    above = np.maximum.accumulate(np.where(features, r, -np.inf), axis=0)
    below = np.minimum.accumulate(np.where(features, r, np.inf)[::-1], axis=0)[::-1]
    g2 = np.minimum(r - above, below - r) ** 2  # (rows, cols)
    c = np.arange(cols, dtype=float)
    dc2 = (c[:, None] - c[None, :]) ** 2  # (cols, cols'): (c - c')²
    out = np.empty((rows, cols))
    step = max(1, _EDT_CHUNK // (cols * cols))
    for lo in range(0, rows, step):
        block = g2[lo : lo + step, None, :] + dc2[None, :, :]  # (b, cols, cols')
        out[lo : lo + step] = block.min(axis=2)
    return np.sqrt(out)


def _as_mask(mask: ArrayLike, name: str = "mask") -> NDArray[np.bool_]:
    try:
        arr = np.asarray(mask)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a rectangular array ({exc})") from None
    if arr.dtype == object or arr.ndim != 2:
        raise ValueError(f"{name} must be a rectangular 2-D array, got shape {arr.shape}")
    if arr.shape[0] < 2 or arr.shape[1] < 2:
        raise ValueError(f"{name} needs at least 2x2 cells, got {arr.shape[0]}x{arr.shape[1]}")
    if arr.dtype != bool:
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{name} must be finite")
        arr = arr != 0
    return arr


def signed_distance_from_mask(mask: ArrayLike, resolution: float = 1.0) -> NDArray[np.float64]:
    """Signed distance image of a binary occupancy image (positive outside).

    The surface is taken half a cell from the centres of the boundary pixels:
    at an occupied cell ``sdf = -h·(d_free - ½)``, at a free cell
    ``sdf = h·(d_occupied - ½)``, where ``d_free`` (``d_occupied``) is the
    exact Euclidean distance, in cells, from the cell centre to the nearest free
    (occupied) cell centre. So an occupied cell next to a free one reads ``-h/2``,
    its free neighbour ``+h/2``, and the zero level set runs between them. On a
    rasterised smooth shape the result is within about half a cell of the true
    signed distance (tested on disks).

    Parameters
    ----------
    mask : array_like of shape (rows, cols)
        True (non-zero) where the object is; row index = y.
    resolution : float
        Cell size h, metres.

    Returns
    -------
    ndarray of shape (rows, cols)
        Signed distances, metres.

    Raises
    ------
    ValueError
        The mask is not 2-D (at least 2×2), or is all occupied or all free
        (there is no surface).
    """
    occ = _as_mask(mask)
    h = _positive(resolution, "resolution")
    if occ.all() or not occ.any():
        raise ValueError("mask must contain both occupied and free cells (there is no surface)")
    return np.where(occ, -(_edt(~occ) - 0.5), _edt(occ) - 0.5) * h


def observations_from_mask(
    mask: ArrayLike,
    resolution: float,
    origin: Sequence[float] = (0.0, 0.0),
    noise: float | ArrayLike = 0.0,
    observed: ArrayLike | None = None,
) -> GridObservationsIn:
    """Grid observations (SPEC §1) from a binary occupancy image.

    Parameters
    ----------
    mask : array_like of shape (rows, cols)
        True (non-zero) where the object is; cell ``(r, c)`` is centred at
        ``origin + (c, r)·resolution`` (row index = y, row 0 at the bottom).
    resolution : float
        Cell size h, metres.
    origin : (float, float)
        Centre of cell (0, 0), metres.
    noise : float or array_like of shape (rows, cols)
        Measurement-noise variance per cell, m².
    observed : array_like of bool, shape (rows, cols), optional
        Cells that carry a measurement (default all).

    Returns
    -------
    GridObservationsIn
        ``sdf`` from :func:`signed_distance_from_mask`.
    """
    sdf = signed_distance_from_mask(mask, resolution)
    data: dict[str, Any] = {
        "sdf": sdf.tolist(),
        "origin": _point(origin, "origin"),
        "resolution": float(resolution),
    }
    if observed is not None:
        obs = _as_mask(observed, "observed")
        if obs.shape != sdf.shape:
            raise ValueError(f"observed must have the shape of mask {sdf.shape}, got {obs.shape}")
        data["observed"] = obs.tolist()
    noise_arr = np.asarray(noise, dtype=float)
    if noise_arr.ndim == 0:
        data["noise"] = float(noise_arr)
    elif noise_arr.shape == sdf.shape:
        data["noise"] = noise_arr.tolist()
    else:
        raise ValueError(
            f"noise must be a scalar or have the shape of mask {sdf.shape}, got {noise_arr.shape}"
        )
    return GridObservationsIn.model_validate(data)


# ----------------------------------------------------------------- point clouds
def _pairwise(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
    """Euclidean distances (len(a), len(b))."""
    return np.sqrt(((a[:, None, :] - b[None, :, :]) ** 2).sum(-1))


def estimate_normals(points: ArrayLike, neighbours: int = 6) -> NDArray[np.float64]:
    """Outward unit normals of a 2-D surface point cloud.

    Each normal is the direction of least variance of the point and its
    ``neighbours`` nearest neighbours (local PCA), turned to point away from the
    cloud's centroid. The orientation is therefore right for shapes that are
    star-shaped about their centroid; pass measured normals otherwise.

    Parameters
    ----------
    points : array_like of shape (N, 2)
    neighbours : int
        Neighbours per local fit (at least 2).

    Returns
    -------
    ndarray of shape (N, 2)
    """
    pts = _points(points)
    n = len(pts)
    k = min(max(2, int(neighbours)), n - 1)
    dist = _pairwise(pts, pts)
    near = np.argsort(dist, axis=1)[:, : k + 1]  # (N, k+1), the point itself included
    local = pts[near] - pts[near].mean(axis=1, keepdims=True)  # (N, k+1, 2)
    cov = np.einsum("nki,nkj->nij", local, local)  # (N, 2, 2)
    _, vecs = np.linalg.eigh(cov)  # ascending eigenvalues
    normals = vecs[:, :, 0]
    outward = pts - pts.mean(axis=0)
    normals[np.einsum("ni,ni->n", normals, outward) < 0] *= -1.0
    return normals


def observations_from_points(
    points: ArrayLike,
    normals: ArrayLike | None = None,
    *,
    offset: float | None = None,
    noise: float = 0.0,
    off_surface_noise: float | None = None,
    resolution: float | None = None,
    cells: int = 32,
    margin: float = 0.5,
    neighbours: int = 6,
) -> PointObservationsIn:
    """Point observations (SPEC §1) from a 2-D point cloud of the object's surface.

    The method (as for implicit-surface fitting of scans, Carr et al. 2001):

    1. every surface point ``p`` is an observation of value 0;
    2. with its outward unit normal ``n`` (given, or from :func:`estimate_normals`),
       ``p + d·n`` is an observation of value ``+d`` (outside) and ``p - d·n`` one
       of value ``-d`` (inside);
    3. an off-surface point is kept only if ``p`` is still its nearest cloud point
       (otherwise ``±d`` would overstate its distance to the surface — a thin part
       or a tight curve); failing points retry with ``d/2`` and ``d/4``, then are
       dropped;
    4. the workspace grid (used by the server for the centre of mass, torque scale
       and pictures) is the cloud's bounding box padded by ``margin`` times its
       larger side on every side, ``cells`` cells along the larger side (or the
       given ``resolution``), centred on the box.

    Parameters
    ----------
    points : array_like of shape (N, 2)
        Surface points, metres, N ≥ 3.
    normals : array_like of shape (N, 2), optional
        Outward normals (normalised here). Default: estimated.
    offset : float, optional
        ``d``, metres. Default: one workspace cell.
    noise : float
        Measurement-noise variance of the surface points, m².
    off_surface_noise : float, optional
        Variance of the off-surface points (default ``noise``).
    resolution : float, optional
        Workspace cell size, metres (default from ``cells``).
    cells : int
        Workspace cells along the larger side when ``resolution`` is not given.
    margin : float
        Workspace padding on every side, as a fraction of the cloud's larger side.
    neighbours : int
        Neighbours per normal estimate.

    Returns
    -------
    PointObservationsIn
        ``N`` surface observations followed by the kept off-surface ones.
    """
    pts = _points(points)
    if normals is None:
        nrm = estimate_normals(pts, neighbours)
    else:
        nrm = np.asarray(normals, dtype=float)
        if nrm.shape != pts.shape or not np.all(np.isfinite(nrm)):
            raise ValueError(f"normals must be finite with the shape of points {pts.shape}")
        length = np.linalg.norm(nrm, axis=1, keepdims=True)
        if np.any(length == 0):
            raise ValueError("normals must be non-zero")
        nrm = nrm / length
    if margin < 0 or not math.isfinite(margin):
        raise ValueError(f"margin must be >= 0, got {margin}")
    workspace = _workspace_around(pts, resolution, cells, margin)
    d = workspace.resolution if offset is None else _positive(offset, "offset")
    noise = _variance(noise, "noise")
    off_noise = (
        noise if off_surface_noise is None else _variance(off_surface_noise, "off_surface_noise")
    )

    extra_pts, extra_vals = [], []
    for sign in (1.0, -1.0):
        step = np.full(len(pts), d)
        todo = np.arange(len(pts))
        for _ in range(3):
            q = pts[todo] + sign * step[todo, None] * nrm[todo]
            dist = _pairwise(q, pts)
            dist[np.arange(len(todo)), todo] = np.inf  # compare with every *other* point
            ok = dist.min(axis=1) >= step[todo] * (1.0 - 1e-9)
            extra_pts.append(q[ok])
            extra_vals.append(np.full(int(ok.sum()), sign) * step[todo[ok]])
            todo = todo[~ok]
            step[todo] /= 2.0
            if not len(todo):
                break
    all_pts = np.concatenate([pts, *extra_pts])
    values = np.concatenate([np.zeros(len(pts)), *extra_vals])
    noise_out: float | list[float]
    if off_noise == noise:
        noise_out = noise
    else:
        noise_out = [noise] * len(pts) + [off_noise] * (len(all_pts) - len(pts))
    return PointObservationsIn(
        points=all_pts.tolist(), values=values.tolist(), noise=noise_out, workspace=workspace
    )


def _workspace_around(
    pts: NDArray[np.float64], resolution: float | None, cells: int, margin: float
) -> WorkspaceIn:
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    span = hi - lo
    side = float(span.max())
    if side <= 0:
        raise ValueError("points must not all coincide")
    extent = span + 2.0 * margin * side  # (2,) x and y extents of the padded box
    if resolution is None:
        if int(cells) < 2:
            raise ValueError(f"cells must be at least 2, got {cells}")
        h = float(extent.max()) / (int(cells) - 1)
    else:
        h = _positive(resolution, "resolution")
    cols, rows = (np.maximum(2, np.ceil(extent / h - 1e-9).astype(int) + 1)).tolist()
    center = (lo + hi) / 2.0
    origin = center - 0.5 * h * np.array([cols - 1, rows - 1])
    return WorkspaceIn(
        origin=(float(origin[0]), float(origin[1])), resolution=h, size=(int(rows), int(cols))
    )


# ------------------------------------------------------------------ grasp plans
def random_grasps(
    center: Sequence[float],
    radius: float,
    count: int,
    seed: int | np.random.Generator = 0,
    *,
    margin: float = 0.3,
    offset: float = 0.6,
    max_angle: float = math.pi / 6,
) -> list[GraspIn]:
    """Seeded random two-finger grasp plans around an object, as wire models.

    The plans of :func:`graspbandit.api.grasps.random_grasps` (which documents the
    drawing rule and the parameters), so the server's ``generate`` draws the same
    plans for the same centre, radius, count and seed.

    Parameters
    ----------
    center : (float, float)
        Centre of the object, metres (e.g. ``ShapeOut.center_of_mass``).
    radius : float
        Radius R of the disc that holds the object, metres (e.g.
        ``ShapeOut.torque_scale``).
    count : int
    seed : int or numpy.random.Generator, default=0

    Returns
    -------
    list of GraspIn
        ``count`` plans of two lines ``[a, b]`` (a = finger start).
    """
    plans = api_grasps.random_grasps(
        center, radius, count, seed, margin=margin, offset=offset, max_angle=max_angle
    )
    return [GraspIn(lines=p.tolist()) for p in plans]


def grasp_array(grasps: Sequence[GraspIn | Any]) -> NDArray[np.float64]:
    """Grasp plans (wire models or nested lists) as an array of shape (n, m, 2, 2)."""
    return np.array([g.lines if isinstance(g, GraspIn) else g for g in grasps], dtype=float)


# ---------------------------------------------------------------- validation
def _positive(value: Any, name: str) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(v) or v <= 0:
        raise ValueError(f"{name} must be positive and finite, got {value!r}")
    return v


def _variance(value: Any, name: str) -> float:
    v = float(value)
    if not math.isfinite(v) or v < 0:
        raise ValueError(f"{name} is a variance: must be >= 0 and finite, got {value!r}")
    return v


def _point(value: Sequence[float], name: str) -> tuple[float, float]:
    arr = np.asarray(value, dtype=float)
    if arr.shape != (2,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be a finite [x, y], got {value!r}")
    return float(arr[0]), float(arr[1])


def _points(points: ArrayLike) -> NDArray[np.float64]:
    try:
        pts = np.asarray(points, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"points must be an (N, 2) array ({exc})") from None
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise ValueError(f"points must have shape (N, 2), got {pts.shape}")
    if len(pts) < 3:
        raise ValueError(f"points needs at least 3 points, got {len(pts)}")
    if not np.all(np.isfinite(pts)):
        raise ValueError("points must be finite")
    return pts
