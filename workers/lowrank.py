"""Posterior bases: what every GPIS prediction is computed from (SPEC §2–3).

Every posterior the core needs (values and gradients on lines of action, on
the workspace cells) has the form

    μ(p) = m(p) + k(B, p)ᵀ β,        Σ(p, p') = k(p, p') - (W k(B, p))ᵀ (W k(B, p'))

for a set of *basis points* ``B`` (M, 2), a weight vector ``β`` (M,) and a
whitening map ``W`` (r, M), where ``k(B, p)`` stands for the prior covariance
of the basis values with whatever is predicted at ``p`` (a value or a
gradient component). Two bases exist:

* **exact** (:func:`exact_basis`): ``B`` = the N training points, ``β = K⁻¹(y - m)``,
  ``W = L⁻¹`` with ``K + D = L Lᵀ``. The reference route of SPEC §3, O(N³) once and
  O(N²) per predicted column.
* **lowrank** (:func:`lowrank_basis`): ``B`` = M inducing points chosen by a
  pivoted Cholesky of the prior on a grid that covers the data (spacing
  ``lengthscale / GRID_PER_LENGTHSCALE``), stopped when the prior variance left
  unexplained is below ``ε = rtol · s2`` everywhere on that grid (for the line
  distributions, ``GPIS.line_basis``: where ``N ε`` is 1 % of the smallest
  noise variance, ``LINE_PERTURBATION_BUDGET``). With ``G`` (N, M) the
  Nyström factor of the training covariance (``K ≈ G Gᵀ``) and
  ``A = Gᵀ D⁻¹ G``, the posterior of the Nyström model is exact in closed
  form: ``β = L_B⁻ᵀ (I + A)⁻¹ Gᵀ D⁻¹ (y - m)``
  and ``W = diag(√(a/(1+a))) Uᵀ L_B⁻¹`` from ``A = U diag(a) Uᵀ``. The
  prior term ``k(p, p')`` stays exact. The SE kernel's spectrum decays
  super-exponentially, so M depends on the workspace's size in lengthscales,
  not on the grid: set-up per predicted column costs O(M²) instead of O(N²),
  and conditioning O(N M²) instead of O(N³).

Why it is accurate: the model replaces ``K`` by ``G Gᵀ`` with ``K - G Gᵀ`` PSD
and its diagonal at most ``ε`` on every training point (measured), so by
Cauchy–Schwarz every neglected cross-covariance is at most ``√(ε s2)`` and the
neglected part of ``K`` has norm at most ``N ε``. Compared with the
measurement noise ``D`` this is a relative perturbation of ``N ε / min(D)``
(:attr:`LowRankBasis.relative_perturbation`); :func:`lowrank_basis` refuses
(returns ``None``) when it exceeds ``max_perturbation`` so the caller uses
the exact route. The grid's tolerance holds on the grid; where the training
points between its nodes keep more and the tightest basis would be refused,
its pivoted Cholesky continues on the training points themselves
(:func:`_refine_on_training`).

The line basis also drops, from ``W``, the directions the data barely inform:
in the whitened weights ``w = L_B⁻¹ f(B)`` (prior ``N(0, I)``) the posterior
covariance is ``U diag(1/(1+a)) Uᵀ``; setting ``1/(1+a)`` to 1 where
``a ≤ τ`` (``LINE_INFORMATION_RTOL``) gives a covariance between the true one
and ``1 + τ`` times it in Loewner order. Every prediction is a linear map of
``w`` plus a part independent of it, so the same sandwich holds for the joint
covariance of any set of values and gradients: every variance, and the
Frobenius norm of every diagonal block, is overstated by at most the relative
``τ``. Half or more of a basis's directions lie where there are no data (the
margin, the unobserved side) and have ``a`` below ``1e-4``, so the whitening
GEMM, the line set-up's main cost, shrinks by as much.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np
from scipy import linalg

from graspbandit.workers.kernel import se_kernel
from graspbandit.workers.linalg import PSDFactor

__all__ = [
    "DEFAULT_LOWRANK_RTOL",
    "GRID_PER_LENGTHSCALE",
    "LINE_INFORMATION_RTOL",
    "LINE_PERTURBATION_BUDGET",
    "MARGIN_LENGTHSCALES",
    "PosteriorBasis",
    "exact_basis",
    "lowrank_bases",
    "lowrank_basis",
]

log = logging.getLogger(__name__)

#: Pivoted Cholesky stops when no covered point has more than ``rtol · s2`` of
#: prior variance left unexplained.
DEFAULT_LOWRANK_RTOL = 1e-12
#: ``GPIS.line_basis`` stops the pivoted Cholesky earlier, where ``N ε / min(noise)``
#: reaches this budget: the neglected prior covariance (norm ≤ N ε) is then 1 % of
#: the smallest measurement variance. On the bundled objects the line
#: distributions' errors against the exact route stay at least 9× inside the
#: contract's bounds (docs/core.md).
LINE_PERTURBATION_BUDGET = 1e-2
#: ... but never leaves more than this share of ``s2`` unexplained.
MAX_RESIDUAL_RTOL = 1e-5
#: The line basis's whitener keeps only the directions the data inform by more than
#: this share of their prior precision (eigenvalues ``a`` of ``Gᵀ D⁻¹ G`` above it).
#: Treating the others as uninformed overstates every posterior covariance by at
#: most a factor ``1 + LINE_INFORMATION_RTOL`` in Loewner order (module docstring),
#: 100× inside the contract's 1 %; the posterior mean keeps every direction.
LINE_INFORMATION_RTOL = 1e-4
#: Largest basis tried, as a share of the training set.
PIVOT_SHARE = 0.75
#: Candidate inducing points per lengthscale along each axis.
GRID_PER_LENGTHSCALE = 2.5
#: The covered box is the data's and the workspace's, widened by this many
#: lengthscales (beyond it the prior and the posterior agree to e^{-18}).
MARGIN_LENGTHSCALES = 1.0


@dataclass(frozen=True)
class PosteriorBasis:
    """``(B, β, W)`` of the module docstring.

    Attributes
    ----------
    route : {"exact", "lowrank"}
    points : ndarray of shape (M, 2)
        Basis points ``B`` (the training points on the exact route).
    alpha : ndarray of shape (M,)
        ``β``: the posterior mean is ``m(p) + k(B, p)ᵀ β``.
    whitener : object with ``whiten(C) -> ndarray (r, p)``
        ``W`` applied to columns ``C`` (M, p) of prior cross-covariances.
    error_bound : float
        Largest prior variance the basis leaves unexplained on any training
        point, m² (0 on the exact route).
    """

    route: str
    points: np.ndarray
    alpha: np.ndarray
    whitener: object
    error_bound: float = 0.0

    @property
    def size(self) -> int:
        return self.points.shape[0]

    def whiten(self, C: np.ndarray) -> np.ndarray:
        """``W C`` for prior cross-covariance columns C of shape (M, p); returns (r, p)."""
        return self.whitener.whiten(C)


class _DenseWhitener:
    """``W`` stored as a dense (r, M) matrix: one GEMM per batch of columns.

    A GEMM, not a triangular ``trmm`` on a triangular factor of ``WᵀW``: the
    latter does half the flops but its rounding depends on how many columns
    share the call, and a line's tables must not depend on which lines were
    built with it (retries replay bit for bit).
    """

    def __init__(self, W: np.ndarray) -> None:
        self.W = np.ascontiguousarray(W)
        self.Wt = np.ascontiguousarray(W.T)

    def whiten(self, C: np.ndarray) -> np.ndarray:
        return self.W @ C

    def whiten_rows(self, R: np.ndarray) -> np.ndarray:
        """``(W Rᵀ)ᵀ = R Wᵀ`` for rows ``R`` (p, M); returns (p, r), C-contiguous."""
        return R @ self.Wt


#: Up to this many training points an exact basis used by the fast route keeps
#: ``L⁻¹`` explicitly: one GEMM per batch of columns runs about twice the rate
#: of a triangular solve.
DENSE_INVERSE_MAX_POINTS = 2048


def exact_basis(
    X: np.ndarray, factor: PSDFactor, alpha: np.ndarray, *, dense: bool = False
) -> PosteriorBasis:
    """The exact route: the training points, ``K⁻¹ (y - m)`` and the training factor.

    ``dense`` stores the whitener as an explicit ``L⁻¹`` (same numbers to rounding).
    """
    whitener: object = factor
    if dense and factor.method == "cholesky" and X.shape[0] <= DENSE_INVERSE_MAX_POINTS:
        eye = np.eye(X.shape[0])
        whitener = _DenseWhitener(
            linalg.solve_triangular(factor.factor, eye, lower=True, check_finite=False)
        )
    return PosteriorBasis(route="exact", points=X, alpha=alpha, whitener=whitener)


def covering_grid(
    X: np.ndarray, box: tuple[float, float, float, float], lengthscale: float
) -> np.ndarray:
    """Candidate inducing points: a grid over ``box`` ∪ bbox(X), widened by the margin.

    Returns
    -------
    ndarray of shape (c, 2)
    """
    margin = MARGIN_LENGTHSCALES * lengthscale
    xmin = min(box[0], float(X[:, 0].min())) - margin
    xmax = max(box[1], float(X[:, 0].max())) + margin
    ymin = min(box[2], float(X[:, 1].min())) - margin
    ymax = max(box[3], float(X[:, 1].max())) + margin
    step = lengthscale / GRID_PER_LENGTHSCALE
    nx = max(2, math.ceil((xmax - xmin) / step) + 1)
    ny = max(2, math.ceil((ymax - ymin) / step) + 1)
    gx, gy = np.meshgrid(np.linspace(xmin, xmax, nx), np.linspace(ymin, ymax, ny))
    return np.stack([gx.ravel(), gy.ravel()], axis=1)


def pivoted_cholesky(
    C: np.ndarray, variance: float, lengthscale: float, tol: float, max_rank: int
) -> tuple[np.ndarray, np.ndarray, float, np.ndarray]:
    """Greedy pivoted Cholesky of the prior ``k(C, C)``.

    Parameters
    ----------
    C : ndarray of shape (c, 2)
    tol : float
        Stop when every residual variance is at most ``tol`` (m²).
    max_rank : int

    Returns
    -------
    pivots : ndarray of int, shape (M,)
    L : ndarray of shape (M, M)
        Lower-triangular Cholesky factor of ``k(C[pivots], C[pivots])``.
    residual : float
        Largest residual variance left on C.
    history : ndarray of shape (M,)
        ``history[j]``: the largest residual variance before pivot j was taken,
        so the first k pivots leave ``history[k]`` (``residual`` for k = M).
    """
    c = C.shape[0]
    max_rank = min(max_rank, c)
    rows = np.empty((max_rank, c))  # Gᵀ: row j is the j-th Nyström column
    d = np.full(c, float(variance))
    pivots: list[int] = []
    history: list[float] = []
    for j in range(max_rank):
        i = int(np.argmax(d))
        if d[i] <= tol:
            break
        pivots.append(i)
        history.append(float(d[i]))
        row = se_kernel(C[i : i + 1], C, variance, lengthscale)[0]
        if j:
            row -= rows[:j, i] @ rows[:j]
        row /= math.sqrt(d[i])
        rows[j] = row
        d -= row * row
        d[pivots] = 0.0
    M = len(pivots)
    piv = np.asarray(pivots, dtype=np.intp)
    L = np.tril(rows[:M, piv].T)
    return piv, L, float(d.max()) if c else 0.0, np.asarray(history)


@dataclass(frozen=True)
class LowRankBasis:
    """A built low-rank basis and the figures that say how far it can be trusted.

    Attributes
    ----------
    basis : PosteriorBasis
    relative_perturbation : float
        ``N ε / min(noise)``: the neglected prior covariance relative to the
        smallest measurement variance.
    log_marginal_likelihood : float
        Of the Nyström model (Woodbury), nats.
    information_rtol : float
        The whitener's directions with ``a`` at most this were dropped: every
        posterior covariance is overstated by at most a factor ``1 +`` this.
    """

    basis: PosteriorBasis
    relative_perturbation: float
    log_marginal_likelihood: float
    information_rtol: float = 0.0


def lowrank_bases(
    X: np.ndarray,
    resid: np.ndarray,
    noise: np.ndarray,
    variance: float,
    lengthscale: float,
    box: tuple[float, float, float, float],
    *,
    rtol: float = DEFAULT_LOWRANK_RTOL,
    max_rank: int = 4000,
    budgets: tuple[float, ...] = (0.0,),
    information_rtols: tuple[float, ...] | None = None,
    memory_limit: int = 2 * 1024**3,
) -> list[LowRankBasis | None]:
    """Low-rank bases at several perturbation budgets from one pivoted Cholesky.

    The greedy pivot order does not depend on the tolerance, so a looser basis
    is a prefix of a tighter one: its first k pivots, the leading k×k block of
    the Cholesky factor and the first k columns of the Nyström factor. Each
    entry is ``None`` where that basis would be larger or less exact than N.

    Parameters
    ----------
    X : ndarray of shape (N, 2)
        Training points.
    resid : ndarray of shape (N,)
        ``y - m(X)``.
    noise : ndarray of shape (N,)
        Per-point variance including the noise floor, m².
    box : tuple of float
        ``(xmin, xmax, ymin, ymax)`` that predictions will be asked for (the workspace).
    rtol : float
        Residual prior variance always allowed, relative to ``variance``.
    max_rank : int
        Largest M tried; a basis that needs more is not built.
    budgets : tuple of float
        Per basis, its pivots stop at ``ε = budget · min(noise) / N`` (if larger
        than ``rtol · variance``; at most ``MAX_RESIDUAL_RTOL · variance``): the
        neglected covariance is then that share of the smallest noise variance.
        0: ``ε = rtol · variance``. A basis is accepted while ``N ε' / min(noise)``
        (ε' measured on the training points) is at most ``max(1e-4, 2 · budget)``.
    information_rtols : tuple of float, optional
        Per basis, its whitener drops the directions with ``a ≤`` this
        (``LowRankBasis.information_rtol``); default 0 for every basis (all kept).
    memory_limit : int
        Bytes; a basis whose build could need more is not attempted.
    """
    N = X.shape[0]
    min_noise = float(np.min(noise))
    tols = [
        variance * max(rtol, min(b * min_noise / (N * variance), MAX_RESIDUAL_RTOL))
        for b in budgets
    ]
    C = covering_grid(X, box, lengthscale)
    # A basis of more than PIVOT_SHARE · N points would not pay for itself: stop there.
    rank_cap = min(max_rank, math.ceil(PIVOT_SHARE * N), C.shape[0])
    # Pivot rows (c, M), k(Z, X) and G (2 N M), W and its work copies (4 M²).
    need = 8 * rank_cap * (C.shape[0] + 2 * N + 4 * rank_cap)
    if need > memory_limit:
        log.info("low-rank basis not tried: %.2f GiB > limit", need / 1024**3)
        return [None] * len(budgets)
    piv, L_B, grid_resid, history = pivoted_cholesky(C, variance, lengthscale, min(tols), rank_cap)
    Z = C[piv]
    # Nyström factor of the training covariance, K ≈ G Gᵀ with G = k(X, Z) L_B⁻ᵀ.
    G = linalg.solve_triangular(L_B, se_kernel(Z, X, variance, lengthscale), lower=True)  # (M, N)
    G = G.T  # (N, M)
    left = np.append(history, grid_resid)  # left[k]: residual after k pivots
    # Between grid points the residual can be larger than on them: where a coarse
    # grid is nearly used up (long lengthscales, many training points) the tightest
    # basis would fail its own check on the training points. Continue its pivoted
    # Cholesky on the training points themselves until it passes (with a factor 2).
    M_grid = piv.size
    tight = int(np.argmin(tols))
    accept = max(1e-4, 2 * budgets[tight]) * min_noise / N
    if M_grid and left[M_grid] <= tols[tight]:
        Z, L_B, G = _refine_on_training(
            X, Z, L_B, G, variance, lengthscale, accept, 0.5 * accept, rank_cap
        )
    if information_rtols is None:
        information_rtols = (0.0,) * len(budgets)
    out: list[LowRankBasis | None] = []
    for budget, tol, info in zip(budgets, tols, information_rtols, strict=True):
        k = int(np.argmax(left <= tol)) if np.any(left <= tol) else -1
        if k == M_grid:  # the whole grid basis, with its refinement if any
            k = Z.shape[0]
        if k < 1:
            out.append(None)
            continue
        out.append(
            _nystrom(
                Z[:k],
                L_B[:k, :k],
                G[:, :k],
                resid,
                noise,
                variance,
                tol,
                max(1e-4, 2 * budget),
                info,
            )
        )
    return out


def _refine_on_training(
    X: np.ndarray,
    Z: np.ndarray,
    L_B: np.ndarray,
    G: np.ndarray,
    variance: float,
    lengthscale: float,
    trigger: float,
    target: float,
    rank_cap: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """More pivots among the training points where their residual exceeds ``trigger``.

    Greedy pivoted Cholesky steps on ``K(X, X)`` continued from the basis ``Z``
    (a pivot's Nyström row is its row of ``G``), until no training point keeps
    more than ``target`` of prior variance or the basis reaches ``rank_cap``.

    Returns
    -------
    Z : ndarray of shape (M', 2)
    L_B : ndarray of shape (M', M')
    G : ndarray of shape (N, M')
    """
    d = variance - np.einsum("ij,ij->i", G, G)
    if float(d.max()) <= trigger:
        return Z, L_B, G
    N, M = G.shape
    cap = min(rank_cap, N)
    cols = [G]
    new: list[np.ndarray] = []  # new columns of G, each (N,)
    pivots: list[int] = []
    while M + len(pivots) < cap:
        i = int(np.argmax(d))
        if d[i] <= target:
            break
        col = se_kernel(X, X[i : i + 1], variance, lengthscale)[:, 0]
        col -= G @ G[i]
        for c in new:
            col -= c * c[i]
        col /= math.sqrt(d[i])
        new.append(col)
        pivots.append(i)
        d -= col * col
        d[pivots] = 0.0
    if not pivots:
        return Z, L_B, G
    log.info("low-rank basis: %d pivots added on the training points", len(pivots))
    G_new = np.stack(new, axis=1)  # (N, k)
    cols.append(G_new)
    k = len(pivots)
    L_new = np.zeros((M + k, M + k))
    L_new[:M, :M] = L_B
    L_new[M:, :M] = G[pivots]
    L_new[M:, M:] = np.tril(G_new[pivots])
    return np.concatenate([Z, X[pivots]]), L_new, np.concatenate(cols, axis=1)


def lowrank_basis(
    X: np.ndarray,
    resid: np.ndarray,
    noise: np.ndarray,
    variance: float,
    lengthscale: float,
    box: tuple[float, float, float, float],
    *,
    perturbation_budget: float = 0.0,
    **kwargs: float,
) -> LowRankBasis | None:
    """:func:`lowrank_bases` for one budget."""
    return lowrank_bases(
        X, resid, noise, variance, lengthscale, box, budgets=(perturbation_budget,), **kwargs
    )[0]


def _nystrom(
    Z: np.ndarray,
    L_B: np.ndarray,
    G: np.ndarray,
    resid: np.ndarray,
    noise: np.ndarray,
    variance: float,
    tol: float,
    max_perturbation: float,
    information_rtol: float = 0.0,
) -> LowRankBasis | None:
    """The Nyström model's exact posterior basis (Woodbury), or ``None`` if too perturbed.

    The whitener keeps the directions with ``a > information_rtol`` only; ``β`` keeps all.
    """
    N, M = G.shape
    eps = float(np.max(variance - np.einsum("ij,ij->i", G, G)))
    eps = max(eps, 0.0)
    min_noise = float(np.min(noise))
    pert = math.inf if min_noise <= 0 else N * max(eps, tol) / min_noise
    if pert > max_perturbation:
        log.info("low-rank basis refused: perturbation %.3g > %.3g", pert, max_perturbation)
        return None
    Gs = G / np.sqrt(noise)[:, None]
    A = Gs.T @ Gs  # (M, M), Gᵀ D⁻¹ G
    a, U = linalg.eigh(A, check_finite=False)
    a = np.maximum(a, 0.0)
    # Σ = k - gᵀ (I - (I+A)⁻¹) g with g = L_B⁻¹ k(Z, ·); I - (I+A)⁻¹ = U diag(a/(1+a)) Uᵀ.
    Linv = linalg.solve_triangular(L_B, np.eye(M), lower=True)
    # Directions with a ≤ information_rtol are treated as uninformed by the data:
    # their weights' posterior variance 1/(1+a) becomes 1, a factor ≤ 1 + rtol.
    keep = a > information_rtol if information_rtol > 0 else np.ones(M, dtype=bool)
    W = (np.sqrt(a[keep] / (1.0 + a[keep]))[:, None] * U[:, keep].T) @ Linv  # (r, M)
    b = Gs.T @ (resid / np.sqrt(noise))  # Gᵀ D⁻¹ r
    ub = U.T @ b
    beta = Linv.T @ (U @ (ub / (1.0 + a)))
    # Woodbury: rᵀ (GGᵀ + D)⁻¹ r and log det (GGᵀ + D).
    quad = float(resid @ (resid / noise)) - float(ub @ (ub / (1.0 + a)))
    logdet = float(np.sum(np.log1p(a))) + float(np.sum(np.log(noise)))
    lml = -0.5 * quad - 0.5 * logdet - 0.5 * N * math.log(2 * math.pi)
    basis = PosteriorBasis(
        route="lowrank",
        points=Z,
        alpha=beta,
        whitener=_DenseWhitener(W),
        error_bound=eps,
    )
    return LowRankBasis(
        basis=basis,
        relative_perturbation=pert,
        log_marginal_likelihood=lml,
        information_rtol=information_rtol,
    )
