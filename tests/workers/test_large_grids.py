"""128×128 workspaces on the low-rank route, and the memory bound refused up front."""

from __future__ import annotations

import tracemalloc

import numpy as np
import pytest

from graspbandit.api.grasps import random_grasps
from graspbandit.workers.errors import LimitExceeded, ValidationError
from graspbandit.workers.gpis import GPIS, MEMORY_LIMIT_BYTES
from graspbandit.workers.lines import build_line_distributions
from graspbandit.workers.mass import mass_properties
from graspbandit.workers.objects import make_object


@pytest.mark.slow
@pytest.mark.parametrize("name", ["tape_roll", "loofa"])
def test_128_grid_conditions_and_sets_up_within_the_memory_bound(name: str) -> None:
    # tape_roll: the shortest lengthscale, the largest basis. loofa: its own
    # 128×128 fit used to be refused (the coarse grid left the training points
    # too much residual, and the exact fallback is over the memory limit).
    coarse = make_object(name, 64).observations
    ref = GPIS(seed=0, setup="exact").fit(coarse)
    obs = make_object(name, 128).observations
    if name == "loofa":
        own = GPIS(seed=0).fit(obs)
        assert own.route_ == "lowrank"
        N = own.X_train_.shape[0]
        assert N * own.basis_.error_bound / own.noise_.min() <= 1e-4
    tracemalloc.start()
    try:
        gp = GPIS.from_params(ref.params_).fit(obs)
        mp = mass_properties(gp)
        plans = random_grasps(mp.center_of_mass, mp.torque_scale, 100, np.random.default_rng(0))
        dist = build_line_distributions(gp, np.concatenate(plans))
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < MEMORY_LIMIT_BYTES
    N = gp.X_train_.shape[0]
    assert N > 10_000 and gp.route_ == "lowrank"
    assert gp.basis_.size < N / 10
    # The neglected prior covariance is tiny against the measurement noise.
    assert gp.basis_.error_bound <= 1e-8 * gp.params_.variance
    assert N * gp.basis_.error_bound / gp.noise_.min() <= 1e-4
    assert len(dist) == 200 and np.all(dist.rank >= 1)
    # The exact route is refused up front here: about 3.6 GiB for its N×N factor.
    with pytest.raises(LimitExceeded) as err:
        gp.check_setup("exact")
    assert "memory limit of 2.0 GiB" in err.value.reason
    # The posterior mean reproduces the observations to within their noise.
    X, y, noise = obs.training_set()
    idx = np.random.default_rng(1).choice(N, 500, replace=False)
    z = (gp.predict(X[idx]) - y[idx]) / np.sqrt(noise[idx] + gp.params_.noise_floor)
    assert np.sqrt(np.mean(z**2)) < 1.5
    # Same object, same model, twice the resolution: the same centre of mass and torque scale.
    mp64 = mass_properties(ref)
    h = coarse.workspace.resolution
    assert np.linalg.norm(mp.center_of_mass - mp64.center_of_mass) < 2.5 * h
    assert mp.torque_scale == pytest.approx(mp64.torque_scale, abs=1.5 * h)


def test_exact_route_over_the_memory_limit_is_refused_up_front() -> None:
    obs = make_object("loofa", 25).observations
    gp = GPIS(variance=4e-4, lengthscale=0.1, noise_floor=1e-6, setup="exact", memory_limit=10**6)
    with pytest.raises(LimitExceeded) as err:
        gp.fit(obs)
    assert err.value.field == "setup"
    assert "memory limit of 0.0 GiB" in err.value.reason and "lowrank" in err.value.reason
    assert isinstance(err.value, ValidationError)  # so the API answers it with a 4xx


def test_setup_route_is_validated() -> None:
    with pytest.raises(ValidationError) as err:
        GPIS(setup="fast")
    assert err.value.field == "setup"


def test_lowrank_route_falls_back_to_exact_where_the_basis_is_not_smaller() -> None:
    # A lengthscale of one cell needs about a basis point per cell: no gain, so exact.
    obs = make_object("loofa", 16).observations
    h = obs.workspace.resolution
    gp = GPIS(variance=4e-4, lengthscale=h, noise_floor=1e-6).fit(obs)
    assert gp.route_ == "exact"
    ex = GPIS(variance=4e-4, lengthscale=h, noise_floor=1e-6, setup="exact").fit(obs)
    P = obs.workspace.cell_centers()[::7]
    np.testing.assert_allclose(gp.predict(P), ex.predict(P), rtol=1e-10, atol=1e-12)


def test_evaluator_refuses_an_exact_route_over_the_memory_limit_before_any_work() -> None:
    from graspbandit.workers.evaluator import GraspEvaluator

    obs = make_object("loofa", 25).observations
    gp = GPIS(variance=4e-4, lengthscale=0.1, noise_floor=1e-6).fit(obs)
    assert gp.route_ == "lowrank"
    gp.memory_limit = 10**6  # about 5 MB would be needed for the exact factor
    plans = random_grasps(np.array([0.15, 0.15]), 0.08, 2, np.random.default_rng(0))
    with pytest.raises(LimitExceeded) as err:
        GraspEvaluator(
            gp, list(plans), center_of_mass=[0.15, 0.15], torque_scale=0.1, setup="exact"
        )
    assert err.value.field == "setup"


def test_a_grid_no_basis_can_serve_is_refused_naming_the_limit() -> None:
    # A one-cell lengthscale needs about a basis point per cell: the low-rank
    # basis is not tried (over the memory bound) and the exact route needs
    # 0.2 GiB, over a 0.1-GiB limit (at 128×128 and 2 GiB the same holds, 3.1 GiB).
    obs = make_object("loofa", 64).observations
    h = obs.workspace.resolution
    gp = GPIS(variance=4e-4, lengthscale=h, noise_floor=1e-6, memory_limit=10**8)
    with pytest.raises(LimitExceeded) as err:
        gp.fit(obs)
    assert err.value.field == "setup"
    assert "memory limit of 0.1 GiB" in err.value.reason
    assert "no low-rank basis met its error bound" in err.value.reason
