"""Line-of-action distributions p(g | Γ) and the contact sampler (SPEC §3).

For each line of action the GPIS posterior over the values ``f`` (L,) and the
gradients ``g`` (L, 2) at its ``L`` points is exactly Gaussian. Sampling all
3L dimensions and applying the contact rule is the reference route
(:func:`sample_contacts_joint`). The fast route (:func:`sample_contacts`) is
exact too, and cheaper:

1. draw the values ``f = μ_f + A z`` with ``z ~ N(0, I_r)``, where
   ``Σ_ff = A Aᵀ`` is the eigen factor truncated to the ``r`` eigenvalues above
   ``rank_rtol · λ_max`` (a smooth GP along a short line is numerically low
   rank, so ``r`` is often well below L — fewer normals, smaller products);
2. find the first crossing ``k`` and the fraction ``s`` (SPEC §3 rule);
3. draw the contact gradient ``(1-s) g_{k-1} + s g_k`` from its Gaussian
   conditional given ``f``: mean ``μ_g + G z`` with ``G = Σ_gf A⁺ᵀ``,
   covariance built from the blocks of ``Σ_gg - G Gᵀ`` at ``k-1`` and ``k``.

Because ``k`` and ``s`` depend on ``f`` only, step 3 is the exact conditional,
so the pair (contact, normal) has the distribution the SPEC defines.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from graspbandit.workers.anchor_tables import anchor_posterior, anchored_tables
from graspbandit.workers.anchors import DEFAULT_ANCHOR_RTOL, anchor_count, line_model
from graspbandit.workers.errors import ValidationError
from graspbandit.workers.gpis import GPIS
from graspbandit.workers.kernel import (
    se_gradient_cross,
    se_gradient_gradient_prior,
    se_gradient_value_prior,
    se_joint_prior,
    se_kernel,
    se_value_gradient_cross,
)
from graspbandit.workers.linalg import psd_factor
from graspbandit.workers.lowrank import PosteriorBasis

__all__ = [
    "DEFAULT_LINE_POINTS",
    "LineDistributions",
    "apply_contact_rule",
    "build_line_distributions",
    "discretise_lines",
    "sample_contacts",
    "sample_contacts_joint",
]

DEFAULT_LINE_POINTS = 50

log = logging.getLogger(__name__)


def discretise_lines(lines: np.ndarray, line_points: int) -> np.ndarray:
    """Evenly spaced points ``p_k = a + k/(L-1)(b - a)`` on each line.

    Parameters
    ----------
    lines : ndarray of shape (n, 2, 2)
        Start ``a`` and end ``b`` of each line of action.

    Returns
    -------
    ndarray of shape (n, L, 2)
    """
    if line_points < 2:
        raise ValidationError("line_points", f"must be at least 2, got {line_points}")
    t = np.linspace(0.0, 1.0, line_points)[None, :, None]
    a, b = lines[:, None, 0, :], lines[:, None, 1, :]
    return a + t * (b - a)


@dataclass
class LineDistributions:
    """Pre-computed sampling factors for a stack of lines of action.

    The gradient tables are stored per *segment* ``(k-1, k)``, k = 1..L-1, so
    the conditional step reads one contiguous record per crossing.

    Attributes
    ----------
    points : ndarray of shape (n, L, 2)
    mean_f : ndarray of shape (n, L)
        Posterior mean of the SDF values.
    factor : ndarray of shape (n, r, L)
        Transposed value factor ``Aᵀ`` (zero rows beyond each line's rank).
    seg_mean : ndarray of shape (n, L-1, 4)
        Posterior gradient means ``[g_{k-1}, g_k]`` (x, y each).
    seg_gain : ndarray of shape (n, L-1, 4, r)
        Rows of ``G`` for ``[g_{k-1}, g_k]``: the conditional mean shift per unit of ``z``.
    seg_cov : ndarray of shape (n, L-1, 3, 3)
        Entries ``(xx, xy, yy)`` of ``Cov((1-s) g_{k-1} + s g_k | f)`` as linear
        combinations of ``((1-s)², s(1-s), s²)``.
    seg_ok : ndarray of bool, shape (n, L-1)
        Segments whose tables were built (those that can hold the first crossing).
    rank : ndarray of int, shape (n,)
    """

    points: np.ndarray
    mean_f: np.ndarray
    factor: np.ndarray
    seg_mean: np.ndarray
    seg_gain: np.ndarray
    seg_cov: np.ndarray
    seg_ok: np.ndarray
    rank: np.ndarray

    @property
    def line_points(self) -> int:
        return self.points.shape[1]

    @property
    def max_rank(self) -> int:
        return self.factor.shape[1]

    def __len__(self) -> int:
        return self.points.shape[0]

    def take(self, idx: np.ndarray) -> LineDistributions:
        """The distributions of lines ``idx`` (a copy)."""
        return LineDistributions(*(getattr(self, f)[idx] for f in _FIELDS))

    @staticmethod
    def concatenate(parts: list[LineDistributions]) -> LineDistributions:
        """Stack several sets, zero-padding their ranks to the largest."""
        r = max(p.max_rank for p in parts)
        padded = [_pad_rank(p, r) for p in parts]
        return LineDistributions(
            *(np.concatenate([getattr(p, f) for p in padded]) for f in _FIELDS)
        )

    @property
    def nbytes(self) -> int:
        return sum(getattr(self, f).nbytes for f in _FIELDS)


_FIELDS = ("points", "mean_f", "factor", "seg_mean", "seg_gain", "seg_cov", "seg_ok", "rank")


def _pad_rank(d: LineDistributions, r: int) -> LineDistributions:
    extra = r - d.max_rank
    if extra == 0:
        return d
    return LineDistributions(
        points=d.points,
        mean_f=d.mean_f,
        factor=np.pad(d.factor, ((0, 0), (0, extra), (0, 0))),
        seg_mean=d.seg_mean,
        seg_gain=np.pad(d.seg_gain, ((0, 0), (0, 0), (0, 0), (0, extra))),
        seg_cov=d.seg_cov,
        seg_ok=d.seg_ok,
        rank=d.rank,
    )


def line_joint_posterior(
    gpis: GPIS,
    points: np.ndarray,
    setup: str = "exact",
    anchor_rtol: float = DEFAULT_ANCHOR_RTOL,
) -> tuple[np.ndarray, np.ndarray]:
    """Joint posterior ``[f, ∂xf, ∂yf]`` on many lines at once, batching the solve.

    With ``setup="lowrank"`` it is the joint distribution the low-rank route
    samples from (the T-image of the anchors', ``anchors.line_model``), to
    compare with the exact one.

    Parameters
    ----------
    points : ndarray of shape (n, L, 2)

    Returns
    -------
    mean : ndarray of shape (n, 3L)
    cov : ndarray of shape (n, 3L, 3L)
    """
    p = gpis.params_
    n, L, _ = points.shape
    if setup == "lowrank":
        return _lowrank_joint(gpis, points, anchor_rtol)
    flat = points.reshape(n * L, 2)
    b = gpis.basis("exact")
    cross = se_value_gradient_cross(flat, b.points, p.variance, p.lengthscale)
    # (3, n·L, N) → (n, 3L, N): values, x-derivatives, y-derivatives per line.
    cross = cross.reshape(3, n, L, -1).transpose(1, 0, 2, 3).reshape(n, 3 * L, -1)
    prior_mean = np.concatenate(
        [p.mean(flat).reshape(n, 1, L), p.mean.gradient(flat).reshape(n, L, 2).transpose(0, 2, 1)],
        axis=1,
    ).reshape(n, 3 * L)
    mean = prior_mean + cross @ b.alpha
    # One triangular solve for every line's columns: a BLAS-3 call, not n small ones.
    V = b.whiten(cross.reshape(n * 3 * L, -1).T)  # (r, n·3L)
    V = V.reshape(V.shape[0], n, 3 * L).transpose(1, 0, 2)  # (n, r, 3L)
    prior = np.stack([se_joint_prior(points[i], p.variance, p.lengthscale) for i in range(n)])
    cov = prior - np.matmul(V.transpose(0, 2, 1), V)
    return mean, cov


def _lowrank_joint(
    gpis: GPIS, points: np.ndarray, anchor_rtol: float
) -> tuple[np.ndarray, np.ndarray]:
    n, L, _ = points.shape
    basis = gpis.line_basis()
    lengths = np.linalg.norm(points[:, -1] - points[:, 0], axis=1) / gpis.params_.lengthscale
    mean = np.empty((n, 3 * L))
    cov = np.empty((n, 3 * L, 3 * L))
    for i in range(n):
        m = anchor_count(float(lengths[i]), L, anchor_rtol)
        if m >= L:
            mean[i : i + 1], cov[i : i + 1] = line_joint_posterior(gpis, points[i : i + 1])
            continue
        mf, mg, S, u, length = anchor_posterior(gpis, basis, points[i : i + 1], m)
        T = line_model(L, m, float(length[0]), u[0])
        mean[i] = np.concatenate([mf[0], mg[0, :, 0], mg[0, :, 1]])
        cov[i] = T @ S[0] @ T.T
    return mean, cov


#: Anchored chunks hold this many times ``chunk`` lines: their working set is
#: 2m columns of M per line, not 3L of N, and larger batches whiten faster.
ANCHORED_CHUNK_FACTOR = 4

#: Default of ``crossing_sigmas``: segments whose crossing needs an 8σ event are skipped.
DEFAULT_CROSSING_SIGMAS = 8.0


def build_line_distributions(
    gpis: GPIS,
    lines: np.ndarray,
    *,
    line_points: int = DEFAULT_LINE_POINTS,
    rank_rtol: float = 1e-10,
    crossing_sigmas: float = DEFAULT_CROSSING_SIGMAS,
    chunk: int = 32,
    setup: str | None = None,
    anchor_rtol: float = DEFAULT_ANCHOR_RTOL,
) -> LineDistributions:
    """Pre-compute the sampling factors of each line of action.

    Parameters
    ----------
    gpis : GPIS
        A fitted GPIS.
    lines : ndarray of shape (n, 2, 2)
        Lines of action ``[a, b]``.
    line_points : int
        ``L``, points per line (SPEC §3).
    rank_rtol : float
        Eigenvalues of ``Σ_ff`` below ``rank_rtol · λ_max`` are treated as zero.
    crossing_sigmas : float
        Gradient tables are built only for segments ``(k-1, k)`` that can hold
        the first crossing: ``μ_{k-1} > -c·σ_{k-1}`` and ``μ_k < c·σ_k``. Any
        other segment needs an event rarer than ``Φ(-c)`` (6e-16 at c = 8); a
        draw that lands there anyway is counted as no contact. ``inf`` builds
        every segment.
    chunk : int
        Lines per batched solve (bounds memory at ``chunk · 3L · N`` floats);
        ``ANCHORED_CHUNK_FACTOR`` times as many on the anchored route (2m · M each).
    setup : {"lowrank", "exact"} or None
        Route (SPEC §3): ``exact`` predicts every line point from the exact
        basis; ``lowrank`` predicts ``m`` Chebyshev anchors per line
        (:mod:`graspbandit.workers.anchors`) from the GPIS's low-rank basis.
        Default: the GPIS's own ``setup``.
    anchor_rtol : float
        Prior residual variance of the anchor model allowed (``lowrank`` only).
    """
    route = gpis.setup if setup is None else setup
    basis = gpis.line_basis() if route == "lowrank" else gpis.basis(route)
    lines = np.asarray(lines, dtype=float)
    points = discretise_lines(lines, line_points)
    if route == "exact":
        parts = [
            _build_chunk(gpis, basis, points[i : i + chunk], rank_rtol, crossing_sigmas)
            for i in range(0, points.shape[0], chunk)
        ]
        return LineDistributions.concatenate(parts)
    # Each line's anchor count depends on its own length only, so its tables do
    # not depend on which lines shared its chunk.
    lengths = np.linalg.norm(lines[:, 1] - lines[:, 0], axis=1) / gpis.params_.lengthscale
    counts = np.array([anchor_count(x, line_points, anchor_rtol) for x in lengths.tolist()])
    parts, order = [], []
    for m in np.unique(counts).tolist():
        idx = np.nonzero(counts == m)[0]
        step = chunk if m >= line_points else ANCHORED_CHUNK_FACTOR * chunk
        for i in range(0, idx.size, step):
            sel = idx[i : i + step]
            if m >= line_points:
                parts.append(_build_chunk(gpis, basis, points[sel], rank_rtol, crossing_sigmas))
            else:
                tables = anchored_tables(gpis, basis, points[sel], m, rank_rtol, crossing_sigmas)
                parts.append(LineDistributions(**tables))
            order.append(sel)
    dist = LineDistributions.concatenate(parts)
    inverse = np.empty(lines.shape[0], dtype=np.intp)
    inverse[np.concatenate(order)] = np.arange(lines.shape[0])
    return dist.take(inverse)


def _build_chunk(
    gpis: GPIS,
    basis: PosteriorBasis,
    points: np.ndarray,
    rank_rtol: float,
    crossing_sigmas: float,
) -> LineDistributions:
    """Two passes over one chunk: the values on every point, the gradients only where needed.

    The triangular solve against the training factor dominates set-up; solving
    for L value columns plus 2 columns per *needed* gradient point, instead of
    3L, is what makes set-up cheap.
    """
    p = gpis.params_
    s2, ell = p.variance, p.lengthscale
    X = basis.points
    n, L, _ = points.shape
    flat = points.reshape(n * L, 2)
    # Pass 1: values.
    Kf = se_kernel(flat, X, s2, ell)  # (n·L, N)
    # Row-wise dot products (einsum), not one GEMV over the chunk: BLAS blocks
    # depend on the row count, and a line's draws must not depend on which
    # other lines shared its chunk (retries replay bit for bit on any worker).
    mean_f = (p.mean(flat) + np.einsum("ij,j->i", Kf, basis.alpha)).reshape(n, L)
    Vf = basis.whiten(Kf.T)  # (R, n·L)
    Vf = np.ascontiguousarray(Vf.reshape(-1, n, L).transpose(1, 0, 2))  # (n, R, L)
    d = points[:, :, None, :] - points[:, None, :, :]
    prior_ff = s2 * np.exp(-0.5 * np.einsum("nijk,nijk->nij", d, d) / ell**2)
    S_ff = prior_ff - np.matmul(Vf.transpose(0, 2, 1), Vf)  # (n, L, L)
    sd = np.sqrt(np.maximum(np.einsum("nii->ni", S_ff), 0.0))
    seg_ok = (mean_f[:, :-1] > -crossing_sigmas * sd[:, :-1]) & (
        mean_f[:, 1:] < crossing_sigmas * sd[:, 1:]
    )  # (n, L-1)
    need = np.zeros((n, L), dtype=bool)
    need[:, :-1] |= seg_ok
    need[:, 1:] |= seg_ok
    # Pass 2: gradients at the needed points of every line, in one solve.
    li, ki = np.nonzero(need)  # row-major: each line's points are contiguous
    G_pts = points[li, ki]  # (M, 2)
    M = G_pts.shape[0]
    if M:
        Kg = se_gradient_cross(G_pts, X, s2, ell).reshape(2 * M, -1)  # x rows, then y rows
        mean_g_sel = (
            p.mean.gradient(G_pts) + np.einsum("ij,j->i", Kg, basis.alpha).reshape(2, M).T
        )  # (M, 2)
        Vg = basis.whiten(Kg.T)  # (R, 2M)
    starts = np.searchsorted(li, np.arange(n + 1))
    factors, ranks = [], []
    eig = []
    for i in range(n):
        F = psd_factor(S_ff[i], prefer_eigen=True, eig_rtol=rank_rtol)
        eig.append(F)
        factors.append(F.factor.T)
        ranks.append(F.rank)
    r = max(ranks)
    factor = np.zeros((n, r, L))
    seg_gain = np.zeros((n, L - 1, 4, r))
    seg_cov = np.zeros((n, L - 1, 3, 3))
    seg_mean = np.zeros((n, L - 1, 4))
    for i in range(n):
        factor[i, : ranks[i]] = factors[i]
        lo, hi = starts[i], starts[i + 1]
        m = hi - lo
        if m == 0:
            continue
        cols = np.concatenate([np.arange(lo, hi), M + np.arange(lo, hi)])
        Vg_i = Vg[:, cols]  # (R, 2m)
        pts_i = G_pts[lo:hi]
        prior_gf = se_gradient_value_prior(pts_i, points[i], s2, ell).reshape(2 * m, L)
        S_gf = prior_gf - Vg_i.T @ Vf[i]  # (2m, L)
        S_gg = se_gradient_gradient_prior(pts_i, s2, ell) - Vg_i.T @ Vg_i  # (2m, 2m)
        F = eig[i]
        # G = Σ_gf A⁺ᵀ; with A = V Λ^½, A⁺ᵀ = V Λ^-½.
        G = (S_gf @ F.eigvecs) / np.sqrt(F.eigvals)  # (2m, r_i)
        C = S_gg - G @ G.T  # conditional gradient covariance at the needed points
        pos = np.full(L, -1)
        pos[ki[lo:hi]] = np.arange(m)
        segs = np.nonzero(seg_ok[i])[0]  # segment j joins points j and j+1
        j0, j1 = pos[segs], pos[segs + 1]
        ri = ranks[i]
        seg_gain[i, segs, 0, :ri] = G[j0]
        seg_gain[i, segs, 1, :ri] = G[m + j0]
        seg_gain[i, segs, 2, :ri] = G[j1]
        seg_gain[i, segs, 3, :ri] = G[m + j1]
        mg = mean_g_sel[lo:hi]
        seg_mean[i, segs] = np.concatenate([mg[j0], mg[j1]], axis=1)
        # Var of (1-s) g_{k-1} + s g_k, entry (a, b):
        #   (1-s)² C[a_{k-1}, b_{k-1}] + s(1-s) (C[a_{k-1}, b_k] + C[a_k, b_{k-1}]) + s² C[a_k, b_k]
        for e, (a, b) in enumerate(((0, 0), (0, 1), (1, 1))):
            ia0, ia1, ib0, ib1 = a * m + j0, a * m + j1, b * m + j0, b * m + j1
            seg_cov[i, segs, e, 0] = C[ia0, ib0]
            seg_cov[i, segs, e, 1] = C[ia0, ib1] + C[ia1, ib0]
            seg_cov[i, segs, e, 2] = C[ia1, ib1]
    return LineDistributions(
        points=points,
        mean_f=mean_f,
        factor=factor,
        seg_mean=seg_mean,
        seg_gain=seg_gain,
        seg_cov=seg_cov,
        seg_ok=seg_ok,
        rank=np.asarray(ranks),
    )


def apply_contact_rule(
    points: np.ndarray, f: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The SPEC §3 first-crossing rule.

    Parameters
    ----------
    points : ndarray of shape (..., L, 2)
        Broadcastable against ``f``'s leading dimensions.
    f : ndarray of shape (..., L)
        Sampled SDF values along each line.

    Returns
    -------
    hit : ndarray of bool, shape (...)
        ``f_0 > 0`` and some ``f_k ≤ 0``.
    k : ndarray of int, shape (...)
        First index with ``f_k ≤ 0`` (1 where there is no hit, to keep indexing valid).
    s : ndarray of shape (...)
        ``f_{k-1} / (f_{k-1} - f_k)`` (0 where no hit).
    contact : ndarray of shape (..., 2)
    """
    neg = f <= 0
    k = np.argmax(neg, axis=-1)
    hit = (f[..., 0] > 0) & np.take_along_axis(neg, k[..., None], axis=-1)[..., 0]
    k = np.where(hit, k, 1)
    f_prev = np.take_along_axis(f, (k - 1)[..., None], axis=-1)[..., 0]
    f_k = np.take_along_axis(f, k[..., None], axis=-1)[..., 0]
    with np.errstate(invalid="ignore", divide="ignore"):
        s = np.where(hit, f_prev / (f_prev - f_k), 0.0)
    pts = np.broadcast_to(points, (*f.shape, 2))
    p_prev = np.take_along_axis(pts, (k - 1)[..., None, None], axis=-2)[..., 0, :]
    p_k = np.take_along_axis(pts, k[..., None, None], axis=-2)[..., 0, :]
    contact = p_prev + s[..., None] * (p_k - p_prev)
    return hit, k, s, contact


def _inward_normals(g: np.ndarray, hit: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    norm = np.hypot(g[..., 0], g[..., 1])
    valid = hit & (norm > 0)
    with np.errstate(invalid="ignore", divide="ignore"):
        n = -g / np.where(valid, norm, 1.0)[..., None]
    return np.where(valid[..., None], n, 0.0), valid


def sample_contacts(
    dist: LineDistributions, count: int, rng: np.random.Generator, rows: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Draw ``count`` contacts on every line of ``dist`` (exact conditional route).

    Parameters
    ----------
    dist : LineDistributions
    count : int
        Samples per line.
    rng : numpy.random.Generator
    rows : ndarray of int, shape (n,), optional
        Lines of ``dist`` to sample (default: all of them, n = len(dist)).

    Returns
    -------
    contacts : ndarray of shape (n, count, 2)
    normals : ndarray of shape (n, count, 2)
        Inward unit normals ``-g/|g|`` (0 where there is no contact).
    valid : ndarray of bool, shape (n, count)
    """
    all_rows = np.arange(dist.factor.shape[0]) if rows is None else np.asarray(rows, np.intp)
    # Layout (line, point, sample): the product A (L, r) @ z (r, B) is one
    # well-shaped GEMM per line, several times faster than z (B, r) @ Aᵀ here.
    # The draw's width is the largest rank among the requested lines, not the
    # cache's padding, so the same request and seed give the same samples in
    # any worker, whatever else it has cached.
    r = int(dist.rank[all_rows].max()) if all_rows.size else 1
    factor_t = dist.factor[all_rows, :r].transpose(0, 2, 1)  # (n, L, r)
    n, L, _ = factor_t.shape
    z = rng.standard_normal((n, r, count))
    f = np.matmul(factor_t, z)
    f += dist.mean_f[all_rows][:, :, None]
    hit, k, s = _first_crossing(f)
    z = np.ascontiguousarray(z.transpose(0, 2, 1))  # (n, B, r) for the gradient step
    a = dist.points[all_rows, 0][:, None, :]
    step = ((dist.points[all_rows, -1] - dist.points[all_rows, 0]) / (L - 1))[:, None, :]
    contact = a + ((k - 1) + s)[..., None] * step
    # Dense over every (line, sample): most lines hit, and skipping the
    # compaction saves more than the wasted work on misses costs.
    seg = (all_rows[:, None] * (L - 1) + (k - 1)).ravel()  # (n·B,)
    w1 = s.ravel()
    w0 = 1.0 - w1
    gain = dist.seg_gain.reshape(-1, 4, dist.seg_gain.shape[-1])[seg, :, :r]  # (n·B, 4, r)
    gz = np.einsum("hjr,hr->hj", gain, z.reshape(n * count, r))
    gz += dist.seg_mean.reshape(-1, 4)[seg]
    mean = w0[:, None] * gz[:, :2] + w1[:, None] * gz[:, 2:]
    weights = np.stack([w0 * w0, w0 * w1, w1 * w1], axis=1)  # (n·B, 3)
    cov = np.einsum("hew,hw->he", dist.seg_cov.reshape(-1, 3, 3)[seg], weights)
    g = (mean + _sample_2x2(cov, rng)).reshape(n, count, 2)
    built = dist.seg_ok.reshape(-1)[seg].reshape(n, count)
    stray = hit & ~built
    if stray.any():  # an event rarer than Φ(-crossing_sigmas): see build_line_distributions
        log.warning(
            "%d contact(s) fell on segments without tables; counted as no contact", int(stray.sum())
        )
        hit = hit & built
    normals, valid = _inward_normals(g, hit)
    return contact, normals, valid


def _first_crossing(f: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(hit, k, s)`` of the SPEC §3 rule for f of shape (n, L, B); results (n, B)."""
    n, L, B = f.shape
    k = np.argmax(f <= 0, axis=1)  # (n, B)
    base = np.arange(n)[:, None] * (L * B) + np.arange(B)[None, :]
    flat = f.ravel()
    fk = flat[base + k * B]
    hit = (f[:, 0, :] > 0) & (fk <= 0)
    k = np.where(hit, k, 1)
    f_prev = np.where(hit, flat[base + (k - 1) * B], 0.0)
    fk = np.where(hit, fk, -1.0)
    return hit, k, f_prev / (f_prev - fk)


def _sample_2x2(cov: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """One draw from N(0, C) per row of ``cov`` (h, 3) = entries (xx, xy, yy) of C."""
    # Closed-form Cholesky; tiny negative pivots from rounding are clipped to 0.
    a = np.sqrt(np.maximum(cov[:, 0], 0.0))
    safe = np.where(a > 0, a, 1.0)
    b = np.where(a > 0, cov[:, 1] / safe, 0.0)
    d = np.sqrt(np.maximum(cov[:, 2] - b * b, 0.0))
    e = rng.standard_normal((2, cov.shape[0]))
    return np.stack([a * e[0], b * e[0] + d * e[1]], axis=1)


def sample_contacts_joint(
    gpis: GPIS,
    lines: np.ndarray,
    count: int,
    rng: np.random.Generator,
    *,
    line_points: int = DEFAULT_LINE_POINTS,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Reference route: draw all 3L values and gradients jointly, then apply the rule.

    Slow (a 3L-dimensional draw per sample); used to validate :func:`sample_contacts`.
    Returns the same arrays as :func:`sample_contacts`.
    """
    points = discretise_lines(np.asarray(lines, dtype=float), line_points)
    n, L, _ = points.shape
    mean, cov = line_joint_posterior(gpis, points)
    out_c = np.empty((n, count, 2))
    out_n = np.empty((n, count, 2))
    out_v = np.empty((n, count), dtype=bool)
    for i in range(n):
        F = psd_factor(cov[i], prefer_eigen=True)
        draws = mean[i] + rng.standard_normal((count, F.rank)) @ F.factor.T  # (count, 3L)
        f, gx, gy = draws[:, :L], draws[:, L : 2 * L], draws[:, 2 * L :]
        hit, k, s, contact = apply_contact_rule(points[i][None], f)
        rows = np.arange(count)
        g = np.stack(
            [
                (1 - s) * gx[rows, k - 1] + s * gx[rows, k],
                (1 - s) * gy[rows, k - 1] + s * gy[rows, k],
            ],
            axis=-1,
        )
        out_n[i], out_v[i] = _inward_normals(g, hit)
        out_c[i] = contact
    return out_c, out_n, out_v
