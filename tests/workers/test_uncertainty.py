"""Friction, pose and finger uncertainty (issue #19) against independent references."""

from __future__ import annotations

import numpy as np
import pytest
from builders import ellipse_observations
from scipy import stats

from graspbandit.workers.errors import ValidationError
from graspbandit.workers.evaluator import GraspEvaluator
from graspbandit.workers.gpis import GPIS
from graspbandit.workers.lines import sample_contacts_joint
from graspbandit.workers.observations import GridObservations
from graspbandit.workers.quality import ferrari_canny
from graspbandit.workers.uncertainty import FrictionDist, Perturbation

CENTRE = np.array([0.15, 0.15])
RADIUS = 0.06
# Antipodal through the disc's centre: the two fingers close along the x axis.
DISC_PLAN = np.array([[[0.28, 0.15], [0.15, 0.15]], [[0.02, 0.15], [0.15, 0.15]]])


def disc_quality(mu: np.ndarray) -> np.ndarray:
    """Q(mu) of the antipodal grasp through a disc's centre, torque scale = radius."""
    return mu / np.sqrt(2.0 + mu * mu)


def uniform_expected_quality(a: float, b: float) -> float:
    """E[Q] under mu ~ U[a, b]: the antiderivative of mu/sqrt(2 + mu²) is sqrt(2 + mu²)."""
    return (np.sqrt(2 + b * b) - np.sqrt(2 + a * a)) / (b - a)


@pytest.fixture(scope="module")
def disc() -> GPIS:
    """A fully observed disc, radius 6 cm, with 1 mm noise: contacts nearly certain."""
    n = 25
    h = 0.3 / (n - 1)
    gx, gy = np.meshgrid(np.arange(n) * h, np.arange(n) * h)
    sdf = np.hypot(gx - CENTRE[0], gy - CENTRE[1]) - RADIUS
    noise = np.random.default_rng(0).normal(0, 1e-3, sdf.shape)
    return GPIS(seed=0).fit(GridObservations.create(sdf + noise, [0.0, 0.0], h, noise=1e-6))


@pytest.fixture(scope="module")
def ellipse() -> GPIS:
    return GPIS(seed=0).fit(ellipse_observations(12))


def disc_evaluator(gpis: GPIS, **kwargs) -> GraspEvaluator:
    return GraspEvaluator(gpis, [DISC_PLAN], center_of_mass=CENTRE, torque_scale=RADIUS, **kwargs)


def mean_and_se(q: np.ndarray) -> tuple[float, float]:
    return float(q.mean()), float(q.std(ddof=1) / np.sqrt(q.size))


# ------------------------------------------------------------------ friction
@pytest.mark.parametrize(
    ("value", "field"),
    [
        ({"low": 0.8, "high": 0.2}, "friction.high"),
        ({"low": -0.1, "high": 0.2}, "friction.low"),
        ({"mean": 0.5, "std": -0.1, "max": 1.0}, "friction.std"),
        ({"mean": 0.5, "std": 0.1}, "friction.max"),
        ({"mean": 0.5, "std": 0.1, "max": 0.3}, "friction.max"),
        ({"mean": 0.5}, "friction"),
        (float("nan"), "friction"),
    ],
)
def test_bad_friction_names_the_field(value, field) -> None:
    with pytest.raises(ValidationError) as info:
        FrictionDist.of(value)
    assert info.value.field == field


def test_degenerate_distributions_keep_the_fixed_rewards_bit_for_bit(ellipse) -> None:
    plans = [DISC_PLAN, DISC_PLAN + 0.01]
    ref = GraspEvaluator(ellipse, plans, friction=0.5).pull(
        [0, 1], [300, 200], np.random.default_rng(7)
    )
    for same in ({"low": 0.5, "high": 0.5}, {"mean": 0.5, "std": 0.0}, 0.5):
        ev = GraspEvaluator(ellipse, plans, friction=same, perturbation=None)
        got = ev.pull([0, 1], [300, 200], np.random.default_rng(7))
        assert ev.friction == 0.5 and ev.reward_bound == np.sqrt(1.25)
        for a, b in zip(ref, got, strict=True):
            np.testing.assert_array_equal(a, b)


