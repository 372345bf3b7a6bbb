"""Prior means of the GPIS (SPEC §2): ``zero``, ``constant`` and ``radial``."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from graspbandit.workers.errors import ValidationError

__all__ = ["MEAN_KINDS", "PriorMean", "estimate_radial"]

MEAN_KINDS = ("zero", "constant", "radial")


@dataclass(frozen=True)
class PriorMean:
    """A prior mean ``m(x)``; parameters left ``None`` are estimated or fitted.

    Attributes
    ----------
    kind : {"zero", "constant", "radial"}
    value : float or None
        The constant of ``constant`` (fitted by marginal likelihood if None).
    center : ndarray of shape (2,) or None
        Centre of ``radial``: ``m(x) = |x - center| - radius``.
    radius : float or None
    """

    kind: str = "radial"
    value: float | None = None
    center: np.ndarray | None = None
    radius: float | None = None

    def __post_init__(self) -> None:
        if self.kind not in MEAN_KINDS:
            raise ValidationError(
                "gp.mean.kind", f"must be one of {list(MEAN_KINDS)}, got {self.kind!r}"
            )
        if self.value is not None and not np.isfinite(self.value):
            raise ValidationError("gp.mean.value", "must be finite")
        if self.center is not None:
            c = np.asarray(self.center, dtype=float)
            if c.shape != (2,) or not np.all(np.isfinite(c)):
                raise ValidationError("gp.mean.center", "must be a finite [x, y]")
            object.__setattr__(self, "center", c)
        if self.radius is not None and not np.isfinite(self.radius):
            raise ValidationError("gp.mean.radius", "must be finite")

    @property
    def is_complete(self) -> bool:
        """True when every parameter of this kind is set."""
        if self.kind == "constant":
            return self.value is not None
        if self.kind == "radial":
            return self.center is not None and self.radius is not None
        return True

    def __call__(self, X: np.ndarray) -> np.ndarray:
        """``m(X)`` for X of shape (n, 2); returns (n,)."""
        if self.kind == "zero":
            return np.zeros(X.shape[0])
        if self.kind == "constant":
            return np.full(X.shape[0], float(self.value))
        return np.linalg.norm(X - self.center, axis=1) - self.radius

    def gradient(self, X: np.ndarray) -> np.ndarray:
        """``∇m(X)`` for X of shape (n, 2); returns (n, 2) (0 at the radial centre)."""
        if self.kind != "radial":
            return np.zeros_like(X, dtype=float)
        d = X - self.center
        r = np.linalg.norm(d, axis=1, keepdims=True)
        with np.errstate(invalid="ignore", divide="ignore"):
            g = np.where(r > 0, d / r, 0.0)
        return g

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"kind": self.kind}
        if self.kind == "constant":
            out["value"] = self.value
        if self.kind == "radial":
            out["center"] = None if self.center is None else self.center.tolist()
            out["radius"] = self.radius
        return out

    @classmethod
    def from_dict(cls, d: dict[str, Any] | str | PriorMean | None) -> PriorMean:
        if d is None:
            return cls()
        if isinstance(d, PriorMean):
            return d
        if isinstance(d, str):
            return cls(kind=d)
        unknown = set(d) - {"kind", "value", "center", "radius"}
        if unknown:
            raise ValidationError("gp.mean", f"unknown parameter(s) {sorted(unknown)}")
        return cls(
            kind=d.get("kind", "radial"),
            value=d.get("value"),
            center=d.get("center"),
            radius=d.get("radius"),
        )


def estimate_radial(
    X: np.ndarray, y: np.ndarray, center: np.ndarray | None = None
) -> tuple[np.ndarray, float]:
    """SPEC §2 estimate of the radial mean from the training set.

    ``center`` (unless given) is the mean of the points with negative value
    (all points if none); ``radius`` is the median of ``|x_i - center| - y_i``
    about that centre, the given one included.

    Parameters
    ----------
    X : ndarray of shape (N, 2)
    y : ndarray of shape (N,)
    center : ndarray of shape (2,), optional
    """
    if center is None:
        inside = y < 0
        center = X[inside].mean(axis=0) if inside.any() else X.mean(axis=0)
    center = np.asarray(center, dtype=float)
    radius = float(np.median(np.linalg.norm(X - center, axis=1) - y))
    return center, radius
