"""Factorisations of PSD matrices that may be numerically singular (SPEC §2).

A GP covariance is positive semi-definite in exact arithmetic but often
singular in floating point (dense observations, noise-free data, many points
along a short line of action). :func:`psd_factor` never fails on such input:
it tries a Cholesky factorisation, then adds escalating *relative* jitter, and
finally falls back to an eigen-decomposition that drops the directions whose
eigenvalues are numerically zero.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import linalg

from graspbandit.workers.errors import NumericalError

__all__ = ["JITTER_SCHEDULE", "PSDFactor", "psd_factor"]

#: Relative jitter tried in turn, as multiples of the mean diagonal.
JITTER_SCHEDULE: tuple[float, ...] = (0.0, 1e-12, 1e-10, 1e-8, 1e-6)


@dataclass(frozen=True)
class PSDFactor:
    """``K ≈ F Fᵀ`` with either a Cholesky or an eigen factor.

    Attributes
    ----------
    factor : ndarray of shape (n, r)
        Lower-triangular (n, n) Cholesky factor, or ``V Λ^½`` over the ``r``
        retained eigenpairs.
    method : {"cholesky", "eigen"}
    jitter : float
        Absolute jitter added to the diagonal before factorising.
    eigvals : ndarray of shape (r,) or None
        Retained eigenvalues (eigen method only).
    eigvecs : ndarray of shape (n, r) or None
    """

    factor: np.ndarray
    method: str
    jitter: float
    eigvals: np.ndarray | None = None
    eigvecs: np.ndarray | None = None

    @property
    def rank(self) -> int:
        return self.factor.shape[1]

    def whiten(self, B: np.ndarray) -> np.ndarray:
        """``F⁺ B``: so that ``(F⁺B)ᵀ (F⁺B) = Bᵀ K⁺ B``. B has shape (n, p); returns (r, p)."""
        if self.method == "cholesky":
            return linalg.solve_triangular(self.factor, B, lower=True, check_finite=False)
        return (self.eigvecs.T @ B) / np.sqrt(self.eigvals)[:, None]

    def solve(self, b: np.ndarray) -> np.ndarray:
        """``K⁺ b`` for b of shape (n,) or (n, p)."""
        if self.method == "cholesky":
            return linalg.cho_solve((self.factor, True), b, check_finite=False)
        proj = self.eigvecs.T @ b
        scale = 1.0 / self.eigvals if proj.ndim == 1 else (1.0 / self.eigvals)[:, None]
        return self.eigvecs @ (proj * scale)

    def logdet(self) -> float:
        """log pseudo-determinant of the factorised (jittered) matrix."""
        if self.method == "cholesky":
            return 2.0 * float(np.sum(np.log(np.diag(self.factor))))
        return float(np.sum(np.log(self.eigvals)))


def psd_factor(
    K: np.ndarray,
    *,
    jitter_schedule: tuple[float, ...] = JITTER_SCHEDULE,
    eig_rtol: float = 1e-12,
    prefer_eigen: bool = False,
) -> PSDFactor:
    """Factorise a symmetric PSD matrix without ever failing on numerical singularity.

    Parameters
    ----------
    K : ndarray of shape (n, n)
        Symmetric positive semi-definite matrix.
    jitter_schedule : tuple of float
        Relative jitters (× mean diagonal) tried with Cholesky, in order.
    eig_rtol : float
        Eigenvalues below ``eig_rtol · λ_max`` are dropped by the eigen fallback.
    prefer_eigen : bool
        Skip Cholesky and return the truncated eigen factor directly; it has
        rank ≤ n, which makes sampling cheaper for highly correlated points.

    Raises
    ------
    NumericalError
        If ``K`` is not finite or has no positive eigenvalue.
    """
    if not np.all(np.isfinite(K)):
        raise NumericalError("covariance matrix holds NaN or infinite entries")
    K = 0.5 * (K + K.T)
    scale = float(np.mean(np.diag(K))) if K.size else 0.0
    if not prefer_eigen and scale > 0:
        for rel in jitter_schedule:
            jitter = rel * scale
            try:
                F = linalg.cholesky(K + jitter * np.eye(K.shape[0]), lower=True, check_finite=False)
            except linalg.LinAlgError:
                continue
            # LAPACK can "succeed" on a matrix that is indefinite by rounding;
            # a non-positive pivot means the factor is unusable.
            if np.all(np.diag(F) > 0):
                return PSDFactor(factor=F, method="cholesky", jitter=jitter)
    w, V = linalg.eigh(K, check_finite=False)
    if w.size == 0 or w[-1] <= 0:
        raise NumericalError("covariance matrix has no positive eigenvalue")
    keep = w > eig_rtol * w[-1]
    w, V = w[keep], V[:, keep]
    return PSDFactor(factor=V * np.sqrt(w), method="eigen", jitter=0.0, eigvals=w, eigvecs=V)
