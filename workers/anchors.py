"""Chebyshev anchors along a line of action: the low-rank set-up route's line model (SPEC §3).

Along a line ``p(t) = a + t (b - a)``, t ∈ [0, 1], of length ``ℓ = |b - a|``,
direction ``u`` and normal ``v``, the GPIS's values and gradients are analytic
functions of t. The ``lowrank`` route predicts two quantities at ``m``
Chebyshev–Lobatto anchors ``t_j`` only: the value ``f`` and the *normal*
derivative ``∂_v f``. With the barycentric interpolation matrix ``B`` (L, m)
and its derivative ``B' = B D`` (D the Chebyshev differentiation matrix):

* values ``f(t_k) ≈ B f(t_j)``;
* the derivative *along* the line ``∂_u f(t_k) ≈ B' f(t_j) / ℓ`` (it is d/dt of
  the values: no anchors of its own);
* the normal derivative ``∂_v f(t_k) ≈ B ∂_v f(t_j)``;
* ``∇f = u ∂_u f + v ∂_v f``.

The joint distribution of a line is then the image of a 2m-dimensional one, so
set-up needs 2m predicted columns (not L + 2 per gradient point, nor 3m) and an
m×m eigen-decomposition instead of an L×L one.

The interpolation residual ``e = x_line - T x_anchors`` is a Gaussian whose
*posterior* covariance is at most its *prior* one (conditioning never adds
variance), and the prior one depends only on the line's length in
lengthscales. :func:`anchor_count` picks the smallest ``m`` whose prior
residual variance is below ``rtol`` of the prior variance (values) and of
``s2/l²`` (both derivatives) at every line point; the residual is then dropped.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from graspbandit.workers.kernel import se_joint_prior

__all__ = [
    "ANCHOR_COUNTS",
    "DEFAULT_ANCHOR_RTOL",
    "anchor_count",
    "chebyshev_nodes",
    "derivative_matrix",
    "interpolation_matrix",
]

#: Anchor counts tried, smallest first (a line that needs more uses its L points).
ANCHOR_COUNTS = tuple(range(4, 41))
#: Largest prior residual variance dropped, relative to ``s2`` (values) and ``s2/l²``.
DEFAULT_ANCHOR_RTOL = 1e-8


def chebyshev_nodes(m: int) -> np.ndarray:
    """Chebyshev–Lobatto nodes on [0, 1], ascending, shape (m,); both ends included."""
    return 0.5 * (1.0 - np.cos(np.pi * np.arange(m) / (m - 1)))


@lru_cache(maxsize=256)
def _interpolation_matrix(L: int, m: int) -> np.ndarray:
    t = np.linspace(0.0, 1.0, L)
    nodes = chebyshev_nodes(m)
    w = (-1.0) ** np.arange(m)
    w[0] *= 0.5
    w[-1] *= 0.5
    diff = t[:, None] - nodes[None, :]
    exact = np.isclose(diff, 0.0, atol=1e-15)
    with np.errstate(divide="ignore", invalid="ignore"):
        c = w / diff
        B = c / c.sum(axis=1, keepdims=True)
    rows = exact.any(axis=1)
    B[rows] = exact[rows].astype(float)
    B.setflags(write=False)
    return B


def interpolation_matrix(L: int, m: int) -> np.ndarray:
    """Barycentric interpolation from ``m`` Chebyshev nodes to ``L`` even points, (L, m)."""
    return _interpolation_matrix(int(L), int(m))


@lru_cache(maxsize=256)
def _derivative_matrix(L: int, m: int) -> np.ndarray:
    x = chebyshev_nodes(m)
    w = (-1.0) ** np.arange(m)
    w[0] *= 0.5
    w[-1] *= 0.5
    diff = x[:, None] - x[None, :]
    np.fill_diagonal(diff, 1.0)
    D = (w[None, :] / w[:, None]) / diff
    np.fill_diagonal(D, 0.0)
    np.fill_diagonal(D, -D.sum(axis=1))
    Bd = _interpolation_matrix(L, m) @ D
    Bd.setflags(write=False)
    return Bd


def derivative_matrix(L: int, m: int) -> np.ndarray:
    """d/dt of the interpolant at the ``L`` even points, (L, m): ``B D``."""
    return _derivative_matrix(int(L), int(m))


def line_model(L: int, m: int, length: float, u: np.ndarray) -> np.ndarray:
    """``T`` (3L, 2m): ``[f, ∂xf, ∂yf]`` at the L points from ``[f, ∂_v f]`` at the anchors.

    ``u`` is the line's unit direction, ``length`` its length (same units as the points).
    """
    B = interpolation_matrix(L, m)
    Bd = derivative_matrix(L, m) / length
    v = np.array([-u[1], u[0]])
    T = np.zeros((3 * L, 2 * m))
    T[:L, :m] = B
    for c in range(2):
        T[(c + 1) * L : (c + 2) * L, :m] = u[c] * Bd
        T[(c + 1) * L : (c + 2) * L, m:] = v[c] * B
    return T


def residual_variance(length: float, L: int, m: int) -> float:
    """Largest prior residual variance of the anchor model on a line of ``length`` lengthscales.

    Relative: values to ``s2``, gradient components to ``s2/l²`` (unit s2 and l here).
    """
    t = np.linspace(0.0, 1.0, L)
    P = np.stack([t * length, np.zeros(L)], axis=1)
    A = np.stack([chebyshev_nodes(m) * length, np.zeros(m)], axis=1)
    K = se_joint_prior(np.concatenate([P, A]), 1.0, 1.0)  # (3(L+m), 3(L+m))
    idx_p = np.concatenate([np.arange(L) + c * (L + m) for c in range(3)])
    # The line lies along x: the anchors carry f and ∂y f (the normal derivative).
    idx_a = np.concatenate([L + np.arange(m), L + np.arange(m) + 2 * (L + m)])
    Kpp = K[np.ix_(idx_p, idx_p)]
    Kpa = K[np.ix_(idx_p, idx_a)]
    Kaa = K[np.ix_(idx_a, idx_a)]
    T = line_model(L, m, length, np.array([1.0, 0.0]))  # (3L, 2m)
    R = Kpp - Kpa @ T.T - T @ Kpa.T + T @ Kaa @ T.T
    return float(np.max(np.abs(np.diag(R))))


@lru_cache(maxsize=1024)
def _anchor_count(length_key: float, L: int, rtol: float) -> int:
    for m in ANCHOR_COUNTS:
        if m >= L:
            break
        if residual_variance(length_key, L, m) <= rtol:
            return m
    return L


def anchor_count(length: float, L: int, rtol: float = DEFAULT_ANCHOR_RTOL) -> int:
    """Smallest anchor count whose residual meets ``rtol`` on a line of ``length`` lengthscales.

    Lengths are rounded up to the next 1/8 so the answer is cached; returns ``L``
    when no count below L is enough (the route then uses every line point).
    """
    key = float(np.ceil(max(length, 1e-3) * 8.0) / 8.0)
    return _anchor_count(key, int(L), float(rtol))
