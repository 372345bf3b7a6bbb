"""Sampling tables of lines of action on the ``lowrank`` set-up route (SPEC §3).

The line model is :mod:`graspbandit.workers.anchors`'s: ``[f, ∂_v f]`` at m
Chebyshev anchors per line, carried to the L line points by
``T = anchors.line_model``. This module predicts the anchors' joint posterior
from a :class:`~graspbandit.workers.lowrank.PosteriorBasis` for a chunk of
lines in batched products (2m whitened columns per line) and turns it into the
value factor, gradient gains and conditional gradient covariances that
:func:`graspbandit.workers.lines.sample_contacts` reads.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from graspbandit.workers.anchors import chebyshev_nodes, derivative_matrix, interpolation_matrix
from graspbandit.workers.lowrank import PosteriorBasis

if TYPE_CHECKING:
    from graspbandit.workers.gpis import GPIS

__all__ = ["anchor_posterior", "anchor_rows", "anchored_tables"]


def anchor_rows(
    a: np.ndarray,
    ab: np.ndarray,
    normals: np.ndarray,
    nodes: np.ndarray,
    X: np.ndarray,
    variance: float,
    lengthscale: float,
) -> np.ndarray:
    """Prior covariances of ``[f, ∂_v f]`` at each line's anchors with the values at X.

    The anchors of line i are ``a_i + t_j ab_i``, so with ``d_i = a_i - x``,
    ``|a_i + t_j ab_i - x|² = |d_i|² + 2 t_j ab_i·d_i + t_j² |ab_i|²`` and, as
    ``v_i ⊥ ab_i``, ``v_i·(a_i + t_j ab_i - x) = v_i·d_i`` for every anchor: a few
    passes over (n, m, M) instead of per-axis difference cubes.

    Parameters
    ----------
    a, ab : ndarray of shape (n, 2)
        Start and ``b - a`` of each line.
    normals : ndarray of shape (n, 2)
        Unit normal ``v`` of each line.
    nodes : ndarray of shape (m,)
    X : ndarray of shape (M, 2)

    Returns
    -------
    ndarray of shape (n, 2, m, M), C-contiguous
        ``[:, 0]`` is ``k(a_j, X)``, ``[:, 1]`` is ``∂k/∂v(a_j, X) = -(v·d)/l² k``.
    """
    n, m = a.shape[0], nodes.size
    h = -0.5 / lengthscale**2
    dx = a[:, 0, None] - X[None, :, 0]  # (n, M)
    dy = a[:, 1, None] - X[None, :, 1]
    base = dx * dx
    base += dy * dy
    base *= h
    base += np.log(variance)  # k = exp(e) carries s2
    slope = ab[:, 0, None] * dx
    slope += ab[:, 1, None] * dy
    slope *= 2.0 * h  # (n, M)
    quad = h * np.einsum("nc,nc->n", ab, ab)[:, None] * (nodes * nodes)[None, :]  # (n, m)
    out = np.empty((n, 2, m, X.shape[0]))
    e = out[:, 0]
    np.multiply(nodes[None, :, None], slope[:, None, :], out=e)
    e += base[:, None, :]
    e += quad[:, :, None]
    np.exp(e, out=e)
    vd = normals[:, 0, None] * dx
    vd += normals[:, 1, None] * dy
    vd *= -1.0 / lengthscale**2
    np.multiply(vd[:, None, :], e, out=out[:, 1])
    return out


def anchor_posterior(
    gpis: GPIS, basis: PosteriorBasis, points: np.ndarray, m: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Line-point means and the anchors' joint covariance of the anchor model.

    Returns
    -------
    mean_f : ndarray of shape (n, L)
    mean_g : ndarray of shape (n, L, 2)
    S : ndarray of shape (n, 2m, 2m)
        Joint posterior covariance of ``[f, ∂_v f]`` at the anchors.
    u : ndarray of shape (n, 2)
        Unit direction of each line (its normal is ``v = (-u_y, u_x)``).
    length : ndarray of shape (n,)
    """
    p = gpis.params_
    s2, ell = p.variance, p.lengthscale
    n, L, _ = points.shape
    B = interpolation_matrix(L, m)  # (L, m)
    Bd = derivative_matrix(L, m)  # (L, m), d/dt
    nodes = chebyshev_nodes(m)
    a = points[:, 0]
    ab = points[:, -1] - a
    length = np.hypot(ab[:, 0], ab[:, 1])
    u = ab / length[:, None]
    v = np.stack([-u[:, 1], u[:, 0]], axis=1)
    rows = anchor_rows(a, ab, v, nodes, basis.points, s2, ell)  # (n, 2, m, M)
    M = rows.shape[-1]
    rows = rows.reshape(n * 2 * m, M)
    # Row-wise dot products, not one GEMV over the chunk (see ``lines._build_chunk``).
    corr = np.einsum("ij,j->i", rows, basis.alpha).reshape(n, 2, m)
    whiten_rows = getattr(basis.whitener, "whiten_rows", None)
    if whiten_rows is not None:
        V = whiten_rows(rows)  # (n·2m, r)
    else:
        V = basis.whiten(rows.T).T
    V = V.reshape(n, 2 * m, -1)
    # Prior of [f, ∂_v f] at collinear anchors: v·d = 0, so cov(f, ∂_v f) = 0 and
    # cov(∂_v f, ∂_v f) = k / l².
    dt = (nodes[:, None] - nodes[None, :])[None] * length[:, None, None]  # (n, m, m)
    k = s2 * np.exp(-0.5 * (dt / ell) ** 2)
    S = -np.matmul(V, V.transpose(0, 2, 1))  # (n, 2m, 2m)
    S[:, :m, :m] += k
    S[:, m:, m:] += k / ell**2
    S = 0.5 * (S + S.transpose(0, 2, 1))
    flat = points.reshape(n * L, 2)
    # einsum, not a GEMM over the chunk: a line's numbers must not depend on its chunk.
    cf = np.einsum("nm,lm->nl", corr[:, 0], B)
    cu = np.einsum("nm,lm->nl", corr[:, 0], Bd) / length[:, None]
    cv = np.einsum("nm,lm->nl", corr[:, 1], B)
    mean_f = p.mean(flat).reshape(n, L) + cf
    mean_g = p.mean.gradient(flat).reshape(n, L, 2)
    mean_g += cu[:, :, None] * u[:, None, :] + cv[:, :, None] * v[:, None, :]
    return mean_f, mean_g, S, u, length


