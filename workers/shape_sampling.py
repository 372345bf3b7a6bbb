"""The paper's shape-sampling baseline (SPEC §7, paper Eq. 7–8).

Draw whole SDF fields on the workspace grid from the joint GPIS posterior
(rows·cols dimensions), march each line of action through every sampled field
(bilinear interpolation, the SPEC §3 contact rule) and take normals from
central differences of the sampled field. Kept for two reasons: it checks the
grasp-sampling route's expected qualities, and it is the other curve of the
complexity comparison (paper Fig. 9).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from graspbandit.workers.gpis import GPIS
from graspbandit.workers.linalg import PSDFactor, psd_factor
from graspbandit.workers.lines import DEFAULT_LINE_POINTS, discretise_lines
from graspbandit.workers.quality import ferrari_canny

__all__ = ["FieldDistribution", "field_distribution", "march_lines", "shape_route_quality"]


@dataclass(frozen=True)
class FieldDistribution:
    """Joint posterior of the SDF on every workspace cell.

    Attributes
    ----------
    mean : ndarray of shape (rows·cols,)
    factor : PSDFactor
        Factor of the (rows·cols)² posterior covariance.
    size : tuple of int
        ``(rows, cols)``.
    """

    mean: np.ndarray
    factor: PSDFactor
    size: tuple[int, int]

    def sample(self, count: int, rng: np.random.Generator) -> np.ndarray:
        """``count`` fields, shape (count, rows, cols)."""
        z = rng.standard_normal((count, self.factor.rank))
        fields = self.mean + z @ self.factor.factor.T
        return fields.reshape(count, *self.size)


def field_distribution(gpis: GPIS) -> FieldDistribution:
    """Posterior mean and covariance factor of the SDF on the workspace grid."""
    ws = gpis.workspace_
    mean, cov = gpis.predict(ws.cell_centers(), return_cov=True)
    return FieldDistribution(mean=mean, factor=psd_factor(cov), size=ws.size)


def _bilinear(fields: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Bilinear interpolation of ``fields`` (S, rows, cols) at grid coords (P,) → (S, P).

    ``u`` is the fractional column, ``v`` the fractional row; points outside
    the grid are clamped to its border.
    """
    rows, cols = fields.shape[1:]
    u = np.clip(u, 0.0, cols - 1.0)
    v = np.clip(v, 0.0, rows - 1.0)
    c0 = np.minimum(np.floor(u).astype(np.intp), cols - 2)
    r0 = np.minimum(np.floor(v).astype(np.intp), rows - 2)
    du, dv = u - c0, v - r0
    f00 = fields[:, r0, c0]
    f01 = fields[:, r0, c0 + 1]
    f10 = fields[:, r0 + 1, c0]
    f11 = fields[:, r0 + 1, c0 + 1]
    return (1 - dv) * ((1 - du) * f00 + du * f01) + dv * ((1 - du) * f10 + du * f11)


def march_lines(
    fields: np.ndarray, gpis: GPIS, lines: np.ndarray, *, line_points: int = DEFAULT_LINE_POINTS
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Contacts of each line of action in each sampled field.

    Parameters
    ----------
    fields : ndarray of shape (S, rows, cols)
    gpis : GPIS
        Supplies the workspace grid.
    lines : ndarray of shape (n, 2, 2)

    Returns
    -------
    contacts : ndarray of shape (S, n, 2)
    normals : ndarray of shape (S, n, 2)
        Inward unit normals from central differences of the sampled field.
    valid : ndarray of bool, shape (S, n)
    """
    ws = gpis.workspace_
    h = ws.resolution
    S = fields.shape[0]
    pts = discretise_lines(np.asarray(lines, dtype=float), line_points)  # (n, L, 2)
    n, L, _ = pts.shape
    u = ((pts[..., 0] - ws.origin[0]) / h).ravel()
    v = ((pts[..., 1] - ws.origin[1]) / h).ravel()
    f = _bilinear(fields, u, v).reshape(S, n, L)
    # np.gradient: central differences inside, one-sided at the border.
    gy, gx = np.gradient(fields, h, axis=(1, 2))
    neg = f <= 0
    k = np.argmax(neg, axis=-1)
    hit = (f[..., 0] > 0) & np.take_along_axis(neg, k[..., None], -1)[..., 0]
    k = np.where(hit, k, 1)
    f_prev = np.take_along_axis(f, (k - 1)[..., None], -1)[..., 0]
    f_k = np.take_along_axis(f, k[..., None], -1)[..., 0]
    with np.errstate(invalid="ignore", divide="ignore"):
        s = np.where(hit, f_prev / (f_prev - f_k), 0.0)
    a = pts[None, :, 0, :]
    step = ((pts[:, -1] - pts[:, 0]) / (L - 1))[None]
    contact = a + ((k - 1) + s)[..., None] * step  # (S, n, 2)
    cu = (contact[..., 0] - ws.origin[0]) / h
    cv = (contact[..., 1] - ws.origin[1]) / h
    g = np.empty((S, n, 2))
    for j, comp in enumerate((gx, gy)):
        # Interpolate the gradient at the contact of each field separately.
        g[..., j] = _bilinear_per_sample(comp, cu, cv)
    norm = np.hypot(g[..., 0], g[..., 1])
    valid = hit & (norm > 0)
    normals = np.where(valid[..., None], -g / np.where(valid, norm, 1.0)[..., None], 0.0)
    return contact, normals, valid


def _bilinear_per_sample(fields: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Interpolate field s at points (u[s, i], v[s, i]); fields (S, rows, cols), u (S, n)."""
    rows, cols = fields.shape[1:]
    u = np.clip(u, 0.0, cols - 1.0)
    v = np.clip(v, 0.0, rows - 1.0)
    c0 = np.minimum(np.floor(u).astype(np.intp), cols - 2)
    r0 = np.minimum(np.floor(v).astype(np.intp), rows - 2)
    du, dv = u - c0, v - r0
    s = np.arange(fields.shape[0])[:, None]
    return (1 - dv) * ((1 - du) * fields[s, r0, c0] + du * fields[s, r0, c0 + 1]) + dv * (
        (1 - du) * fields[s, r0 + 1, c0] + du * fields[s, r0 + 1, c0 + 1]
    )


def shape_route_quality(
    gpis: GPIS,
    plans: np.ndarray,
    samples: int,
    rng: np.random.Generator,
    *,
    center_of_mass: np.ndarray,
    torque_scale: float,
    friction: float,
    line_points: int = DEFAULT_LINE_POINTS,
    chunk: int = 250,
    field: FieldDistribution | None = None,
) -> np.ndarray:
    """Qualities of every plan in ``samples`` sampled shapes, shape (samples, G).

    Every sampled shape is shared by all plans, as a shape sampler would do.

    Parameters
    ----------
    plans : ndarray of shape (G, m, 2, 2)
    """
    plans = np.asarray(plans, dtype=float)
    G, m = plans.shape[:2]
    field = field or field_distribution(gpis)
    out = np.empty((samples, G))
    for start in range(0, samples, chunk):
        S = min(chunk, samples - start)
        fields = field.sample(S, rng)
        c, n, v = march_lines(fields, gpis, plans.reshape(G * m, 2, 2), line_points=line_points)
        q = ferrari_canny(
            c.reshape(S * G, m, 2),
            n.reshape(S * G, m, 2),
            v.reshape(S * G, m),
            center_of_mass,
            torque_scale,
            friction,
        )
        out[start : start + S] = q.reshape(S, G)
    return out
