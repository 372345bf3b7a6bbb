"""The shape-sampling baseline (SPEC §7) agrees with the grasp-sampling route."""

from __future__ import annotations

import numpy as np

from graspbandit.api.grasps import random_grasps
from graspbandit.workers.evaluator import GraspEvaluator
from graspbandit.workers.gpis import GPIS
from graspbandit.workers.mass import mass_properties
from graspbandit.workers.objects import make_object
from graspbandit.workers.shape_sampling import field_distribution, march_lines, shape_route_quality


def test_expected_quality_agrees_with_grasp_sampling_on_a_bundled_object() -> None:
    gp = GPIS(seed=0).fit(make_object("loofa", 25).observations)
    mp = mass_properties(gp)
    rng = np.random.default_rng(0)
    plans = random_grasps(mp.center_of_mass, mp.torque_scale, 60, rng)
    ev = GraspEvaluator(
        gp, list(plans), center_of_mass=mp.center_of_mass, torque_scale=mp.torque_scale
    )
    samples = 1000
    grasp_route = ev.expected_quality(np.arange(60), samples, rng)
    shape_route = shape_route_quality(
        gp,
        plans,
        samples,
        rng,
        center_of_mass=mp.center_of_mass,
        torque_scale=mp.torque_scale,
        friction=ev.friction,
    ).mean(0)
    assert np.mean(grasp_route > 0) > 0.3  # enough grasps that hold for the check to bite
    rms = float(np.sqrt(np.mean((grasp_route - shape_route) ** 2)))
    assert rms <= 0.01, rms


def test_field_samples_have_the_posterior_moments() -> None:
    gp = GPIS(seed=0).fit(make_object("tape_roll", 12).observations)
    field = field_distribution(gp)
    draws = field.sample(4000, np.random.default_rng(1)).reshape(4000, -1)
    mu, sd = gp.predict(gp.workspace_.cell_centers(), return_std=True)
    np.testing.assert_allclose(draws.mean(0), mu, atol=5 * sd.max() / np.sqrt(4000))
    np.testing.assert_allclose(draws.std(0), sd, rtol=0.1, atol=1e-6)


def test_marching_a_known_field_finds_the_exact_crossing() -> None:
    gp = GPIS(seed=0).fit(make_object("tape_roll", 12).observations)
    ws = gp.workspace_
    X = ws.cell_centers()
    plane = (X[:, 0] - 0.1).reshape(1, *ws.size)  # SDF of the half-plane x < 0.1
    lines = np.array([[[0.25, 0.13], [0.0, 0.13]], [[0.05, 0.1], [0.0, 0.1]]])
    c, n, v = march_lines(-plane, gp, lines)  # sign flipped: the object is x > 0.1
    assert not v[0, 0]  # starts inside
    c, n, v = march_lines(plane, gp, lines)
    assert v[0, 0] and not v[0, 1]
    np.testing.assert_allclose(c[0, 0], [0.1, 0.13], atol=1e-12)
    np.testing.assert_allclose(n[0, 0], [-1.0, 0.0], atol=1e-12)