def anchored_tables(
    gpis: GPIS,
    basis: PosteriorBasis,
    points: np.ndarray,
    m: int,
    rank_rtol: float,
    crossing_sigmas: float,
) -> dict[str, np.ndarray]:
    """The ``lowrank`` route for lines of one anchor count ``m``: all in batched products.

    Returns the fields of a :class:`graspbandit.workers.lines.LineDistributions`.

    The line's ``[f, ∂xf, ∂yf]`` is ``T`` times the anchors' ``[f, ∂_v f]``
    (:func:`graspbandit.workers.anchors.line_model`), so its value factor,
    gradient gains and conditional gradient covariances are T-images of the
    anchors' (2m-dimensional) ones. The along-line derivative is d/dt of the
    values, so given the values only the normal derivative stays random. Prior
    means stay exact at the line points; only the smooth posterior corrections
    are interpolated.
    """
    L = points.shape[1]
    mean_f, mean_g, S, u, length = anchor_posterior(gpis, basis, points, m)
    B = interpolation_matrix(L, m)
    Bd = derivative_matrix(L, m)
    v = np.stack([-u[:, 1], u[:, 0]], axis=1)
    S_ff = S[:, :m, :m]
    var = np.einsum("nlm,lm->nl", np.matmul(B, S_ff), B)
    sd = np.sqrt(np.maximum(var, 0.0))
    seg_ok = (mean_f[:, :-1] > -crossing_sigmas * sd[:, :-1]) & (
        mean_f[:, 1:] < crossing_sigmas * sd[:, 1:]
    )
    # Value factor: truncated eigen-decomposition of the anchors' Σ_ff, largest first.
    w, E = np.linalg.eigh(S_ff)
    w, E = w[:, ::-1], E[:, :, ::-1]
    keep = w > rank_rtol * np.maximum(w[:, :1], 0.0)
    keep[:, 0] &= w[:, 0] > 0
    ranks = keep.sum(axis=1)
    r = max(int(ranks.max()), 1)
    w, E, keep = w[:, :r], E[:, :, :r], keep[:, :r]
    root = np.where(keep, np.sqrt(np.where(keep, w, 1.0)), 0.0)  # (n, r)
    inv_root = np.where(keep, 1.0 / np.where(keep, root, 1.0), 0.0)
    F_a = E * root[:, None, :]  # (n, m, r): anchor values = mean + F_a z
    factor = np.matmul(B, F_a).transpose(0, 2, 1)  # (n, r, L)
    # Normal derivative given the values: gain G = Σ_vf E Λ^-½, covariance Σ_vv - G Gᵀ.
    G_v = np.matmul(S[:, m:, :m], E) * inv_root[:, None, :]  # (n, m, r)
    C_v = S[:, m:, m:] - np.matmul(G_v, G_v.transpose(0, 2, 1))  # (n, m, m)
    gu = np.matmul(Bd, F_a) / length[:, None, None]  # (n, L, r): along, fixed by z
    gv = np.matmul(B, G_v)  # (n, L, r)
    gx = u[:, 0, None, None] * gu + v[:, 0, None, None] * gv
    gy = u[:, 1, None, None] * gu + v[:, 1, None, None] * gv
    seg_gain = np.stack([gx[:, :-1], gy[:, :-1], gx[:, 1:], gy[:, 1:]], axis=2)  # (n, L-1, 4, r)
    seg_mean = np.concatenate([mean_g[:, :-1], mean_g[:, 1:]], axis=2)  # (n, L-1, 4)
    # Cov of (1-s) g_{k-1} + s g_k given f is v vᵀ times the normal derivative's
    # (1-s)² c_{k-1,k-1} + s(1-s) (c_{k-1,k} + c_{k,k-1}) + s² c_{k,k}, c = B C_v Bᵀ.
    T = np.matmul(B, C_v)  # (n, L, m)
    c = np.stack(
        [
            np.einsum("nlm,lm->nl", T[:, :-1], B[:-1]),
            2.0 * np.einsum("nlm,lm->nl", T[:, :-1], B[1:]),
            np.einsum("nlm,lm->nl", T[:, 1:], B[1:]),
        ],
        axis=2,
    )  # (n, L-1, 3)
    vv = np.stack([v[:, 0] * v[:, 0], v[:, 0] * v[:, 1], v[:, 1] * v[:, 1]], axis=1)  # (n, 3)
    seg_cov = vv[:, None, :, None] * c[:, :, None, :]  # (n, L-1, 3, 3)
    return dict(
        points=points,
        mean_f=mean_f,
        factor=np.ascontiguousarray(factor),
        seg_mean=seg_mean,
        seg_gain=np.ascontiguousarray(seg_gain),
        seg_cov=seg_cov,
        seg_ok=seg_ok,
        rank=ranks,
    )
