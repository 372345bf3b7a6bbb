"""The evaluator's set-up route: resolved, validated, and the same expected qualities."""

from __future__ import annotations

import numpy as np
import pytest

from graspbandit.api.grasps import random_grasps
from graspbandit.workers.errors import ValidationError
from graspbandit.workers.evaluator import GraspEvaluator, validate_plans
from graspbandit.workers.gpis import GPIS
from graspbandit.workers.mass import mass_properties
from graspbandit.workers.objects import make_object


@pytest.fixture(scope="module")
def model() -> tuple[GPIS, list[np.ndarray]]:
    gp = GPIS(seed=0).fit(make_object("stapler", 25).observations)
    mp = mass_properties(gp)
    plans = random_grasps(mp.center_of_mass, mp.torque_scale, 6, np.random.default_rng(3))
    return gp, validate_plans(plans)


def test_route_defaults_to_the_gpis_setup_and_is_validated(model) -> None:
    gp, plans = model
    assert GraspEvaluator(gp, plans).setup == "lowrank"
    assert GraspEvaluator(gp, plans, setup="exact").setup == "exact"
    with pytest.raises(ValidationError) as err:
        GraspEvaluator(gp, plans, setup="local")
    assert err.value.field == "setup"


def test_both_routes_give_the_same_expected_qualities(model) -> None:
    gp, plans = model
    n = 20_000
    arms = np.arange(len(plans))
    q = [
        GraspEvaluator(gp, plans, setup=route).pull(arms, np.full(arms.size, n), rng)
        for route, rng in (
            ("exact", np.random.default_rng(1)),
            ("lowrank", np.random.default_rng(2)),
        )
    ]
    for a in arms.tolist():
        se = np.hypot(q[0][a].std(), q[1][a].std()) / np.sqrt(n)
        assert abs(q[0][a].mean() - q[1][a].mean()) <= 4 * se + 1e-12, f"arm {a}"
