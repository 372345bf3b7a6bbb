"""Observations of an unknown object and the workspace grid they live on (SPEC §1).

Two forms are accepted:

* :class:`GridObservations` — the paper's form: a signed-distance image on the
  workspace grid, a mask of the cells that were actually measured and a
  measurement-noise variance map (or one scalar).
* :class:`PointObservations` — scattered signed-distance measurements plus an
  explicit :class:`Workspace` used for the centre of mass, torque scale and
  pictures.

Both validate on construction and raise :class:`ValidationError` naming the
field; both reduce to a training set ``(X, y, noise)`` for the GPIS.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from graspbandit.workers.errors import ValidationError

__all__ = ["GridObservations", "PointObservations", "Workspace", "as_finite_array"]


def as_finite_array(
    value: Any, field: str, *, ndim: int | None = None, dtype: type = float
) -> np.ndarray:
    """Convert ``value`` to an array, rejecting ragged input, NaN and ±inf.

    Raises
    ------
    ValidationError
        If ``value`` is ragged, not numeric, has the wrong number of
        dimensions or holds a non-finite entry.
    """
    try:
        arr = np.asarray(value, dtype=dtype)
    except (ValueError, TypeError) as exc:
        raise ValidationError(field, f"must be a rectangular numeric array ({exc})") from None
    if ndim is not None and arr.ndim != ndim:
        raise ValidationError(field, f"must have {ndim} dimension(s), got shape {arr.shape}")
    if dtype is float and not np.all(np.isfinite(arr)):
        bad = int(np.size(arr) - np.count_nonzero(np.isfinite(arr)))
        raise ValidationError(field, f"must be finite; found {bad} NaN or infinite value(s)")
    return arr


@dataclass(frozen=True)
class Workspace:
    """A regular 2-D grid: cell ``(r, c)`` is centred at ``origin + (c, r) * resolution``.

    Attributes
    ----------
    origin : ndarray of shape (2,)
        Centre of cell (0, 0), ``[x0, y0]`` in metres.
    resolution : float
        Cell size ``h`` in metres, > 0.
    size : tuple of int
        ``(rows, cols)``; rows run along y.
    """

    origin: np.ndarray
    resolution: float
    size: tuple[int, int]

    def __post_init__(self) -> None:
        origin = as_finite_array(self.origin, "workspace.origin", ndim=1)
        if origin.shape != (2,):
            raise ValidationError("workspace.origin", f"must be [x0, y0], got shape {origin.shape}")
        res = as_finite_array(self.resolution, "workspace.resolution", ndim=0)
        if float(res) <= 0:
            raise ValidationError("workspace.resolution", f"must be positive, got {float(res)}")
        # The kernel uses l⁴ with l of the order of the cell size: keep its
        # fourth power a normal float, whatever the unit.
        if not 1e-75 <= float(res) <= 1e75:
            raise ValidationError(
                "workspace.resolution",
                f"must lie in [1e-75, 1e75] to be computed with, got {float(res)}",
            )
        try:
            rows, cols = (int(s) for s in self.size)
        except (TypeError, ValueError):
            raise ValidationError("workspace.size", "must be [rows, cols]") from None
        if rows < 2 or cols < 2:
            raise ValidationError("workspace.size", f"needs at least 2x2 cells, got {rows}x{cols}")
        object.__setattr__(self, "origin", origin)
        object.__setattr__(self, "resolution", float(res))
        object.__setattr__(self, "size", (rows, cols))

    @property
    def rows(self) -> int:
        return self.size[0]

    @property
    def cols(self) -> int:
        return self.size[1]

    def cell_centers(self) -> np.ndarray:
        """Centres of all cells, row-major, shape (rows*cols, 2)."""
        ys = self.origin[1] + self.resolution * np.arange(self.rows)
        xs = self.origin[0] + self.resolution * np.arange(self.cols)
        gx, gy = np.meshgrid(xs, ys)  # (rows, cols) each
        return np.stack([gx.ravel(), gy.ravel()], axis=1)

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """``(xmin, xmax, ymin, ymax)`` of the cell centres, metres."""
        x0, y0 = self.origin
        return (
            x0,
            x0 + (self.cols - 1) * self.resolution,
            y0,
            y0 + (self.rows - 1) * self.resolution,
        )

    @property
    def diagonal(self) -> float:
        """Length of the diagonal between the outermost cell centres, metres."""
        xmin, xmax, ymin, ymax = self.extent
        return float(np.hypot(xmax - xmin, ymax - ymin))

    def to_dict(self) -> dict[str, Any]:
        return {
            "origin": self.origin.tolist(),
            "resolution": self.resolution,
            "size": list(self.size),
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Workspace:
        return cls(origin=d["origin"], resolution=d["resolution"], size=tuple(d["size"]))


def _noise_array(noise: Any, shape: tuple[int, ...], field: str) -> np.ndarray:
    arr = as_finite_array(noise, field)
    if arr.ndim == 0:
        arr = np.full(shape, float(arr))
    elif arr.shape != shape:
        raise ValidationError(field, f"must be a scalar or have shape {shape}, got {arr.shape}")
    if np.any(arr < 0):
        raise ValidationError(field, "variances must be non-negative")
    return arr


@dataclass(frozen=True)
class GridObservations:
    """Signed distances measured on the workspace grid (the paper's form).

    Attributes
    ----------
    sdf : ndarray of shape (rows, cols)
        Signed distance, positive outside the object, metres.
    workspace : Workspace
        The grid; its ``size`` equals ``sdf.shape``.
    observed : ndarray of bool, shape (rows, cols)
        Cells that carry a measurement; unobserved cells are dropped from the
        training set (not given huge noise). Default all true.
    noise : ndarray of shape (rows, cols)
        Measurement-noise variances (a scalar is broadcast).
    """

    sdf: np.ndarray
    workspace: Workspace
    observed: np.ndarray
    noise: np.ndarray

    @classmethod
    def create(
        cls, sdf: Any, origin: Any, resolution: Any, observed: Any = None, noise: Any = 0.0
    ) -> GridObservations:
        """Validate raw arrays into grid observations (SPEC §1)."""
        sdf_arr = as_finite_array(sdf, "observations.sdf", ndim=2)
        shape = sdf_arr.shape
        workspace = Workspace(origin=origin, resolution=resolution, size=shape)
        if observed is None:
            obs = np.ones(shape, dtype=bool)
        else:
            try:
                obs_raw = np.asarray(observed)
            except (ValueError, TypeError):
                raise ValidationError(
                    "observations.observed", "must be a rectangular boolean array"
                ) from None
            if obs_raw.shape != shape:
                raise ValidationError(
                    "observations.observed",
                    f"must have the shape of sdf {shape}, got {obs_raw.shape}",
                )
            if obs_raw.dtype != bool and not np.isin(obs_raw, (0, 1)).all():
                raise ValidationError("observations.observed", "must hold booleans (or 0/1)")
            obs = obs_raw.astype(bool)
        noise_arr = _noise_array(noise, shape, "observations.noise")
        if not obs.any():
            raise ValidationError(
                "observations.observed", "no cell is observed: the training set is empty"
            )
        return cls(sdf=sdf_arr, workspace=workspace, observed=obs, noise=noise_arr)

    def training_set(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Observed cells as ``(X (N, 2), y (N,), noise (N,))``, row-major order."""
        mask = self.observed.ravel()
        X = self.workspace.cell_centers()[mask]
        return X, self.sdf.ravel()[mask], self.noise.ravel()[mask]

    def to_dict(self) -> dict[str, Any]:
        return {
            "kind": "grid",
            "sdf": self.sdf.tolist(),
            "origin": self.workspace.origin.tolist(),
            "resolution": self.workspace.resolution,
            "observed": self.observed.tolist(),
            "noise": self.noise.tolist(),
        }


@dataclass(frozen=True)
class PointObservations:
    """Scattered signed-distance measurements plus the workspace grid.

    Attributes
    ----------
    points : ndarray of shape (N, 2)
    values : ndarray of shape (N,)
        Signed distances at ``points``, metres.
    noise : ndarray of shape (N,)
        Measurement-noise variances.
    workspace : Workspace
        Grid used for the centre of mass, the torque scale and pictures.
    """

    points: np.ndarray
    values: np.ndarray
    noise: np.ndarray
    workspace: Workspace

    @classmethod
    def create(
        cls, points: Any, values: Any, workspace: Workspace | dict[str, Any], noise: Any = 0.0
    ) -> PointObservations:
        """Validate raw arrays into point observations (SPEC §1)."""
        pts = as_finite_array(points, "observations.points", ndim=2)
        if pts.shape[1] != 2:
            raise ValidationError("observations.points", f"must have shape (N, 2), got {pts.shape}")
        if pts.shape[0] == 0:
            raise ValidationError("observations.points", "is empty: the training set is empty")
        vals = as_finite_array(values, "observations.values", ndim=1)
        if vals.shape != (pts.shape[0],):
            raise ValidationError(
                "observations.values",
                f"must have one value per point ({pts.shape[0]}), got {vals.shape}",
            )
        noise_arr = _noise_array(noise, (pts.shape[0],), "observations.noise")
        if isinstance(workspace, dict):
            workspace = Workspace.from_dict(workspace)
        return cls(points=pts, values=vals, noise=noise_arr, workspace=workspace)

    def training_set(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(X (N, 2), y (N,), noise (N,))``."""
        return self.points, self.values, self.noise

    def to_dict(self) -> dict[str, Any]:
        return {
            "kind": "points",
            "points": self.points.tolist(),
            "values": self.values.tolist(),
            "noise": self.noise.tolist(),
            "workspace": self.workspace.to_dict(),
        }


Observations = GridObservations | PointObservations
