"""Expected centre of mass and torque scale (SPEC §4) against an sklearn-built reference."""

from __future__ import annotations

import numpy as np
from builders import ellipse_observations
from scipy.stats import norm
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import RBF, ConstantKernel

from graspbandit.workers.gpis import GPIS
from graspbandit.workers.mass import mass_properties, occupancy_probability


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
