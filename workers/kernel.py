"""The squared-exponential kernel and the derivative covariances the GPIS needs (SPEC §2).

``k(x, x') = s2 · exp(-|x - x'|² / (2 l²))``. With ``d = x - x'``:

* ``cov(f(x), f(x'))            = k``
* ``cov(∂f(x)/∂x_k, f(x'))      = ∂k/∂x_k          = -d_k / l² · k``
* ``cov(∂f/∂x_k, ∂f/∂x'_l)      = ∂²k/∂x_k ∂x'_l   = (δ_kl / l² - d_k d_l / l⁴) · k``

All functions are pure and vectorised; shapes are in the docstrings.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "se_gradient_cross",
    "se_gradient_gradient_prior",
    "se_gradient_value_prior",
    "se_joint_prior",
    "se_kernel",
    "se_value_gradient_cross",
]


def _diffs(
    P: np.ndarray, X: np.ndarray, lengthscale: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    # Per-axis differences as 2-D arrays: far cheaper than an (L, N, 2) cube
    # plus an einsum when N is a few thousand.
    dx = P[:, 0, None] - X[None, :, 0]
    dy = P[:, 1, None] - X[None, :, 1]
    e = dx * dx
    e += dy * dy
    e *= -0.5 / lengthscale**2
    return dx, dy, e


def se_kernel(A: np.ndarray, B: np.ndarray, variance: float, lengthscale: float) -> np.ndarray:
    """Kernel matrix ``k(A_i, B_j)``.

    Parameters
    ----------
    A : ndarray of shape (n, 2)
    B : ndarray of shape (p, 2)

    Returns
    -------
    ndarray of shape (n, p)
    """
    _, _, e = _diffs(A, B, lengthscale)
    k = np.exp(e, out=e)
    k *= variance
    return k


def se_gradient_cross(
    P: np.ndarray, X: np.ndarray, variance: float, lengthscale: float
) -> np.ndarray:
    """Prior covariance of ``[∂f/∂x(P), ∂f/∂y(P)]`` with the values ``f(X)``.

    Parameters
    ----------
    P : ndarray of shape (M, 2)
    X : ndarray of shape (N, 2)

    Returns
    -------
    ndarray of shape (2, M, N)
    """
    dx, dy, e = _diffs(P, X, lengthscale)
    k = np.exp(e, out=e)
    k *= -variance / lengthscale**2
    out = np.empty((2, *k.shape))
    np.multiply(dx, k, out=out[0])
    np.multiply(dy, k, out=out[1])
    return out


def se_value_gradient_cross(
    P: np.ndarray, X: np.ndarray, variance: float, lengthscale: float
) -> np.ndarray:
    """Prior covariance of ``[f(P), ∂f/∂x(P), ∂f/∂y(P)]`` with the values ``f(X)``.

    Parameters
    ----------
    P : ndarray of shape (L, 2)
        Test points.
    X : ndarray of shape (N, 2)
        Training points.

    Returns
    -------
    ndarray of shape (3, L, N)
        Block 0 is ``k(P, X)``; blocks 1 and 2 are ``∂k/∂p_x`` and ``∂k/∂p_y``.
    """
    dx, dy, e = _diffs(P, X, lengthscale)
    out = np.empty((3, *e.shape))
    np.exp(e, out=out[0])
    out[0] *= variance
    scale = -1.0 / lengthscale**2
    np.multiply(dx, out[0], out=out[1])
    out[1] *= scale
    np.multiply(dy, out[0], out=out[2])
    out[2] *= scale
    return out


def se_gradient_value_prior(
    G: np.ndarray, P: np.ndarray, variance: float, lengthscale: float
) -> np.ndarray:
    """Prior ``cov(∂f/∂x_a(G_i), f(P_j))``, shape (2, M, L), for G (M, 2) and P (L, 2)."""
    return se_gradient_cross(G, P, variance, lengthscale)


def se_gradient_gradient_prior(G: np.ndarray, variance: float, lengthscale: float) -> np.ndarray:
    """Prior ``cov(∂f/∂x_a(G_i), ∂f/∂x_b(G_j))``, shape (2M, 2M), x block then y block."""
    d = G[:, None, :] - G[None, :, :]
    l2 = lengthscale**2
    k = variance * np.exp(-0.5 * np.einsum("ijk,ijk->ij", d, d) / l2)
    M = G.shape[0]
    out = np.empty((2 * M, 2 * M))
    for a in range(2):
        for b in range(2):
            out[a * M : (a + 1) * M, b * M : (b + 1) * M] = (
                (a == b) / l2 - d[..., a] * d[..., b] / l2**2
            ) * k
    return out


def se_joint_prior(P: np.ndarray, variance: float, lengthscale: float) -> np.ndarray:
    """Prior covariance of ``[f(P), ∂f/∂x(P), ∂f/∂y(P)]`` with itself.

    Parameters
    ----------
    P : ndarray of shape (L, 2)

    Returns
    -------
    ndarray of shape (3L, 3L)
        Ordered as all values, then all x-derivatives, then all y-derivatives.
    """
    L = P.shape[0]
    d = P[:, None, :] - P[None, :, :]  # (L, L, 2), d = p - p'
    l2 = lengthscale**2
    k = variance * np.exp(-0.5 * np.einsum("ijk,ijk->ij", d, d) / l2)
    out = np.empty((3 * L, 3 * L))
    out[:L, :L] = k
    for a in range(2):
        # cov(∂_a f(p), f(p')) = -d_a/l² k; the transpose block follows by symmetry.
        gf = -d[..., a] / l2 * k
        out[(a + 1) * L : (a + 2) * L, :L] = gf
        out[:L, (a + 1) * L : (a + 2) * L] = gf.T
        for b in range(2):
            gg = ((a == b) / l2 - d[..., a] * d[..., b] / l2**2) * k
            out[(a + 1) * L : (a + 2) * L, (b + 1) * L : (b + 2) * L] = gg
    return out
