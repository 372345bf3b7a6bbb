"""Helpers against independent references: analytic disks, SciPy's EDT, the core's generator."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.ndimage import distance_transform_edt

from graspbandit.client import (
    GraspIn,
    GridObservationsIn,
    PointObservationsIn,
    observations_from_mask,
    observations_from_points,
    random_grasps,
    signed_distance_from_mask,
)
from graspbandit.client.helpers import estimate_normals, grasp_array


def disk(n: int, radius: float, center: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mask of a disk rasterised at cell centres and its analytic SDF, in cells."""
    yy, xx = np.mgrid[0:n, 0:n].astype(float)
    dist = np.hypot(xx - center[0], yy - center[1])
    return dist < radius, dist - radius


@pytest.mark.parametrize(("n", "radius"), [(16, 3.0), (40, 12.3), (64, 20.7), (101, 35.2)])
def test_sdf_of_a_rasterised_disk_is_within_half_a_cell(n: int, radius: float) -> None:
    rng = np.random.default_rng(n)
    h = 0.004
    for _ in range(5):
        mask, exact = disk(n, radius, rng.uniform(n / 2 - 2, n / 2 + 2, 2))
        sdf = signed_distance_from_mask(mask, h)
        assert np.abs(sdf - exact * h).max() <= 0.5 * h + 1e-12
        assert np.all((sdf < 0) == mask)


@pytest.mark.parametrize("shape", [(7, 5), (5, 23), (31, 31)])
def test_sdf_matches_scipy_edt_exactly(shape: tuple[int, int]) -> None:
    rng = np.random.default_rng(sum(shape))
    for density in (0.05, 0.5, 0.95):
        mask = rng.random(shape) < density
        mask.flat[0], mask.flat[-1] = True, False  # both phases present
        ref = np.where(
            mask, -(distance_transform_edt(mask) - 0.5), distance_transform_edt(~mask) - 0.5
        )
        np.testing.assert_allclose(
            signed_distance_from_mask(mask, 2.0), 2.0 * ref, rtol=0, atol=1e-12
        )


def test_surface_runs_half_a_cell_from_boundary_pixel_centres() -> None:
    mask = np.zeros((5, 6), bool)
    mask[1:4, 1:3] = True
    sdf = signed_distance_from_mask(mask, 0.1)
    assert sdf[2, 2] == pytest.approx(-0.05) and sdf[2, 3] == pytest.approx(0.05)
    assert sdf[2, 5] == pytest.approx(0.25)  # 3 cells from the nearest occupied centre, - 1/2


def test_observations_from_mask_builds_the_wire_model() -> None:
    mask, _ = disk(12, 4.0, np.array([5.5, 6.0]))
    observed = np.ones_like(mask)
    observed[:, 9:] = False
    obs = observations_from_mask(
        mask.astype(np.uint8),
        0.01,
        origin=(0.1, -0.2),
        noise=np.full(mask.shape, 1e-6),
        observed=observed,
    )
    assert isinstance(obs, GridObservationsIn)
    assert obs.origin == (0.1, -0.2) and obs.resolution == 0.01
    assert np.array(obs.observed).sum() == observed.sum()
    assert np.array(obs.noise).shape == (12, 12)
    assert observations_from_mask(mask, 0.01).noise == 0.0


