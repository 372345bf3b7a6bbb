"""The low-rank posterior basis: its whitener's dropped directions and its refinement.

Two steps of ``workers/lowrank.py`` are checked against what they claim:

* dropping the whitener's directions with ``a ≤ τ`` overstates the joint
  covariance of any values and gradients by at most the factor ``1 + τ`` in
  Loewner order (``Σ₀ ≤ Σ_τ ≤ (1 + τ) Σ₀``), the posterior mean unchanged;
* the pivoted Cholesky continued on the training points gives the Cholesky
  factor and the Nyström factor a direct computation gives, and leaves no
  training point above its target.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
import pytest
from scipy import linalg

from graspbandit.workers.gpis import GPIS
from graspbandit.workers.kernel import se_joint_prior, se_kernel, se_value_gradient_cross
from graspbandit.workers.lowrank import (
    LINE_INFORMATION_RTOL,
    LINE_PERTURBATION_BUDGET,
    _refine_on_training,
    lowrank_bases,
)
from graspbandit.workers.objects import make_object


def _joint(basis, P: np.ndarray, variance: float, lengthscale: float) -> np.ndarray:
    """Joint posterior covariance of ``[f, ∂xf, ∂yf]`` at P (q, 2) from a basis: (3q, 3q)."""
    cross = se_value_gradient_cross(P, basis.points, variance, lengthscale)
    V = basis.whiten(cross.reshape(3 * P.shape[0], -1).T)
    return se_joint_prior(P, variance, lengthscale) - V.T @ V


@lru_cache(maxsize=1)
def _tape_roll() -> tuple[GPIS, tuple[float, float, float, float]]:
    obs = make_object("tape_roll", 25).observations
    return GPIS(seed=0).fit(obs), obs.workspace.extent


@pytest.mark.parametrize("tau", [LINE_INFORMATION_RTOL, 0.05])
def test_dropped_directions_overstate_every_covariance_by_at_most_tau(tau: float) -> None:
    gp, extent = _tape_roll()
    p = gp.params_
    X = gp.X_train_
    full, cut = lowrank_bases(
        X,
        gp.y_train_ - p.mean(X),
        gp.noise_,
        p.variance,
        p.lengthscale,
        extent,
        budgets=(LINE_PERTURBATION_BUDGET, LINE_PERTURBATION_BUDGET),
        information_rtols=(0.0, tau),
    )
    assert cut.basis.whitener.W.shape[0] < full.basis.whitener.W.shape[0]
    np.testing.assert_array_equal(cut.basis.alpha, full.basis.alpha)  # the mean keeps all
    # Scattered points (values and gradients), well separated so Σ₀ is well conditioned.
    P = np.random.default_rng(3).uniform(-0.02, 0.32, size=(24, 2))
    S0 = _joint(full.basis, P, p.variance, p.lengthscale)
    St = _joint(cut.basis, P, p.variance, p.lengthscale)
    # Generalised eigenvalues of (Σ_τ − Σ₀, Σ₀) lie in [0, τ].
    lam = linalg.eigh(St - S0, S0, eigvals_only=True)
    assert lam.min() >= -1e-9
    assert lam.max() <= tau * (1 + 1e-6)
    assert lam.max() > 0.01 * tau  # the dropped directions are not all empty
    d0, dt = np.diag(S0), np.diag(St)
    assert np.all(dt >= d0 * (1 - 1e-9)) and np.all(dt <= d0 * (1 + tau) + 1e-18)


def test_refinement_on_the_training_points_matches_a_direct_factorisation() -> None:
    rng = np.random.default_rng(5)
    s2, ell = 2.0, 0.3
    X = rng.uniform(0.0, 1.0, size=(300, 2))
    Z = np.stack(np.meshgrid(np.linspace(0, 1, 3), np.linspace(0, 1, 3)), axis=-1).reshape(-1, 2)
    L_B = linalg.cholesky(se_kernel(Z, Z, s2, ell), lower=True)
    G = linalg.solve_triangular(L_B, se_kernel(Z, X, s2, ell), lower=True).T
    target = 1e-6 * s2
    Z2, L2, G2 = _refine_on_training(X, Z, L_B, G, s2, ell, 0.0, target, 200)
    k = Z2.shape[0] - Z.shape[0]
    assert 0 < k and Z2.shape[0] < 200
    np.testing.assert_array_equal(Z2[:9], Z)
    assert all(np.any(np.all(X == z, axis=1)) for z in Z2[9:])  # new pivots are training points
    K = se_kernel(Z2, Z2, s2, ell)
    np.testing.assert_allclose(L2 @ L2.T, K, atol=1e-10 * s2)
    assert np.allclose(L2, np.tril(L2))
    direct = linalg.solve_triangular(L2, se_kernel(Z2, X, s2, ell), lower=True).T
    np.testing.assert_allclose(G2, direct, atol=1e-7 * np.sqrt(s2))
    assert np.max(s2 - np.einsum("ij,ij->i", G2, G2)) <= target * (1 + 1e-6)
    # Nothing to do when the trigger is met already.
    Z3, _, G3 = _refine_on_training(X, Z2, L2, G2, s2, ell, 2 * target, target, 200)
    assert Z3 is Z2 and G3 is G2
