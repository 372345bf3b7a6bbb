"""A budgeted fit leaves room for the conditioning and centre of mass after it (#15).

``FIT_DEADLINE_SHARE`` bounds the whole fit of a job's inline shape: the
hyperparameter optimisation's budget is its share of the fit's time, or the time
left less what the last fits of that size spent after their optimisation
(:class:`PostFitCost`) where that is less, and every budgeted fit records what it
spent. Checked on the real fit (``service.shapes._fit``), with
the estimate set by hand, so nothing depends on this machine's speed.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from graspbandit.api import ShapeCreate
from graspbandit.service.shapes import (
    FIT_OPTIMISATION_SHARE,
    POST_FIT_SMOOTHING,
    PostFitCost,
    _fit,
)
from graspbandit.workers.objects import make_object


@pytest.fixture(scope="module")
def body() -> ShapeCreate:
    return ShapeCreate.model_validate(
        {"observations": make_object("stapler", 40).observations.to_dict()}
    )


def points(body: ShapeCreate) -> int:
    from graspbandit.service.shapes import to_core_observations

    return to_core_observations(body.observations, "shape").training_set()[0].shape[0]


def test_the_optimisation_budget_is_the_time_left_less_the_post_fit_estimate(
    body: ShapeCreate,
) -> None:
    n = points(body)
    cost = PostFitCost()
    cost.record(n, 3.0)  # the conditioning of fits this size took 3 s
    before = time.monotonic()
    fitted, _ = _fit("a", body, None, "shape", before + 5.0, cost)
    budget = fitted.fit["time_budget_s"]
    assert budget <= 2.0 + 1e-9
    assert budget > 2.0 - (time.monotonic() - before)
    # Without an estimate (or a small one) the optimisation keeps its share.
    fitted, _ = _fit("a", body, None, "shape", time.monotonic() + 5.0, PostFitCost())
    assert 3.0 < fitted.fit["time_budget_s"] <= FIT_OPTIMISATION_SHARE * 5.0
    small = PostFitCost()
    small.record(n, 0.5)
    fitted, _ = _fit("a", body, None, "shape", time.monotonic() + 5.0, small)
    assert 3.0 < fitted.fit["time_budget_s"] <= FIT_OPTIMISATION_SHARE * 5.0


def test_a_post_fit_estimate_over_the_time_left_leaves_only_the_fixed_stages(
    body: ShapeCreate,
) -> None:
    cost = PostFitCost()
    cost.record(points(body), 10.0)
    fitted, _ = _fit("a", body, None, "shape", time.monotonic() + 5.0, cost)
    assert fitted.fit["time_budget_s"] == 0.0
    assert fitted.cut_short
    assert fitted.fit["stages"] == ["ladder", "coarse"]  # always run (docs/core.md)


def test_each_budgeted_fit_records_what_it_spent_after_the_optimisation(
    body: ShapeCreate,
) -> None:
    n = points(body)
    cost = PostFitCost()
    fitted, _ = _fit("a", body, None, "shape", time.monotonic() + 0.05, cost)
    first = fitted.fit["post_fit_s"]
    assert first > 0
    assert cost.estimate(n) == pytest.approx(first)
    fitted, _ = _fit("a", body, None, "shape", time.monotonic() + 0.05, cost)
    second = fitted.fit["post_fit_s"]
    assert cost.estimate(n) == pytest.approx(first + POST_FIT_SMOOTHING * (second - first))
    # A fit without a deadline (POST /v1/shapes, a given gp) is not a budgeted one.
    unbudgeted = PostFitCost()
    _fit("a", body, None, "shape", None, unbudgeted)
    assert unbudgeted.estimate(n) == 0.0


def test_an_unseen_size_scales_the_nearest_seen_one() -> None:
    cost = PostFitCost()
    assert cost.estimate(1000) == 0.0
    cost.record(1000, 0.2)
    assert cost.estimate(1000) == pytest.approx(0.2)
    assert cost.estimate(1010) == pytest.approx(0.2)  # same half-octave
    # Two octaves up (four half-octave steps): four times the cost.
    assert cost.estimate(4000) == pytest.approx(0.8)
    assert np.isclose(cost.estimate(250), 0.05)
