"""Expected centre of mass and torque scale (SPEC §4) against an sklearn-built reference."""

from __future__ import annotations

import numpy as np
import pytest
from builders import ellipse_observations
from scipy.stats import norm
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import RBF, ConstantKernel

from graspbandit.workers.gpis import GPIS
from graspbandit.workers.mass import (
    TAIL_SDS,
    mass_properties,
    occupancy_probability,
    posterior_sd_bound,
)


def test_center_of_mass_and_torque_scale_match_independent_reference() -> None:
    obs = ellipse_observations(n=21)
    gp = GPIS(seed=0).fit(obs)
    p = gp.params_
    X, y, noise = obs.training_set()
    ref = GaussianProcessRegressor(
        ConstantKernel(p.variance, "fixed") * RBF(p.lengthscale, "fixed"),
        alpha=noise + p.noise_floor,
        optimizer=None,
    )
    ref.fit(X, y - p.mean(X))
    cells = obs.workspace.cell_centers()
    mu, sd = ref.predict(cells, return_std=True)
    P = norm.cdf(-(mu + p.mean(cells)) / sd)
    z = (P[:, None] * cells).sum(0) / P.sum()
    rho = np.max(np.linalg.norm(cells[P >= 0.5] - z, axis=1))
    mp = mass_properties(gp)
    np.testing.assert_allclose(mp.occupancy.ravel(), P, atol=1e-7)
    np.testing.assert_allclose(mp.center_of_mass, z, atol=1e-9)
    assert abs(mp.torque_scale - rho) < 1e-9


def test_symmetric_object_has_central_mass_and_its_radius_as_torque_scale() -> None:
    n = 25
    h = 0.3 / (n - 1)
    gx, gy = np.meshgrid(np.arange(n) * h, np.arange(n) * h)
    from graspbandit.workers.observations import GridObservations

    obs = GridObservations.create(np.hypot(gx - 0.15, gy - 0.15) - 0.07, [0, 0], h, noise=1e-6)
    mp = mass_properties(GPIS(variance=1e-3, lengthscale=0.05, noise_floor=1e-6).fit(obs))
    np.testing.assert_allclose(mp.center_of_mass, [0.15, 0.15], atol=1e-3)
    assert 0.07 - 1.5 * h < mp.torque_scale <= 0.07 + 1e-9


def test_empty_workspace_falls_back_to_half_diagonal() -> None:
    from graspbandit.workers.observations import GridObservations

    obs = GridObservations.create(np.full((10, 10), 0.5), [0, 0], 0.01, noise=1e-6)
    gp = GPIS(mean="zero", variance=1e-3, lengthscale=0.02, noise_floor=0.0).fit(obs)
    assert np.all(occupancy_probability(gp) < 0.5)
    assert mass_properties(gp).torque_scale == 0.5 * obs.workspace.diagonal


# ------------------------------------------------ σ only near the surface (#15)
def _bundled(name: str, n: int, setup: str) -> GPIS:
    from graspbandit.workers.objects import make_object

    return GPIS(seed=0, setup=setup).fit(make_object(name, n).observations, time_budget_s=0.05)


ROUTES = [("tape_roll", 48, "lowrank"), ("glyph:&", 48, "lowrank"), ("marker", 21, "exact")]


@pytest.mark.parametrize(("name", "n", "setup"), ROUTES)
def test_the_sd_bound_is_never_below_the_posterior_sd(name: str, n: int, setup: str) -> None:
    gp = _bundled(name, n, setup)
    cells = gp.workspace_.cell_centers()
    _, sd = gp.predict(cells, return_std=True)
    bound = posterior_sd_bound(gp, cells)
    assert np.all(bound >= sd)
    assert np.all(bound <= np.sqrt(gp.params_.variance) * (1 + 1e-6))


@pytest.mark.parametrize(("name", "n", "setup"), ROUTES)
def test_skipping_far_cells_matches_sigma_on_every_cell(name: str, n: int, setup: str) -> None:
    gp = _bundled(name, n, setup)
    fast, ref = mass_properties(gp), mass_properties(gp, exact=True)
    # Φ(-TAIL_SDS) per skipped cell is the documented tolerance.
    assert np.max(np.abs(fast.occupancy - ref.occupancy)) <= norm.cdf(-TAIL_SDS)
    np.testing.assert_allclose(fast.center_of_mass, ref.center_of_mass, rtol=0, atol=1e-12)
    assert fast.torque_scale == ref.torque_scale


class _CountingBasis:
    """A posterior basis that counts the columns it whitens (σ evaluations)."""

    def __init__(self, basis: object) -> None:
        self._basis = basis
        self.columns = 0

    def __getattr__(self, name: str) -> object:
        return getattr(self._basis, name)

    def whiten(self, C: np.ndarray) -> np.ndarray:
        self.columns += C.shape[1]
        return self._basis.whiten(C)


def test_far_cells_take_the_indicator_without_a_posterior_sd() -> None:
    gp = _bundled("tape_roll", 48, "lowrank")
    counting = _CountingBasis(gp.basis_)
    gp.basis_ = counting
    n = gp.workspace_.cell_centers().shape[0]
    mass_properties(gp, exact=True)
    assert counting.columns == n
    counting.columns = 0
    occupancy_probability(gp)
    # Most of the workspace is many σ from the surface: at most half the cells need σ.
    assert 0 < counting.columns <= 0.5 * n
