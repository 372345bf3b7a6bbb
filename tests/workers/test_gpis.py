"""GPIS posterior, likelihood and fit, checked against scikit-learn and finite differences."""

from __future__ import annotations

import json

import numpy as np
import pytest
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import RBF, ConstantKernel

from graspbandit.workers.errors import ValidationError
from graspbandit.workers.gpis import GPIS, GPParams
from graspbandit.workers.linalg import psd_factor
from graspbandit.workers.means import PriorMean, estimate_radial
from graspbandit.workers.observations import GridObservations, PointObservations, Workspace

S2, ELL = 2.5e-3, 0.06


def _disk_grid(n: int = 15, noise: float | np.ndarray = 1e-4, seed: int = 0) -> GridObservations:
    h = 0.3 / (n - 1)
    xs = np.arange(n) * h
    gx, gy = np.meshgrid(xs, xs)
    sdf = np.hypot(gx - 0.14, gy - 0.16) - 0.08
    rng = np.random.default_rng(seed)
    observed = np.ones((n, n), bool)
    observed[: n // 3, : n // 3] = False  # an occluded corner
    return GridObservations.create(
        sdf + rng.normal(0, 0.005, sdf.shape), [0.0, 0.0], h, observed=observed, noise=noise
    )


def _sklearn(obs: GridObservations, mean: PriorMean, noise_floor: float):
    X, y, noise = obs.training_set()
    kernel = ConstantKernel(S2, "fixed") * RBF(ELL, "fixed")
    gpr = GaussianProcessRegressor(
        kernel, alpha=noise + noise_floor, optimizer=None, normalize_y=False
    )
    return gpr.fit(X, y - mean(X))


@pytest.mark.parametrize(
    "mean",
    [
        PriorMean("zero"),
        PriorMean("constant", value=0.03),
        PriorMean("radial", center=[0.15, 0.15], radius=0.07),
    ],
)
def test_posterior_matches_sklearn(mean: PriorMean) -> None:
    rng = np.random.default_rng(1)
    obs = _disk_grid(noise=rng.uniform(1e-5, 1e-3, (15, 15)))
    gp = GPIS(mean=mean, variance=S2, lengthscale=ELL, noise_floor=1e-6).fit(obs)
    ref = _sklearn(obs, mean, 1e-6)
    P = rng.uniform(0, 0.3, (40, 2))
    mu, cov = gp.predict(P, return_cov=True)
    mu_ref, cov_ref = ref.predict(P, return_cov=True)
    np.testing.assert_allclose(mu, mu_ref + mean(P), rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(cov, cov_ref, rtol=1e-8, atol=1e-8 * S2)
    assert gp.log_marginal_likelihood_value_ == pytest.approx(
        ref.log_marginal_likelihood_value_, rel=1e-8
    )


def test_std_is_the_diagonal_of_the_covariance() -> None:
    gp = GPIS(variance=S2, lengthscale=ELL, noise_floor=1e-6).fit(_disk_grid())
    P = np.random.default_rng(2).uniform(0, 0.3, (30, 2))
    _, sd = gp.predict(P, return_std=True)
    _, cov = gp.predict(P, return_cov=True)
    np.testing.assert_allclose(sd**2, np.diag(cov), rtol=1e-9, atol=1e-14)


def test_gradient_posterior_matches_finite_differences() -> None:
    gp = GPIS(variance=S2, lengthscale=ELL, noise_floor=1e-6).fit(_disk_grid())
    P = np.array([[0.05, 0.2], [0.14, 0.07], [0.25, 0.25]])
    L = len(P)
    mu, cov = gp.predict_joint(P)
    eps = 1e-5
    E = np.eye(2) * eps

    def value_cov(A: np.ndarray, B: np.ndarray) -> np.ndarray:
        _, C = gp.predict(np.vstack([A, B]), return_cov=True)
        return C[: len(A), len(A) :]

    for a in range(2):
        fd_mean = (gp.predict(P + E[a]) - gp.predict(P - E[a])) / (2 * eps)
        np.testing.assert_allclose(mu[(a + 1) * L : (a + 2) * L], fd_mean, rtol=1e-5, atol=1e-8)
        # cov(∂_a f(p), f(p')) = ∂/∂p_a cov(f(p), f(p'))
        fd_gf = (value_cov(P + E[a], P) - value_cov(P - E[a], P)) / (2 * eps)
        np.testing.assert_allclose(
            cov[(a + 1) * L : (a + 2) * L, :L], fd_gf, rtol=1e-4, atol=1e-6 * S2 / ELL
        )
        for b in range(2):
            fd_gg = (
                value_cov(P + E[a], P + E[b])
                - value_cov(P + E[a], P - E[b])
                - value_cov(P - E[a], P + E[b])
                + value_cov(P - E[a], P - E[b])
            ) / (4 * eps**2)
            np.testing.assert_allclose(
                cov[(a + 1) * L : (a + 2) * L, (b + 1) * L : (b + 2) * L],
                fd_gg,
                rtol=1e-3,
                atol=1e-4 * S2 / ELL**2,
            )
    np.testing.assert_allclose(mu[:L], gp.predict(P), rtol=1e-12)


def test_radial_mean_estimated_as_spec_says() -> None:
    obs = _disk_grid()
    X, y, _ = obs.training_set()
    gp = GPIS(variance=S2, lengthscale=ELL, noise_floor=1e-6).fit(obs)
    center = X[y < 0].mean(axis=0)
    radius = np.median(np.linalg.norm(X - center, axis=1) - y)
    np.testing.assert_allclose(gp.params_.mean.center, center)
    assert gp.params_.mean.radius == pytest.approx(radius)
    # With no negative value the centre is the mean of all points.
    c, _ = estimate_radial(X, np.abs(y) + 1)
    np.testing.assert_allclose(c, X.mean(axis=0))


def test_fit_increases_likelihood_and_its_gradient_is_analytic() -> None:
    # An ellipse, so the radial mean leaves structure for the kernel to explain.
    n = 13
    h = 0.3 / (n - 1)
    gx, gy = np.meshgrid(np.arange(n) * h, np.arange(n) * h)
    sdf = np.hypot((gx - 0.15) / 1.6, gy - 0.15) - 0.05
    sdf += np.random.default_rng(0).normal(0, 0.002, sdf.shape)
    obs = GridObservations.create(sdf, [0, 0], h, noise=1e-6)
    fitted = GPIS(seed=3).fit(obs)
    p = fitted.params_
    best = fitted.log_marginal_likelihood_value_
    for factor in (0.7, 1.4):
        for name in ("variance", "lengthscale"):
            worse = GPParams(**{**p.__dict__, name: getattr(p, name) * factor})
            assert fitted.log_marginal_likelihood(worse) <= best + 1e-6
    # Analytic gradient of the likelihood against central differences (log space).
    from graspbandit.workers.gpis import _lml_and_grad

    X, y, noise = obs.training_set()
    D2 = np.sum((X[:, None] - X[None]) ** 2, -1)
    vals = {"variance": 3e-3, "lengthscale": 0.05, "noise_floor": 2e-5}
    free = ["variance", "lengthscale", "noise_floor"]
    resid = y - p.mean(X)
    _, grad = _lml_and_grad(D2, resid, noise, vals, free, False)
    for i, name in enumerate(free):
        h = 1e-6
        up = dict(vals, **{name: vals[name] * np.exp(h)})
        dn = dict(vals, **{name: vals[name] * np.exp(-h)})
        fd = (
            _lml_and_grad(D2, resid, noise, up, [], False)[0]
            - _lml_and_grad(D2, resid, noise, dn, [], False)[0]
        ) / (2 * h)
        assert grad[i] == pytest.approx(fd, rel=1e-4, abs=1e-6)


def test_hyperparameters_recovered_from_gp_draws() -> None:
    # Draw data from a known GP; maximum likelihood should land near the truth.
    rng = np.random.default_rng(4)
    n = 20
    ws = Workspace(origin=[0, 0], resolution=0.3 / (n - 1), size=(n, n))
    X = ws.cell_centers()
    K = S2 * np.exp(-0.5 * np.sum((X[:, None] - X[None]) ** 2, -1) / ELL**2)
    f = psd_factor(K + 1e-10 * np.eye(len(X))).factor @ rng.standard_normal(len(X))
    y = f + rng.normal(0, 0.005, len(X))
    obs = GridObservations.create(y.reshape(n, n), [0, 0], ws.resolution, noise=0.005**2)
    p = GPIS(mean="zero", seed=0).fit(obs).params_
    assert 0.5 * ELL < p.lengthscale < 2 * ELL
    assert 0.2 * S2 < p.variance < 5 * S2


def test_constant_mean_is_fitted_by_maximum_likelihood() -> None:
    """The fitted constant is the likelihood's maximiser, not merely inside its search range.

    For fixed kernel hyperparameters the maximum-likelihood constant mean has a
    closed form, the generalised least-squares estimate ``1ᵀK⁻¹y / 1ᵀK⁻¹1``; at
    the joint optimum the fitted constant must equal it for the fitted kernel,
    and moving the constant or any free hyperparameter must lower the likelihood.
    """
    obs = _disk_grid(n=13)
    gp = GPIS(mean={"kind": "constant"}, lengthscale=ELL, seed=0).fit(obs)
    p = gp.params_
    assert p.mean.kind == "constant" and p.mean.value is not None
    X, y, noise = obs.training_set()
    d2 = np.sum((X[:, None, :] - X[None, :, :]) ** 2, axis=-1)
    K = p.variance * np.exp(-0.5 * d2 / p.lengthscale**2) + np.diag(noise + p.noise_floor)
    ones = np.ones(len(y))
    gls = float(ones @ np.linalg.solve(K, y) / (ones @ np.linalg.solve(K, ones)))
    spread = float(y.max() - y.min())
    assert p.mean.value == pytest.approx(gls, abs=1e-4 * spread)
    best = gp.log_marginal_likelihood()
    for step in (-0.05, 0.05):
        moved = PriorMean("constant", value=p.mean.value + step * spread)
        assert gp.log_marginal_likelihood(GPParams(**{**p.__dict__, "mean": moved})) < best
    for factor in (0.7, 1.4):  # the variance is free and interior (lengthscale fixed)
        worse = GPParams(**{**p.__dict__, "variance": p.variance * factor})
        assert gp.log_marginal_likelihood(worse) < best, factor
    # The noise floor sits at its lower bound (the noise is known): raising it cannot help.
    more = GPParams(**{**p.__dict__, "noise_floor": max(p.noise_floor * 1e3, 1e-9)})
    assert gp.log_marginal_likelihood(more) <= best + 1e-9


def test_fitted_record_rebuilds_the_same_posterior() -> None:
    obs = _disk_grid(n=13)
    gp = GPIS(seed=1).fit(obs)
    record = json.loads(json.dumps(gp.params_.to_dict()))
    assert set(record) == {"mean", "variance", "lengthscale", "noise_floor"}
    again = GPIS.from_params(record).fit(obs)
    P = np.random.default_rng(0).uniform(0, 0.3, (20, 2))
    np.testing.assert_array_equal(gp.predict(P), again.predict(P))


def test_point_observations_match_grid_observations() -> None:
    grid = _disk_grid(n=13)
    X, y, noise = grid.training_set()
    pts = PointObservations.create(X, y, grid.workspace, noise=noise)
    a = GPIS(variance=S2, lengthscale=ELL, noise_floor=0.0).fit(grid)
    b = GPIS(variance=S2, lengthscale=ELL, noise_floor=0.0).fit(pts)
    P = np.random.default_rng(0).uniform(0, 0.3, (10, 2))
    np.testing.assert_allclose(a.predict(P), b.predict(P))


def test_singular_covariance_is_handled() -> None:
    # Duplicate, noise-free points make K exactly singular: jitter must rescue it.
    ws = Workspace(origin=[0, 0], resolution=0.01, size=(10, 10))
    X = np.repeat(np.random.default_rng(0).uniform(0, 0.09, (20, 2)), 3, axis=0)
    obs = PointObservations.create(X, np.linalg.norm(X - 0.045, axis=1) - 0.02, ws, noise=0.0)
    gp = GPIS(mean="zero", variance=1e-3, lengthscale=0.03, noise_floor=0.0).fit(obs)
    assert gp.factor_.jitter > 0 or gp.factor_.method == "eigen"
    assert np.all(np.isfinite(gp.predict(X[:5], return_std=True)[1]))


def test_psd_factor_eigen_fallback_on_rank_deficient_matrix() -> None:
    rng = np.random.default_rng(0)
    B = rng.normal(size=(30, 4))
    K = B @ B.T  # rank 4
    F = psd_factor(K, jitter_schedule=(0.0,))
    assert F.method == "eigen" and F.rank == 4
    np.testing.assert_allclose(F.factor @ F.factor.T, K, atol=1e-10)
    b = K @ rng.normal(size=30)
    np.testing.assert_allclose(K @ F.solve(b), b, atol=1e-8)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"sdf": [[0, 1], [1]]}, "observations.sdf"),
        ({"sdf": [[0, np.nan], [1, 1]]}, "observations.sdf"),
        ({"sdf": [[0, np.inf], [1, 1]]}, "observations.sdf"),
        ({"noise": -1.0}, "observations.noise"),
        ({"noise": [[1.0, 1.0]]}, "observations.noise"),
        ({"observed": [[True, False]]}, "observations.observed"),
        ({"observed": [[False, False], [False, False]]}, "observations.observed"),
        ({"resolution": 0.0}, "workspace.resolution"),
        ({"resolution": -0.1}, "workspace.resolution"),
        ({"resolution": 5e-324}, "workspace.resolution"),
        ({"origin": [0.0]}, "workspace.origin"),
    ],
)
def test_bad_grid_observations_name_the_field(kwargs: dict, field: str) -> None:
    args = {"sdf": [[0.1, 0.2], [-0.1, 0.3]], "origin": [0, 0], "resolution": 0.1} | kwargs
    with pytest.raises(ValidationError) as err:
        GridObservations.create(**args)
    assert err.value.field == field


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"points": []}, "observations.points"),
        ({"points": [[0, 0, 0]]}, "observations.points"),
        ({"values": [0.1, 0.2]}, "observations.values"),
        ({"noise": [0.1, -0.1, 0.0]}, "observations.noise"),
    ],
)
def test_bad_point_observations_name_the_field(kwargs: dict, field: str) -> None:
    ws = {"origin": [0, 0], "resolution": 0.1, "size": [5, 5]}
    args = {
        "points": [[0, 0], [0.1, 0], [0, 0.1]],
        "values": [0.1, 0.0, -0.1],
        "workspace": ws,
    } | kwargs
    with pytest.raises(ValidationError) as err:
        PointObservations.create(**args)
    assert err.value.field == field


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"variance": -1.0}, "gp.variance"),
        ({"lengthscale": 0.0}, "gp.lengthscale"),
        ({"noise_floor": -1e-9}, "gp.noise_floor"),
        ({"mean": {"kind": "cubic"}}, "gp.mean.kind"),
        ({"mean": {"kind": "radial", "center": [0, np.nan]}}, "gp.mean.center"),
    ],
)
def test_bad_gp_parameters_name_the_field(kwargs: dict, field: str) -> None:
    with pytest.raises(ValidationError) as err:
        GPIS(**kwargs)
    assert err.value.field == field
