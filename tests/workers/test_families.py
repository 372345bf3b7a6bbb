"""Generated shape families: seeded geometry checked against closed forms and Monte Carlo."""

from __future__ import annotations

import math

import numpy as np
import pytest

from graspbandit.workers.errors import ValidationError
from graspbandit.workers.objects import shapes as sh
from graspbandit.workers.objects.families import (
    FAMILIES,
    family_of,
    family_shape,
    make_family_object,
)

SEEDS = range(8)


def _area(shape: sh.Shape) -> float:
    return sh.loop_areas(shape.outline())


@pytest.mark.parametrize("family", FAMILIES)
def test_a_seed_fixes_the_object_and_seeds_differ(family: str) -> None:
    a = make_family_object(family, 5, 16)
    b = make_family_object(family, 5, 16)
    c = make_family_object(family, 6, 16)
    np.testing.assert_array_equal(a.observations.sdf, b.observations.sdf)
    np.testing.assert_array_equal(a.observations.observed, b.observations.observed)
    assert a.name == f"{family}#5"
    assert not np.array_equal(a.sdf, c.sdf)


def test_superellipse_area_matches_the_closed_form() -> None:
    # |x/a|^p + |y/b|^p <= 1 has area 4ab Γ(1+1/p)² / Γ(1+2/p).
    for seed in SEEDS:
        shape, q = family_shape("superellipse", seed)
        p, a, b = q["p"], q["a"], q["b"]
        exact = 4 * a * b * math.gamma(1 + 1 / p) ** 2 / math.gamma(1 + 2 / p)
        assert _area(shape) == pytest.approx(exact, rel=2e-3), q
        assert 0.7 <= p <= 5.0


def test_star_polygon_alternates_outer_and_inner_vertices() -> None:
    for seed in SEEDS:
        shape, q = family_shape("star", seed)
        (loop,) = shape.outline()
        k = q["points"]
        assert 3 <= k <= 8 and len(loop) == 2 * k + 1
        r = np.hypot(*(loop[:-1] - q["center"]).T)
        outer, inner = r[0::2], r[1::2]
        assert np.all(np.abs(outer / q["outer"] - 1) <= 0.12 + 1e-12)
        assert np.all(np.abs(inner / (q["outer"] * q["ratio"]) - 1) <= 0.12 + 1e-12)


def test_union_of_discs_is_connected_and_has_the_monte_carlo_area() -> None:
    rng = np.random.default_rng(0)
    pts = rng.uniform(0.0, 1.0, (100_000, 2))
    for seed in SEEDS:
        shape, q = family_shape("discs", seed)
        c, r = np.asarray(q["centers"]), np.asarray(q["radii"])
        inside = np.any(np.hypot(*(pts[:, None, :] - c).transpose(2, 0, 1)) < r, axis=1)
        area_mc, se = inside.mean(), math.sqrt(inside.mean() * (1 - inside.mean()) / len(pts))
        assert _area(shape) == pytest.approx(area_mc, abs=4 * se + 1e-4)
        assert len(shape.outline()) == 1, "the discs overlap one another: one outline"


@pytest.mark.parametrize("family", FAMILIES)
def test_objects_lie_inside_the_workspace(family: str) -> None:
    for seed in SEEDS:
        shape, _ = family_shape(family, seed)
        loops = np.concatenate(shape.outline())
        assert loops.min() > 0.05 and loops.max() < 0.95
        span = float(np.max(loops.max(axis=0) - loops.min(axis=0)))
        assert 0.15 < span < 0.75


@pytest.mark.parametrize("family", FAMILIES)
def test_the_camera_measures_the_true_distance_with_the_stated_noise(family: str) -> None:
    z, hidden = [], []
    for seed in range(5):
        obj = make_family_object(family, seed, 25)
        obs = obj.observations
        m = obs.observed
        z.append((obs.sdf[m] - obj.sdf[m]) / np.sqrt(obs.noise[m]))
        hidden.append(1 - m.mean())
        assert np.any(obj.occupancy[m]), "the skin behind the visible surface is observed"
    z = np.concatenate(z)
    assert abs(z.mean()) < 4 / math.sqrt(z.size)
    assert z.std() == pytest.approx(1.0, abs=0.05)
    # Occlusion hides the far side and the shadow of every object.
    assert min(hidden) > 0.05


def test_without_occlusion_every_cell_is_observed() -> None:
    obj = make_family_object("star", 3, 20, occlusion=False)
    assert obj.observations.observed.all()


def test_objects_cycle_through_the_families() -> None:
    assert [family_of(i) for i in range(4)] == [*FAMILIES, FAMILIES[0]]


def test_bad_arguments_name_the_field() -> None:
    with pytest.raises(ValidationError) as e:
        make_family_object("blob", 0)
    assert e.value.field == "object.family"
    with pytest.raises(ValidationError) as e:
        make_family_object("star", -1)
    assert e.value.field == "object.seed"
    with pytest.raises(ValidationError) as e:
        make_family_object("star", 0, 4)
    assert e.value.field == "object.n"
