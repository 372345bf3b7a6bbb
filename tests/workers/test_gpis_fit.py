"""The fast hyperparameter fit against more starts, and the radial mean about a given centre."""

from __future__ import annotations

import numpy as np
import pytest

from graspbandit.workers.gpis import GPIS
from graspbandit.workers.objects import OBJECT_NAMES, make_object


def _check_fit(name: str) -> None:
    obs = make_object(name, 25).observations
    fast = GPIS(seed=0, setup="exact").fit(obs)
    more = GPIS(seed=0, setup="exact", n_restarts=2).fit(obs)
    # Both likelihoods on the whole training set.
    assert fast.log_marginal_likelihood() >= more.log_marginal_likelihood(more.params_) - 1.0


@pytest.mark.parametrize("name", OBJECT_NAMES[:2])
def test_default_fit_is_within_one_nat_of_a_three_start_fit(name: str) -> None:
    _check_fit(name)


@pytest.mark.slow
@pytest.mark.parametrize("name", OBJECT_NAMES[2:])
def test_default_fit_is_within_one_nat_of_a_three_start_fit_on_every_object(name: str) -> None:
    _check_fit(name)


def test_radial_radius_is_estimated_about_the_given_center() -> None:
    obs = make_object("stapler", 25).observations
    X, y, _ = obs.training_set()
    center = np.array([0.12, 0.17])
    gp = GPIS(mean={"kind": "radial", "center": center.tolist()}, seed=0).fit(obs)
    np.testing.assert_allclose(gp.params_.mean.center, center)
    expected = np.median(np.linalg.norm(X - center, axis=1) - y)
    assert gp.params_.mean.radius == pytest.approx(expected, rel=1e-12)
    own = X[y < 0].mean(axis=0)
    assert abs(expected - np.median(np.linalg.norm(X - own, axis=1) - y)) > 1e-3  # test has power