def test_truncated_normal_draws_match_scipy() -> None:
    dist = FrictionDist.of({"mean": 0.4, "std": 0.3, "max": 0.9})
    x = dist.draw(np.random.default_rng(0), 40_000)
    ref = stats.truncnorm((0 - 0.4) / 0.3, (0.9 - 0.4) / 0.3, loc=0.4, scale=0.3)
    assert x.min() >= 0 and x.max() <= 0.9
    assert stats.kstest(x, ref.cdf).pvalue > 1e-3
    assert dist.upper == 0.9
    assert dist.expectation(lambda m: m) == pytest.approx(ref.mean(), abs=1e-6)


def test_disc_fixed_friction_has_the_analytic_quality(disc) -> None:
    q = disc_evaluator(disc, friction=0.5).pull([0], [4000], np.random.default_rng(1))[0]
    mean, se = mean_and_se(q)
    assert abs(mean - disc_quality(np.array(0.5))) < 4 * se + 5e-3


def test_disc_uniform_friction_has_the_analytic_expectation(disc) -> None:
    ev = disc_evaluator(disc, friction={"low": 0.2, "high": 1.0})
    assert ev.reward_bound == pytest.approx(np.sqrt(2.0))
    q = ev.pull([0], [20_000], np.random.default_rng(2))[0]
    mean, se = mean_and_se(q)
    assert abs(mean - uniform_expected_quality(0.2, 1.0)) < 4 * se + 5e-3
    # And the draws are uniform: Q⁻¹ of each reward, mu = Q·sqrt(2/(1 - Q²)), is U[0.2, 1].
    mu = q * np.sqrt(2.0 / (1.0 - q * q))
    assert stats.kstest(mu, stats.uniform(0.2, 0.8).cdf).statistic < 0.03


def test_disc_truncated_normal_friction_matches_quadrature(disc) -> None:
    dist = FrictionDist.of({"mean": 0.6, "std": 0.4, "max": 1.5})
    q = disc_evaluator(disc, friction=dist).pull([0], [20_000], np.random.default_rng(3))[0]
    mean, se = mean_and_se(q)
    assert abs(mean - dist.expectation(disc_quality)) < 4 * se + 5e-3


# ---------------------------------------------------------- pose and fingers
def test_rotation_about_the_disc_centre_changes_nothing(disc) -> None:
    rng = np.random.default_rng(4)
    plain = disc_evaluator(disc, friction=0.5).pull([0], [20_000], rng)[0]
    turned = disc_evaluator(
        disc, friction=0.5, perturbation=Perturbation(rotation_std=0.8, draws=32)
    )
    q = turned.pull([0], [20_000], rng)[0]
    (m0, s0), (m1, s1) = mean_and_se(plain), mean_and_se(q)
    assert abs(m1 - m0) < 4 * np.hypot(s0, s1) + 1e-3
    # The copies did turn: a line's start sits anywhere on its circle about the centre.
    starts = turned.setup_lines[:, 0]
    assert np.ptp(np.arctan2(*(starts - CENTRE).T[::-1])) > 1.0
    np.testing.assert_allclose(np.linalg.norm(starts - CENTRE, axis=1), 0.13, atol=1e-12)


def reference_copies(ev: GraspEvaluator) -> np.ndarray:
    """The K copies rebuilt from the drawn offsets, with explicit rotation matrices."""
    p = ev.perturbation
    o = p.offsets(ev.arm_lines)
    z = ev.center_of_mass
    out = np.empty((p.draws, len(ev.lines), 2, 2))
    line = 0
    for g, plan in enumerate(ev.plans):
        for k in range(p.draws):
            th = o["rotation"][k, g]
            back = np.array([[np.cos(th), np.sin(th)], [-np.sin(th), np.cos(th)]])  # R(-θ)
            for j, (a, b) in enumerate(plan):
                d = (b - a) / np.linalg.norm(b - a)
                normal = np.array([-d[1], d[0]])
                shift = o["lateral"][k, line + j] * normal + o["approach"][k, line + j] * d
                for e, q in enumerate((a, b)):
                    out[k, line + j, e] = back @ (q + shift - o["translation"][k, g] - z) + z
        line += len(plan)
    return out


