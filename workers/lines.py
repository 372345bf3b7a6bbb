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

from dataclasses import dataclass

import numpy as np

from graspbandit.workers.errors import ValidationError
from graspbandit.workers.gpis import GPIS
from graspbandit.workers.kernel import se_joint_prior, se_value_gradient_cross
from graspbandit.workers.linalg import psd_factor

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
    rank : ndarray of int, shape (n,)
    """

    points: np.ndarray
    mean_f: np.ndarray
    factor: np.ndarray
    seg_mean: np.ndarray
    seg_gain: np.ndarray
    seg_cov: np.ndarray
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
        return LineDistributions(*(np.concatenate([getattr(p, f) for p in padded])
                                   for f in _FIELDS))

    @property
    def nbytes(self) -> int:
        return sum(getattr(self, f).nbytes for f in _FIELDS)


_FIELDS = ("points", "mean_f", "factor", "seg_mean", "seg_gain", "seg_cov", "rank")


def _pad_rank(d: LineDistributions, r: int) -> LineDistributions:
    extra = r - d.max_rank
    if extra == 0:
        return d
    return LineDistributions(
        points=d.points, mean_f=d.mean_f,
        factor=np.pad(d.factor, ((0, 0), (0, extra), (0, 0))),
        seg_mean=d.seg_mean, seg_gain=np.pad(d.seg_gain, ((0, 0), (0, 0), (0, 0), (0, extra))),
        seg_cov=d.seg_cov, rank=d.rank)


def line_joint_posterior(gpis: GPIS, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Joint posterior ``[f, ∂xf, ∂yf]`` on many lines at once, batching the solve.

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
    flat = points.reshape(n * L, 2)
    cross = se_value_gradient_cross(flat, gpis.X_train_, p.variance, p.lengthscale)
    # (3, n·L, N) → (n, 3L, N): values, x-derivatives, y-derivatives per line.
    cross = cross.reshape(3, n, L, -1).transpose(1, 0, 2, 3).reshape(n, 3 * L, -1)
    prior_mean = np.concatenate(
        [p.mean(flat).reshape(n, 1, L),
         p.mean.gradient(flat).reshape(n, L, 2).transpose(0, 2, 1)], axis=1).reshape(n, 3 * L)
    mean = prior_mean + cross @ gpis.alpha_
    # One triangular solve for every line's columns: a BLAS-3 call, not n small ones.
    V = gpis.factor_.whiten(cross.reshape(n * 3 * L, -1).T)  # (r, n·3L)
    V = V.reshape(V.shape[0], n, 3 * L).transpose(1, 0, 2)  # (n, r, 3L)
    prior = np.stack([se_joint_prior(points[i], p.variance, p.lengthscale) for i in range(n)])
    cov = prior - np.matmul(V.transpose(0, 2, 1), V)
    return mean, cov


def build_line_distributions(gpis: GPIS, lines: np.ndarray, *,
                             line_points: int = DEFAULT_LINE_POINTS,
                             rank_rtol: float = 1e-10,
                             chunk: int = 32) -> LineDistributions:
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
    chunk : int
        Lines per batched solve (bounds memory at ``chunk · 3L · N`` floats).
    """
    lines = np.asarray(lines, dtype=float)
    points = discretise_lines(lines, line_points)
    parts = [_build_chunk(gpis, points[i:i + chunk], rank_rtol)
             for i in range(0, points.shape[0], chunk)]
    return LineDistributions.concatenate(parts)


def _build_chunk(gpis: GPIS, points: np.ndarray, rank_rtol: float) -> LineDistributions:
    n, L, _ = points.shape
    mean, cov = line_joint_posterior(gpis, points)
    factors, gains, ranks = [], [], []
    for i in range(n):
        S_ff = cov[i, :L, :L]
        S_gf = cov[i, L:, :L]  # (2L, L): x-derivatives then y-derivatives
        F = psd_factor(S_ff, prefer_eigen=True, eig_rtol=rank_rtol)
        A = F.factor  # (L, r)
        # G = Σ_gf A⁺ᵀ; with A = V Λ^½, A⁺ᵀ = V Λ^-½.
        G = (S_gf @ F.eigvecs) / np.sqrt(F.eigvals)  # (2L, r)
        factors.append(A.T)
        gains.append(G)
        ranks.append(A.shape[1])
    r = max(ranks)
    factor = np.zeros((n, r, L))
    seg_gain = np.zeros((n, L - 1, 4, r))
    seg_cov = np.empty((n, L - 1, 3, 3))
    k = np.arange(1, L)
    for i in range(n):
        factor[i, :ranks[i]] = factors[i]
        G = gains[i]  # (2L, r): x rows then y rows
        seg_gain[i, :, 0, :ranks[i]] = G[k - 1]
        seg_gain[i, :, 1, :ranks[i]] = G[L + k - 1]
        seg_gain[i, :, 2, :ranks[i]] = G[k]
        seg_gain[i, :, 3, :ranks[i]] = G[L + k]
        C = cov[i, L:, L:] - G @ G.T  # (2L, 2L) conditional gradient covariance

        def c(a: int, b: int, ka: np.ndarray, kb: np.ndarray, C: np.ndarray = C) -> np.ndarray:
            return C[a * L + ka, b * L + kb]

        # Var of (1-s) g_{k-1} + s g_k, entry (a, b):
        #   (1-s)² C_aa' + s(1-s) (C_{k-1,k} + C_{k,k-1}) + s² C_bb'
        for e, (a, b) in enumerate(((0, 0), (0, 1), (1, 1))):
            seg_cov[i, :, e, 0] = c(a, b, k - 1, k - 1)
            seg_cov[i, :, e, 1] = c(a, b, k - 1, k) + c(a, b, k, k - 1)
            seg_cov[i, :, e, 2] = c(a, b, k, k)
    mean_g = mean[:, L:].reshape(n, 2, L).transpose(0, 2, 1)  # (n, L, 2)
    seg_mean = np.concatenate([mean_g[:, :-1], mean_g[:, 1:]], axis=2)  # (n, L-1, 4)
    return LineDistributions(points=points, mean_f=mean[:, :L], factor=factor,
                             seg_mean=seg_mean, seg_gain=seg_gain, seg_cov=seg_cov,
                             rank=np.asarray(ranks))


def apply_contact_rule(points: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray,
                                                                    np.ndarray, np.ndarray]:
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


def sample_contacts(dist: LineDistributions, count: int, rng: np.random.Generator,
                    rows: np.ndarray | None = None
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


def sample_contacts_joint(gpis: GPIS, lines: np.ndarray, count: int, rng: np.random.Generator,
                          *, line_points: int = DEFAULT_LINE_POINTS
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
        f, gx, gy = draws[:, :L], draws[:, L:2 * L], draws[:, 2 * L:]
        hit, k, s, contact = apply_contact_rule(points[i][None], f)
        rows = np.arange(count)
        g = np.stack([(1 - s) * gx[rows, k - 1] + s * gx[rows, k],
                      (1 - s) * gy[rows, k - 1] + s * gy[rows, k]], axis=-1)
        out_n[i], out_v[i] = _inward_normals(g, hit)
        out_c[i] = contact
    return out_c, out_n, out_v