@pytest.mark.parametrize(
    ("mask", "match"),
    [
        (np.ones((4, 4)), "both occupied and free"),
        (np.zeros((4, 4)), "both occupied and free"),
        (np.ones(4), "2-D"),
        (np.ones((1, 4)), "2x2"),
    ],
)
def test_bad_masks_are_rejected(mask: np.ndarray, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        observations_from_mask(mask, 0.01)


def test_bad_mask_arguments_are_rejected() -> None:
    mask, _ = disk(8, 3.0, np.array([4.0, 4.0]))
    with pytest.raises(ValueError, match="resolution"):
        observations_from_mask(mask, 0.0)
    with pytest.raises(ValueError, match="observed"):
        observations_from_mask(mask, 0.01, observed=np.ones((3, 3), bool))
    with pytest.raises(ValueError, match="noise"):
        observations_from_mask(mask, 0.01, noise=np.ones(3))


def circle_cloud(n: int = 60, r: float = 0.05, c: tuple[float, float] = (0.2, 0.1)) -> np.ndarray:
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return np.c_[c[0] + r * np.cos(t), c[1] + r * np.sin(t)]


def test_estimated_normals_of_a_circle_are_radial_and_outward() -> None:
    pts = circle_cloud()
    radial = (pts - [0.2, 0.1]) / 0.05
    normals = estimate_normals(pts)
    assert np.einsum("ni,ni->n", normals, radial).min() > 0.999


def test_point_observations_of_a_circle_agree_with_its_sdf() -> None:
    pts = circle_cloud()
    obs = observations_from_points(pts, noise=1e-6, off_surface_noise=1e-5)
    assert isinstance(obs, PointObservationsIn)
    p, v = np.array(obs.points), np.array(obs.values)
    assert len(p) == 3 * len(pts)  # every off-surface point is valid on a circle
    exact = np.hypot(*(p - [0.2, 0.1]).T) - 0.05
    np.testing.assert_allclose(v, exact, atol=2e-3 * 0.05)  # chord vs arc of the PCA fit
    assert (v > 0).sum() == (v < 0).sum() == len(pts)
    assert obs.noise[: len(pts)] == [1e-6] * len(pts) and obs.noise[-1] == 1e-5
    ws = obs.workspace
    lo = np.array(ws.origin)
    hi = lo + ws.resolution * (np.array(ws.size[::-1]) - 1)
    assert np.all(lo <= np.array([0.2 - 0.1, 0.1 - 0.1]) + 1e-9)  # margin 0.5 · side 0.1
    assert np.all(hi >= [0.2 + 0.1 - 1e-9, 0.1 + 0.1 - 1e-9])
    assert max(ws.size) == 32


def test_off_surface_points_never_overstate_the_distance_to_the_cloud() -> None:
    # A thin slab: two parallel rows 0.01 apart; the default offset (one cell) is larger,
    # so inside points must shrink or go.
    x = np.linspace(0, 0.2, 41)
    pts = np.r_[np.c_[x, np.zeros_like(x)], np.c_[x, np.full_like(x, 0.01)]]
    normals = np.r_[np.tile([0.0, -1.0], (41, 1)), np.tile([0.0, 1.0], (41, 1))]
    obs = observations_from_points(pts, normals, offset=0.02)
    p, v = np.array(obs.points), np.array(obs.values)
    off = p[len(pts) :], v[len(pts) :]
    nearest = np.sqrt(((off[0][:, None] - pts[None]) ** 2).sum(-1)).min(1)
    np.testing.assert_allclose(nearest, np.abs(off[1]), rtol=1e-9)
    inside = off[1][off[1] < 0]
    assert len(inside) > 0 and np.all(np.abs(inside) <= 0.005 + 1e-12)  # 0.02 / 4


def test_point_cloud_arguments_are_checked() -> None:
    with pytest.raises(ValueError, match=r"\(N, 2\)"):
        observations_from_points(np.zeros((5, 3)))
    with pytest.raises(ValueError, match="at least 3"):
        observations_from_points(np.zeros((2, 2)))
    with pytest.raises(ValueError, match="normals"):
        observations_from_points(circle_cloud(), np.zeros((3, 2)))
    with pytest.raises(ValueError, match="coincide"):
        observations_from_points(np.ones((4, 2)))


def _old_formula(center, radius, count, rng, margin=0.3, offset=0.6, max_angle=np.pi / 6):
    # The generator as written twice before issue #13 (client/helpers.py and
    # workers/candidates.py), kept here verbatim as the reference.
    theta = rng.uniform(0.0, 2.0 * np.pi, count)
    delta = rng.uniform(-max_angle, max_angle, count)
    angles = np.stack([theta, theta + np.pi + delta], axis=1)
    u = rng.uniform(-offset * radius, offset * radius, (count, 2))
    d = np.stack([np.cos(angles), np.sin(angles)], axis=-1)
    perp = np.stack([-d[..., 1], d[..., 0]], axis=-1)
    r_out = radius * (1.0 + margin)
    a = np.asarray(center, dtype=float) + r_out * d + u[..., None] * perp
    return np.stack([a, a - r_out * d], axis=2)


def test_random_grasps_draw_what_the_old_formula_drew() -> None:
    from graspbandit.api.grasps import random_grasps as core_random_grasps

    for seed in (0, 7):
        old = _old_formula([0.15, 0.12], 0.08, 25, np.random.default_rng(seed))
        mine = random_grasps([0.15, 0.12], 0.08, 25, seed)
        core = core_random_grasps(
            np.array([0.15, 0.12]), 0.08, 25, np.random.default_rng(np.random.SeedSequence(seed))
        )
        assert all(isinstance(g, GraspIn) for g in mine)
        assert core.shape == (25, 2, 2, 2)
        np.testing.assert_array_equal(core, old)
        np.testing.assert_array_equal(grasp_array(mine), old)
    wide = _old_formula([0, 0], 1.0, 9, np.random.default_rng(3), 0.5, 0.2, 0.1)
    np.testing.assert_array_equal(
        core_random_grasps([0, 0], 1.0, 9, 3, margin=0.5, offset=0.2, max_angle=0.1), wide
    )


def test_random_grasps_arguments_are_checked() -> None:
    with pytest.raises(ValueError, match="count"):
        random_grasps([0, 0], 1.0, 0)
    with pytest.raises(ValueError, match="radius"):
        random_grasps([0, 0], -1.0, 3)
    with pytest.raises(ValueError, match="center"):
        random_grasps([0, 0, 0], 1.0, 3)


def test_helper_outputs_are_accepted_by_the_core() -> None:
    from graspbandit.workers.observations import GridObservations, PointObservations

    mask, _ = disk(10, 3.5, np.array([4.5, 4.5]))
    grid = observations_from_mask(mask, 0.01).model_dump()
    grid.pop("kind")
    GridObservations.create(**grid)
    pts = observations_from_points(circle_cloud()).model_dump()
    pts.pop("kind")
    PointObservations.create(**pts)