@pytest.mark.parametrize(
    "perturbation",
    [
        Perturbation(translation_std=0.01, rotation_std=0.1, draws=4, seed=3),
        Perturbation(lateral_std=0.01, approach_std=0.02, draws=4, seed=5),
    ],
    ids=["pose", "finger"],
)
def test_pose_and_finger_noise_agree_with_a_brute_force_reference(ellipse, perturbation) -> None:
    plans = [DISC_PLAN, DISC_PLAN[:, :, ::-1]]
    ev = GraspEvaluator(ellipse, plans, friction=0.5, perturbation=perturbation)
    ref_lines = reference_copies(ev)
    np.testing.assert_allclose(ev.setup_lines.reshape(ref_lines.shape), ref_lines, atol=1e-14)
    count = 3000
    got = ev.expected_quality([0, 1], count * perturbation.draws, np.random.default_rng(11))
    rng = np.random.default_rng(12)
    per_copy = np.empty((2, perturbation.draws, count))
    for k in range(perturbation.draws):
        # The exact route: a joint draw of every value and gradient on the moved lines.
        c, n, v = sample_contacts_joint(ellipse, ref_lines[k], count, rng)
        for a in range(2):
            rows = slice(2 * a, 2 * a + 2)
            per_copy[a, k] = ferrari_canny(
                c[rows].transpose(1, 0, 2),
                n[rows].transpose(1, 0, 2),
                v[rows].T,
                ev.center_of_mass,
                ev.torque_scale,
                0.5,
            )
    ref = per_copy.mean(axis=(1, 2))
    se = per_copy.reshape(2, -1).std(axis=1) / np.sqrt(count * perturbation.draws)
    assert np.all(np.abs(got - ref) < 4 * np.sqrt(2) * se + 2e-3), (got, ref, se)
    # The copies differ, so the quadrature is not a relabelled plan.
    assert np.ptp(per_copy.mean(axis=2), axis=1).max() > 4 * se.max()


def test_copies_follow_the_stated_distribution() -> None:
    p = Perturbation(translation_std=0.004, rotation_std=0.05, lateral_std=0.002, draws=256)
    o = p.offsets([2, 3])
    assert o["translation"].std() == pytest.approx(0.004, rel=0.1)
    assert o["rotation"].std() == pytest.approx(0.05, rel=0.1)
    assert o["lateral"].std() == pytest.approx(0.002, rel=0.1)
    assert not o["approach"].any()
    # Seeded: every worker rebuilding the job's spec builds the same copies.
    np.testing.assert_array_equal(p.offsets([2, 3])["rotation"], o["rotation"])


def test_pulls_draw_every_copy_uniformly(ellipse) -> None:
    p = Perturbation(translation_std=0.02, draws=3, seed=1)
    ev = GraspEvaluator(ellipse, [DISC_PLAN], friction=0.5, perturbation=p)
    c, _, v = ev.sample_grasps(np.array([0]), 6000, np.random.default_rng(0))
    # Each copy's first contact lies on its own moved line: attribute samples to copies.
    lines = ev.setup_lines.reshape(3, 2, 2, 2)[:, 0]  # (K, 2 ends, 2)
    d = lines[:, 1] - lines[:, 0]
    across = np.stack([-d[:, 1], d[:, 0]], axis=1) / np.linalg.norm(d, axis=1, keepdims=True)
    hit = c[0, v[0, :, 0], 0]  # (n, 2)
    off = np.abs(np.einsum("kd,nkd->nk", across, hit[:, None] - lines[None, :, 0]))
    copy = off.argmin(axis=1)
    assert off.min(axis=1).max() < 1e-9
    freq = np.bincount(copy, minlength=3) / copy.size
    np.testing.assert_allclose(freq, 1 / 3, atol=0.03)


def test_bad_perturbations_name_the_field() -> None:
    with pytest.raises(ValidationError) as info:
        Perturbation.of({"translation_std": -1.0}, None)
    assert info.value.field == "pose_uncertainty.translation_std"
    with pytest.raises(ValidationError) as info:
        Perturbation.of(None, {"lateral_std": 0.01}, draws=0)
    assert info.value.field == "perturbation_draws"
    assert Perturbation.of(None, None) is None


def test_the_pool_spec_rebuilds_the_same_rewards(ellipse) -> None:
    from graspbandit.workers.pool.pieces import JobSpec

    p = Perturbation(translation_std=0.005, lateral_std=0.002, draws=5, seed=8)
    ev = GraspEvaluator(ellipse, [DISC_PLAN], friction={"low": 0.3, "high": 0.9}, perturbation=p)
    spec = JobSpec.from_evaluator(ev)
    assert spec.reward_bound == pytest.approx(np.sqrt(1.81))
    other = JobSpec.from_evaluator(GraspEvaluator(ellipse, [DISC_PLAN], friction=0.9))
    assert spec.state_key != other.state_key
    a = ev.pull([0], [500], np.random.default_rng(1))[0]
    b = spec.evaluator().pull([0], [500], np.random.default_rng(1))[0]
    np.testing.assert_array_equal(a, b)
