"""The bundled object library: geometry, signed distances and simulated observations."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from scipy.ndimage import distance_transform_edt

from graspbandit.workers.errors import ValidationError
from graspbandit.workers.objects import (
    DEFAULT_EXTENT,
    DEFAULT_NOISE_STD,
    OBJECT_NAMES,
    list_objects,
    make_object,
)
from graspbandit.workers.observations import GridObservations

ALL = list_objects()
GRIDS = (16, 25, 64)


@pytest.mark.parametrize("n", GRIDS)
@pytest.mark.parametrize("name", ALL)
def test_every_object_builds_on_the_grid(name: str, n: int) -> None:
    obj = make_object(name, n)
    ws = obj.observations.workspace
    assert obj.sdf.shape == obj.occupancy.shape == (n, n)
    assert np.all(np.isfinite(obj.sdf))
    np.testing.assert_array_equal(obj.occupancy, obj.sdf < 0)
    assert ws.size == (n, n)
    np.testing.assert_array_equal(ws.origin, [0.0, 0.0])
    assert ws.resolution == pytest.approx(DEFAULT_EXTENT / (n - 1))
    assert obj.description and obj.camera.shape == (2,)
    assert np.hypot(*obj.camera) == pytest.approx(1.0)


def test_list_objects_holds_the_household_names_and_glyphs() -> None:
    assert len(OBJECT_NAMES) == 7
    assert set(OBJECT_NAMES) <= set(ALL)
    assert any(name.startswith("glyph:") for name in ALL)


@pytest.mark.parametrize("n", GRIDS)
def test_tape_roll_sdf_is_the_analytic_annulus(n: int) -> None:
    obj = make_object("tape_roll", n)
    centres = obj.workspace.cell_centers()
    r = np.hypot(*(centres - 0.5 * DEFAULT_EXTENT).T)
    r_out, r_in = 0.25 * DEFAULT_EXTENT, 0.15 * DEFAULT_EXTENT
    exact = np.abs(r - 0.5 * (r_out + r_in)) - 0.5 * (r_out - r_in)
    np.testing.assert_allclose(obj.sdf.ravel(), exact, atol=0.01 * obj.workspace.resolution)


@pytest.mark.parametrize("name", ALL)
def test_sdf_matches_a_fine_distance_transform(name: str) -> None:
    # Independent reference: occupancy 8x finer, Euclidean distance transform.
    n, k = 25, 8
    obj = make_object(name, n)
    hf = obj.workspace.resolution / k
    ax = np.arange(k * (n - 1) + 1) * hf
    gx, gy = np.meshgrid(ax, ax)
    occ = obj.inside(np.stack([gx.ravel(), gy.ravel()], axis=1)).reshape(gx.shape)
    ref = np.where(
        occ,
        -(distance_transform_edt(occ) * hf - hf / 2),
        distance_transform_edt(~occ) * hf - hf / 2,
    )[::k, ::k]
    np.testing.assert_allclose(obj.sdf, ref, atol=1.5 * hf)


@pytest.mark.parametrize("name", ALL)
def test_sdf_is_a_distance(name: str) -> None:
    obj = make_object(name, 25)
    h = obj.workspace.resolution
    for axis in (0, 1):
        assert np.abs(np.diff(obj.sdf, axis=axis)).max() <= h * (1 + 1e-9)
    # Brute force against the outline sampled every `step` metres.
    step = 2e-4
    boundary = np.concatenate(
        [
            a + np.linspace(0, 1, int(np.ceil(np.hypot(*(b - a)) / step)) + 1)[:, None] * (b - a)
            for loop in obj.outline
            for a, b in itertools.pairwise(loop)
        ]
    )
    pts = np.random.default_rng(1).uniform(0, DEFAULT_EXTENT, size=(50, 2))
    brute = np.min(np.hypot(*(pts[:, None, :] - boundary[None]).transpose(2, 0, 1)), axis=1)
    d = np.abs(obj.signed_distance(pts))
    assert np.all(d <= brute + 1e-12)
    assert np.all(brute - d <= step / 2)


@pytest.mark.parametrize("name", ALL)
def test_sign_is_negative_inside_positive_outside(name: str) -> None:
    obj = make_object(name, 25)
    border = np.concatenate([obj.sdf[0], obj.sdf[-1], obj.sdf[:, 0], obj.sdf[:, -1]])
    assert np.all(border > 0)
    assert obj.sdf.min() < 0
    inner = obj.workspace.cell_centers()[obj.sdf.ravel() < 0]
    assert np.all(obj.inside(inner))


def test_holes_are_outside() -> None:
    centre = np.array([[0.5, 0.5]]) * DEFAULT_EXTENT
    assert make_object("tape_roll").signed_distance(centre)[0] > 0
    assert make_object("glyph:O").signed_distance(centre)[0] > 0
    assert make_object("loofa").signed_distance(centre)[0] < 0


@pytest.mark.parametrize("name", ALL)
def test_object_is_centred_and_fits_the_workspace(name: str) -> None:
    obj = make_object(name, 64)
    pts = np.concatenate(obj.outline) / DEFAULT_EXTENT
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    assert 0.4 <= np.max(hi - lo) <= 0.66
    assert np.all(np.abs(0.5 * (lo + hi) - 0.5) < 0.06)


@pytest.mark.parametrize("name", ALL)
def test_area_is_similar_across_grid_sizes(name: str) -> None:
    areas = []
    for n in GRIDS:
        obj = make_object(name, n)
        areas.append(obj.occupancy.sum() * obj.workspace.resolution**2)
    exact = make_object(name, 25).area
    np.testing.assert_allclose(areas, exact, rtol=0.15)
    assert areas[-1] == pytest.approx(exact, rel=0.05)


@pytest.mark.parametrize("name", ALL)
def test_observations_validate_and_leave_the_far_side_unobserved(name: str) -> None:
    obj = make_object(name, 25)
    obs = obj.observations
    again = GridObservations.create(
        sdf=obs.sdf,
        origin=obs.workspace.origin,
        resolution=obs.workspace.resolution,
        observed=obs.observed,
        noise=obs.noise,
    )
    X, y, noise = again.training_set()
    assert X.shape == (int(obs.observed.sum()), 2) and y.shape == noise.shape
    assert 0.5 <= obs.observed.mean() <= 0.9
    assert not obs.observed.all()
    # The outline facing the camera is constrained from both sides.
    assert np.any(obs.observed & obj.occupancy) and np.any(obs.observed & ~obj.occupancy)
    assert np.all(obs.noise >= DEFAULT_NOISE_STD**2 * (1 - 1e-12))
    # The workspace edge behind the object, seen from the camera, is in its shadow.
    centre = np.array([0.5, 0.5]) * DEFAULT_EXTENT
    reach = 0.48 * DEFAULT_EXTENT * obj.camera
    h = obs.workspace.resolution
    rn, cn = np.rint((centre - reach)[::-1] / h).astype(int)
    rf, cf = np.rint((centre + reach)[::-1] / h).astype(int)
    assert obs.observed[rn, cn] and not obs.observed[rf, cf]


def test_camera_can_be_overridden() -> None:
    below = make_object("loofa", 25, camera=(0.0, 1.0)).observations.observed
    above = make_object("loofa", 25, camera=(0.0, -2.0)).observations.observed
    assert below[1, 12] and not below[-2, 12]
    assert above[-2, 12] and not above[1, 12]


def test_without_occlusion_every_cell_is_observed() -> None:
    obj = make_object("water_bottle", 25, occlusion=False)
    assert obj.observations.observed.all()
    occluded = make_object("water_bottle", 25)
    np.testing.assert_array_equal(obj.observations.sdf, occluded.observations.sdf)


def test_seed_makes_observations_reproducible() -> None:
    a, b = make_object("marker", 25, seed=7), make_object("marker", 25, seed=7)
    c = make_object("marker", 25, seed=8)
    np.testing.assert_array_equal(a.observations.sdf, b.observations.sdf)
    np.testing.assert_array_equal(a.observations.observed, b.observations.observed)
    assert not np.array_equal(a.observations.sdf, c.observations.sdf)


def test_noise_is_gaussian_around_the_truth_with_the_given_variance() -> None:
    obj = make_object("stapler", 64, seed=3, occlusion=False)
    z = (obj.observations.sdf - obj.sdf) / np.sqrt(obj.observations.noise)
    assert abs(z.mean()) < 0.05 and abs(z.std() - 1) < 0.05
    exact = make_object("stapler", 25, noise=0.0)
    m = exact.observations.observed
    np.testing.assert_array_equal(exact.observations.sdf[m], exact.sdf[m])
    assert make_object("stapler", 25, noise=0.01).noise_std == 0.01


def test_extent_scales_the_object() -> None:
    small, big = make_object("loofa", 25), make_object("loofa", 25, extent=0.6)
    np.testing.assert_allclose(big.sdf, 2 * small.sdf)
    assert big.workspace.resolution == pytest.approx(0.6 / 24)
    assert big.noise_std == pytest.approx(2 * small.noise_std)


def test_object_specific_sensor_patches() -> None:
    base = DEFAULT_NOISE_STD
    centre = (12, 12)  # the cell at the workspace centre, n = 25
    # Transparent water bottle: large, very noisy, patchy returns inside the body.
    water = make_object("water_bottle", 25).observations
    assert np.sqrt(water.noise.max()) > 5 * base
    assert water.observed[centre] or water.observed[11, 12] or water.observed[13, 12]
    # Tape roll: the hole is seen from above, its edge is specular.
    tape = make_object("tape_roll", 25)
    assert tape.observations.observed[centre]
    edge = np.abs(np.hypot(*(tape.workspace.cell_centers() - 0.15).T) - 0.045) < 0.005
    assert np.sqrt(tape.observations.noise.ravel()[edge]).min() > 3 * base
    # Measuring cup: the handle is noisy and partly unobserved.
    cup = make_object("measuring_cup", 25)
    pts = cup.workspace.cell_centers() / DEFAULT_EXTENT
    handle = (np.hypot(*(pts - [0.66, 0.5]).T) < 0.14) & (pts[:, 0] > 0.58)
    observed = cup.observations.observed.ravel()[handle]
    assert 0 < observed.sum() < handle.sum()
    assert np.sqrt(cup.observations.noise.ravel()[handle]).min() > 4 * base


@pytest.mark.parametrize("n", (12, 16, 25, 64))
def test_measuring_cup_has_a_hole_between_handle_and_body(n: int) -> None:
    obj = make_object("measuring_cup", n)
    row = obj.sdf[round(0.5 * (n - 1))]  # the scanline through the handle's centre
    crossings = np.count_nonzero(np.diff(np.signbit(row).astype(int)))
    assert crossings >= 4
    assert len(obj.outline) == 2  # outer outline and the hole


@pytest.mark.parametrize("char", ["G", "S", "&", "A", "8", "é"])
def test_glyphs_build_from_font_outlines(char: str) -> None:
    obj = make_object(f"glyph:{char}", 16)
    assert obj.occupancy.any() and obj.area > 0
    assert obj.observations.observed.any()


@pytest.mark.parametrize("name", ["teapot", "glyph:", "glyph:AB", "glyph: ", "glyph:\u4e2d", 3])
def test_bad_names_raise_validation_error_naming_the_field(name: object) -> None:
    with pytest.raises(ValidationError) as info:
        make_object(name)  # type: ignore[arg-type]
    assert info.value.field == "object"
    assert info.value.reason


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"n": 11}, "object.n"),
        ({"n": 129}, "object.n"),
        ({"n": 25.0}, "object.n"),
        ({"n": True}, "object.n"),
        ({"seed": -1}, "object.seed"),
        ({"extent": 0.0}, "object.extent"),
        ({"extent": float("nan")}, "object.extent"),
        ({"noise": -0.1}, "object.noise"),
        ({"camera": (0.0, 0.0)}, "object.camera"),
        ({"camera": (1.0,)}, "object.camera"),
    ],
)
def test_bad_parameters_raise_validation_error_naming_the_field(kwargs: dict, field: str) -> None:
    with pytest.raises(ValidationError) as info:
        make_object("loofa", **kwargs)
    assert info.value.field == field
