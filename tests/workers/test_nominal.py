"""Nominal quality (workers/nominal.py): the quality of each plan on the posterior-mean
shape, which orders a deadline job's set-up. Checked against a direct computation (the
mean predicted at every line point, its gradient by central differences) and against
Monte-Carlo E[Q], which it must rank well to be worth building first."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import spearmanr

from graspbandit.api.grasps import random_grasps
from graspbandit.workers.evaluator import GraspEvaluator
from graspbandit.workers.gpis import GPIS
from graspbandit.workers.lines import apply_contact_rule, discretise_lines
from graspbandit.workers.mass import mass_properties
from graspbandit.workers.nominal import nominal_order, nominal_quality
from graspbandit.workers.objects.families import make_family_object
from graspbandit.workers.quality import ferrari_canny


def direct_nominal(gpis: GPIS, plans, com, rho, mu: float, L: int = 50) -> np.ndarray:
    """The same definition without the grid: predict at every point, differentiate there."""
    lines = np.concatenate(plans)
    pts = discretise_lines(lines, L)
    f = gpis.predict(pts.reshape(-1, 2)).reshape(len(lines), L)
    hit, _, _, c = apply_contact_rule(pts, f)
    h = 1e-4 * gpis.params_.lengthscale
    dx, dy = np.array([h, 0.0]), np.array([0.0, h])
    gx = (gpis.predict(c + dx) - gpis.predict(c - dx)) / (2 * h)
    gy = (gpis.predict(c + dy) - gpis.predict(c - dy)) / (2 * h)
    norm = np.hypot(gx, gy)
    valid = hit & (norm > 0)
    n = np.where(valid[:, None], -np.stack([gx, gy], 1) / np.where(valid, norm, 1)[:, None], 0)
    P = len(plans)
    return ferrari_canny(c.reshape(P, 2, 2), n.reshape(P, 2, 2), valid.reshape(P, 2), com, rho, mu)


@pytest.fixture(scope="module")
def star():
    obj = make_family_object("star", 11, 25)
    gpis = GPIS(seed=0).fit(obj.observations)
    mp = mass_properties(gpis)
    plans = list(
        random_grasps(mp.center_of_mass, 1.3 * mp.torque_scale, 120, np.random.default_rng(5))
    )
    return gpis, plans, mp


def test_the_grid_route_matches_the_direct_computation(star) -> None:
    gpis, plans, mp = star
    kw = dict(center_of_mass=mp.center_of_mass, torque_scale=mp.torque_scale, friction=0.5)
    fast = nominal_quality(gpis, plans, line_points=50, **kw)
    ref = direct_nominal(gpis, plans, mp.center_of_mass, mp.torque_scale, 0.5)
    assert (ref > 0).sum() >= 20  # enough force-closure plans to compare
    # Same zero pattern but for plans on the edge of force closure, and the same ranking
    # (the grid's interpolation moves values a few per cent: it only orders the set-up).
    assert np.mean((fast > 0) == (ref > 0)) >= 0.95
    assert np.median(np.abs(fast - ref)) < 0.05 * ref.max()  # measured 0.028
    top = set(np.argsort(-ref)[:10].tolist())
    assert len(top & set(np.argsort(-fast)[:15].tolist())) >= 8
    assert spearmanr(fast, ref).statistic > 0.95


def test_it_ranks_the_plans_as_monte_carlo_expected_quality_does(star) -> None:
    gpis, plans, mp = star
    ev = GraspEvaluator(gpis, plans, center_of_mass=mp.center_of_mass, torque_scale=mp.torque_scale)
    eq = ev.expected_quality(np.arange(len(plans)), 1500, np.random.default_rng(8))
    q = ev.nominal_quality()
    assert ev.nominal_quality() is q  # computed once
    assert spearmanr(q, eq).statistic > 0.6
    # The plans built first hold the best: the MC best arm is in the nominal top 10 %.
    top = nominal_order(q)[: len(plans) // 10]
    assert int(np.argmax(eq)) in top.tolist()


def test_the_order_is_best_first_with_ties_in_index_order() -> None:
    q = np.array([0.0, 0.3, 0.0, 0.5, 0.3, 0.0])
    assert nominal_order(q).tolist() == [3, 1, 4, 0, 2, 5]
    assert nominal_order(np.empty(0)).size == 0
