"""Ferrari–Canny L1 quality (SPEC §5), checked against qhull and closed-form cases.

The independent reference is ``scipy.spatial.ConvexHull``: its facet equations
``normal·x + offset <= 0`` have outward unit normals, so the origin is strictly
inside when every offset is negative and its distance to the nearest facet is
``min(-offset)``; a hull qhull refuses to build (flat input) scores 0.
"""

from __future__ import annotations

import warnings
from collections.abc import Iterator

import numpy as np
import pytest
from scipy.spatial import ConvexHull, QhullError

from graspbandit.workers.errors import ValidationError
from graspbandit.workers.quality import (
    contact_wrenches,
    ferrari_canny,
    ferrari_canny_from_wrenches,
    quality_upper_bound,
)

ATOL = 1e-9
METHODS = ("closed_form", "general")


def qhull_quality(wrenches: np.ndarray) -> np.ndarray:
    """Reference quality, one ``ConvexHull`` per grasp: (B, K, 3) → (B,)."""
    quality = np.zeros(len(wrenches))
    for b, w in enumerate(wrenches):
        try:
            offsets = ConvexHull(w).equations[:, 3]
        except QhullError:
            continue
        if np.all(offsets < 0):
            quality[b] = -offsets.max()
    return quality


def unit(angle: np.ndarray) -> np.ndarray:
    """Unit vectors at ``angle`` (radians), shape ``angle.shape + (2,)``."""
    return np.stack([np.cos(angle), np.sin(angle)], axis=-1)


def random_grasps(rng: np.random.Generator, batch: int, m: int) -> dict[str, np.ndarray]:
    """Keyword arguments of :func:`ferrari_canny` for ``batch`` random grasps.

    Half the grasps are unstructured (uniform contacts in a box, uniform normal
    directions), which are rarely in force closure; the other half spread the
    contacts round a ring with roughly inward normals, which often are, so
    that both outcomes of the hull test are well covered.
    """
    half = batch // 2
    contacts = rng.uniform(-1.0, 1.0, (batch, m, 2))
    normal_angle = rng.uniform(0.0, 2.0 * np.pi, (batch, m))
    ring = rng.uniform(0.0, 2.0 * np.pi, (half, 1)) + 2.0 * np.pi * np.arange(m) / m
    ring = ring + rng.normal(0.0, 0.4, (half, m))
    contacts[:half] = rng.uniform(0.3, 1.2, (half, m, 1)) * unit(ring)
    normal_angle[:half] = ring + np.pi + rng.normal(0.0, 0.5, (half, m))
    return {
        "contacts": contacts,
        "normals": unit(normal_angle),
        "valid": np.ones((batch, m), dtype=bool),
        "center_of_mass": rng.normal(0.0, 0.2, (batch, 2)),
        "torque_scale": rng.uniform(0.5, 2.0, batch),
        "friction": rng.uniform(0.05, 1.5, batch),
    }


def reference(grasps: dict[str, np.ndarray]) -> np.ndarray:
    wrenches = contact_wrenches(
        grasps["contacts"],
        grasps["normals"],
        grasps["center_of_mass"],
        grasps["torque_scale"],
        grasps["friction"],
    )
    return qhull_quality(wrenches)


@pytest.fixture(autouse=True)
def _floating_point_is_strict() -> Iterator[None]:
    """Any NaN, overflow, division by zero or warning in the code under test fails it."""
    with np.errstate(all="raise"), warnings.catch_warnings():
        warnings.simplefilter("error")
        yield


# ----------------------------------------------------------------- random vs qhull


@pytest.fixture(scope="module")
def two_finger() -> tuple[dict[str, np.ndarray], np.ndarray]:
    # 10^4 grasps also spans several of the kernels' internal blocks.
    grasps = random_grasps(np.random.default_rng(2015), 10_000, 2)
    return grasps, reference(grasps)


@pytest.mark.parametrize("method", METHODS)
def test_two_finger_quality_matches_qhull(two_finger, method):
    grasps, expected = two_finger
    np.testing.assert_allclose(ferrari_canny(**grasps, method=method), expected, rtol=0, atol=ATOL)


def test_random_two_finger_grasps_cover_both_outcomes(two_finger):
    _, expected = two_finger
    in_closure = np.mean(expected > 0)
    assert 0.1 < in_closure < 0.9


@pytest.mark.parametrize(("m", "batch"), [(3, 3000), (4, 2000)])
def test_general_path_matches_qhull_for_more_fingers(m, batch):
    grasps = random_grasps(np.random.default_rng(m), batch, m)
    expected = reference(grasps)
    assert 0.1 < np.mean(expected > 0) < 0.95
    np.testing.assert_allclose(ferrari_canny(**grasps), expected, rtol=0, atol=ATOL)


@pytest.mark.parametrize("k", [4, 5, 6, 8])
def test_general_path_matches_qhull_on_arbitrary_point_sets(k):
    rng = np.random.default_rng(100 + k)
    wrenches = rng.normal(0.0, 1.0, (1000, k, 3)) + rng.normal(0.0, 0.3, (1000, 1, 3))
    expected = qhull_quality(wrenches)
    assert 0.05 < np.mean(expected > 0) < 0.95
    np.testing.assert_allclose(
        ferrari_canny_from_wrenches(wrenches, method="general"), expected, rtol=0, atol=ATOL
    )


def test_closed_form_matches_general_path_on_arbitrary_tetrahedra():
    wrenches = np.random.default_rng(7).normal(0.0, 1.0, (5000, 4, 3))
    np.testing.assert_allclose(
        ferrari_canny_from_wrenches(wrenches, method="closed_form"),
        ferrari_canny_from_wrenches(wrenches, method="general"),
        rtol=0,
        atol=ATOL,
    )


# ------------------------------------------------------------------ degenerate cases


def grasp(contacts, normals, *, friction=0.5, center_of_mass=(0.0, 0.0), torque_scale=1.0):
    """Keyword arguments of :func:`ferrari_canny` for one grasp given as m×2 lists."""
    c = np.asarray(contacts, dtype=float)[None]
    n = np.asarray(normals, dtype=float)
    n = (n / np.linalg.norm(n, axis=-1, keepdims=True))[None]
    return {
        "contacts": c,
        "normals": n,
        "valid": np.ones(c.shape[:2], dtype=bool),
        "center_of_mass": np.asarray(center_of_mass, dtype=float),
        "torque_scale": torque_scale,
        "friction": friction,
    }


DEGENERATE = {
    # mu = 0: each cone collapses to its normal, so 2m wrenches are m points.
    "frictionless antipodal": grasp([[1, 0], [-1, 0]], [[-1, 0], [1, 0]], friction=0.0),
    "frictionless three fingers": grasp(
        [[1, 0], [-0.5, 0.8], [-0.5, -0.8]], [[-1, 0], [0.5, -0.8], [0.5, 0.8]], friction=0.0
    ),
    # Contacts at the centre of mass: every torque is 0, the hull is flat.
    "zero torques": grasp([[0, 0], [0, 0]], [[-1, 0], [1, 0]]),
    "zero torques, three fingers": grasp(
        [[0.2, 0.1]] * 3, [[-1, 0], [0.5, -0.8], [0.5, 0.8]], center_of_mass=(0.2, 0.1)
    ),
    # Both fingers push the same way: every force has a positive x component.
    "parallel normals": grasp([[1, 0], [-1, 0]], [[1, 0], [1, 0]]),
    "parallel normals, offset": grasp([[1, 0.3], [-1, -0.2]], [[1, 0.1], [1, 0.1]]),
    # Not parallel, but both pushing the same half-plane: a solid hull beside the origin.
    "same-side normals": grasp([[1, 0.3], [-1, -0.2]], [[1, 0.3], [1, -0.4]], friction=0.2),
    # Frictionless, collinear through the COM: all wrenches on one line.
    "antipodal collinear through COM, frictionless": grasp(
        [[1, 0], [-1, 0]], [[-1, 0], [1, 0]], friction=0.0
    ),
    # A pure couple on two parallel lines of action.
    "antiparallel offset lines": grasp([[-1, 0.4], [1, -0.4]], [[1, 0], [-1, 0]], friction=0.2),
    "duplicate contacts": grasp([[1, 0], [1, 0]], [[-1, 0], [-1, 0]]),
    "duplicate contact among three": grasp([[1, 0], [-1, 0], [-1, 0]], [[-1, 0], [1, 0], [1, 0]]),
    "two duplicates among four": grasp(
        [[1, 0], [1, 0], [-1, 0.1], [-1, 0.1]], [[-1, 0], [-1, 0], [1, 0.1], [1, 0.1]]
    ),
}


@pytest.mark.parametrize("case", DEGENERATE.values(), ids=DEGENERATE.keys())
def test_degenerate_grasp_matches_qhull(case):
    expected = reference(case)
    methods = METHODS if case["contacts"].shape[1] == 2 else ("general",)
    for method in methods:
        np.testing.assert_allclose(
            ferrari_canny(**case, method=method), expected, rtol=0, atol=ATOL
        )


@pytest.mark.parametrize(
    "case",
    [c for name, c in DEGENERATE.items() if "duplicate" not in name],
    ids=[name for name in DEGENERATE if "duplicate" not in name],
)
def test_grasp_without_force_closure_scores_zero(case):
    assert ferrari_canny(**case).tolist() == [0.0]


def test_duplicate_contact_does_not_change_quality():
    two = grasp([[1, 0], [-1, 0]], [[-1, 0], [1, 0]])
    three = DEGENERATE["duplicate contact among three"]
    assert ferrari_canny(**two)[0] > 0
    np.testing.assert_allclose(ferrari_canny(**three), ferrari_canny(**two), rtol=0, atol=ATOL)


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("plane", ["torque zero", "through the origin", "off the origin"])
def test_flat_wrench_set_scores_zero(method, plane):
    rng = np.random.default_rng(11)
    w = rng.normal(0.0, 1.0, (500, 4, 3))
    if plane == "torque zero":
        w[..., 2] = 0.0
    else:
        # Points on a random plane, written exactly so that rounding is the only thickness.
        u, v = rng.normal(size=(2, 500, 1, 3))
        a, b = rng.normal(size=(2, 500, 4, 1))
        shift = 0.0 if plane == "through the origin" else rng.normal(size=(500, 1, 3))
        w = shift + a * u + b * v
    expected = qhull_quality(w)
    np.testing.assert_allclose(
        ferrari_canny_from_wrenches(w, method=method), expected, rtol=0, atol=ATOL
    )
    np.testing.assert_allclose(
        ferrari_canny_from_wrenches(w, method=method), 0.0, rtol=0, atol=ATOL
    )


@pytest.mark.parametrize("thickness", [1e-15, 1e-13, 1e-11, 1e-9])
@pytest.mark.parametrize("k", [4, 6])
def test_nearly_flat_wrench_set_matches_qhull(k, thickness):
    w = np.random.default_rng(12).normal(0.0, 1.0, (1000, k, 3))
    w[..., 2] *= thickness
    expected = qhull_quality(w)
    for method in METHODS if k == 4 else ("general",):
        np.testing.assert_allclose(
            ferrari_canny_from_wrenches(w, method=method), expected, rtol=0, atol=ATOL
        )


def test_collinear_wrenches_score_zero():
    direction = np.array([0.3, -1.0, 2.0])
    for k in (4, 6):
        w = np.linspace(-2.0, 2.0, k)[None, :, None] * direction
        for method in METHODS if k == 4 else ("general",):
            assert ferrari_canny_from_wrenches(w, method=method).tolist() == [0.0]


def test_missing_contacts_score_zero_despite_garbage():
    grasps = random_grasps(np.random.default_rng(3), 400, 2)
    valid = grasps["valid"].copy()
    valid[::3, 0] = False
    valid[1::5, 1] = False
    valid[2::7] = False
    missing = ~valid
    contacts, normals = grasps["contacts"].copy(), grasps["normals"].copy()
    contacts[missing] = np.nan
    normals[missing] = np.array([np.inf, np.nan])
    full = valid.all(axis=1)
    expected = np.where(full, ferrari_canny(**grasps), 0.0)
    for method in METHODS:
        q = ferrari_canny(
            **{**grasps, "contacts": contacts, "normals": normals, "valid": valid}, method=method
        )
        np.testing.assert_allclose(q, expected, rtol=0, atol=ATOL)
        assert np.all(q[~full] == 0.0)


def test_all_contacts_missing_scores_zero():
    grasps = random_grasps(np.random.default_rng(4), 10, 3)
    grasps["valid"][:] = False
    grasps["contacts"][:] = np.nan
    assert ferrari_canny(**grasps).tolist() == [0.0] * 10


def test_empty_batch():
    empty = np.zeros((0, 2, 2))
    q = ferrari_canny(empty, empty, np.zeros((0, 2), dtype=bool), [0.0, 0.0], 1.0, 0.5)
    assert q.shape == (0,)


# -------------------------------------------------------------------- analytic case


def disk_antipodal(radius: float, friction: float) -> dict[str, np.ndarray]:
    """Antipodal grasp of a disk across its centre, torque scale = radius."""
    return grasp(
        [[radius, 0.0], [-radius, 0.0]],
        [[-1.0, 0.0], [1.0, 0.0]],
        friction=friction,
        torque_scale=radius,
    )


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("radius", [0.01, 1.0, 30.0])
@pytest.mark.parametrize("mu", [0.05, 0.3, 0.5, 1.0, 2.5])
def test_antipodal_disk_grasp_has_the_analytic_quality(method, radius, mu):
    # With torques τ = f_y at (r, 0) and τ = -f_y at (-r, 0) (the 1/ρ cancels r)
    # the wrenches are A = (-1, -μ, -μ), B = (-1, μ, μ), C = (1, μ, -μ) and
    # D = (1, -μ, μ), a tetrahedron symmetric about the origin. Face ABC has
    # normal (B - A) × (C - A) = (0, 2μ, 2μ) × (2, 2μ, 0) = 4μ(-μ, 1, -1) and
    # offset (-μ, 1, -1)·A = μ, so the origin is μ / sqrt(μ² + 2) from it, on
    # the side of D; by symmetry every face is that far.
    q = ferrari_canny(**disk_antipodal(radius, mu), method=method)
    np.testing.assert_allclose(q, mu / np.sqrt(2.0 + mu * mu), rtol=0, atol=1e-12)


def rigid_motion(
    grasps: dict[str, np.ndarray], angle: float, shift: np.ndarray
) -> dict[str, np.ndarray]:
    """The same grasps rotated by ``angle`` and translated by ``shift``, COM included."""
    rot = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    return {
        **grasps,
        "contacts": grasps["contacts"] @ rot.T + shift,
        "normals": grasps["normals"] @ rot.T,
        "center_of_mass": np.asarray(grasps["center_of_mass"]) @ rot.T + shift,
    }


@pytest.mark.parametrize("method", METHODS)
def test_quality_is_invariant_under_rigid_motion_of_the_disk_grasp(method):
    disk = disk_antipodal(0.7, 0.4)
    expected = 0.4 / np.sqrt(2.0 + 0.4**2)
    for angle, shift in [(0.3, (0.0, 0.0)), (2.0, (5.0, -3.0)), (-1.2, (-0.1, 0.02))]:
        q = ferrari_canny(**rigid_motion(disk, angle, np.array(shift)), method=method)
        np.testing.assert_allclose(q, expected, rtol=0, atol=1e-12)


@pytest.mark.parametrize("m", [2, 3])
def test_quality_is_invariant_under_rigid_motion_of_random_grasps(m):
    grasps = random_grasps(np.random.default_rng(20 + m), 1000, m)
    moved = rigid_motion(grasps, 0.9, np.array([3.0, -7.0]))
    np.testing.assert_allclose(ferrari_canny(**moved), ferrari_canny(**grasps), rtol=0, atol=ATOL)


# ------------------------------------------------------------------- bounds and NaN


@pytest.mark.parametrize("m", [2, 3, 4])
def test_quality_is_finite_and_within_the_a_priori_bound(m):
    rng = np.random.default_rng(30 + m)
    grasps = random_grasps(rng, 3000, m)
    # Wide ranges, including tiny torque scales that make torques dominate.
    grasps["friction"] = rng.uniform(0.0, 3.0, 3000)
    grasps["torque_scale"] = 10.0 ** rng.uniform(-3.0, 2.0, 3000)
    grasps["center_of_mass"] = rng.normal(0.0, 2.0, (3000, 2))
    q = ferrari_canny(**grasps)
    assert np.all(np.isfinite(q))
    assert np.all(q >= 0.0)
    assert np.all(q <= np.sqrt(1.0 + grasps["friction"] ** 2))
    assert np.any(q > 0.0)


def test_disk_grasp_approaches_but_never_exceeds_the_bound():
    mu = 0.5
    q = ferrari_canny(**disk_antipodal(1.0, mu))
    assert 0 < q[0] < quality_upper_bound(mu)


@pytest.mark.parametrize("mu", [0.0, 0.5, 2.0])
def test_quality_upper_bound(mu):
    assert quality_upper_bound(mu) == pytest.approx(np.sqrt(1.0 + mu * mu), rel=1e-15)


# ------------------------------------------------------------------------- wrenches


def test_contact_wrenches_follow_the_spec_formula_and_order():
    c = np.array([[[2.0, 1.0], [0.0, -1.0]]])
    n = np.array([[[0.0, -1.0], [0.6, 0.8]]])
    z, rho, mu = np.array([1.0, 0.0]), 2.0, 0.5
    w = contact_wrenches(c, n, z, rho, mu)
    # Contact 0: t = (1, 0); f± = (±0.5, -1); arm (1, 1); τ± = (1·-1 - 1·±0.5)/2.
    # Contact 1: t = (-0.8, 0.6); f± = (0.6 ∓ 0.4, 0.8 ± 0.3); arm (-1, -1);
    #            τ± = (-1·f_y + 1·f_x)/2.
    expected = [[0.5, -1.0, -0.75], [-0.5, -1.0, -0.25], [0.2, 1.1, -0.45], [1.0, 0.5, 0.25]]
    assert w.shape == (1, 4, 3)
    np.testing.assert_allclose(w[0], expected, rtol=0, atol=1e-15)


def test_per_grasp_parameters_equal_separate_calls():
    grasps = random_grasps(np.random.default_rng(5), 6, 2)
    q = ferrari_canny(**grasps)
    for b in range(6):
        one = ferrari_canny(
            grasps["contacts"][b : b + 1],
            grasps["normals"][b : b + 1],
            grasps["valid"][b : b + 1],
            grasps["center_of_mass"][b],
            grasps["torque_scale"][b],
            grasps["friction"][b],
        )
        np.testing.assert_allclose(one, q[b : b + 1], rtol=0, atol=1e-15)


# ----------------------------------------------------------------------- validation


def _bad(**override):
    return {**grasp([[1, 0], [-1, 0]], [[-1, 0], [1, 0]]), **override}


BAD_ARGUMENTS = {
    "negative friction": (_bad(friction=-0.1), "friction"),
    "NaN friction": (_bad(friction=np.nan), "friction"),
    "zero torque scale": (_bad(torque_scale=0.0), "torque_scale"),
    "negative torque scale": (_bad(torque_scale=-1.0), "torque_scale"),
    "contacts in 3-D": (_bad(contacts=np.zeros((1, 2, 3))), "contacts"),
    "contacts not batched": (_bad(contacts=np.zeros((2, 2))), "contacts"),
    "one contact": (
        _bad(
            contacts=np.zeros((1, 1, 2)),
            normals=np.array([[[1.0, 0.0]]]),
            valid=np.ones((1, 1), dtype=bool),
        ),
        "contacts",
    ),
    "normals mismatch": (_bad(normals=np.ones((1, 3, 2))), "normals"),
    "non-unit normal": (_bad(normals=np.array([[[-2.0, 0.0], [1.0, 0.0]]])), "normals"),
    "NaN in a valid contact": (_bad(contacts=np.array([[[np.nan, 0.0], [-1.0, 0.0]]])), "contacts"),
    "valid wrong shape": (_bad(valid=np.ones((1, 3), dtype=bool)), "valid"),
    "valid not boolean": (_bad(valid=np.ones((1, 2))), "valid"),
    "center of mass wrong shape": (_bad(center_of_mass=np.zeros(3)), "center_of_mass"),
    "friction wrong length": (_bad(friction=np.ones(2)), "friction"),
    "unknown method": (_bad(method="qhull"), "method"),
    "negative rtol": (_bad(rtol=-1.0), "rtol"),
}


@pytest.mark.parametrize(("kwargs", "field"), BAD_ARGUMENTS.values(), ids=BAD_ARGUMENTS.keys())
def test_bad_arguments_raise_validation_error_naming_the_field(kwargs, field):
    with pytest.raises(ValidationError) as info:
        ferrari_canny(**kwargs)
    assert info.value.field == field


def test_closed_form_refuses_more_than_two_contacts():
    grasps = random_grasps(np.random.default_rng(6), 4, 3)
    with pytest.raises(ValidationError) as info:
        ferrari_canny(**grasps, method="closed_form")
    assert info.value.field == "method"


@pytest.mark.parametrize(
    "wrenches", [np.zeros((4, 3)), np.zeros((2, 4, 2)), np.full((1, 4, 3), np.inf)]
)
def test_bad_wrenches_raise_validation_error(wrenches):
    with pytest.raises(ValidationError) as info:
        ferrari_canny_from_wrenches(wrenches)
    assert info.value.field == "wrenches"


def test_contact_wrenches_validate_their_arguments():
    with pytest.raises(ValidationError) as info:
        contact_wrenches(
            np.zeros((1, 2, 2)), np.array([[[1.0, 0.0], [0.0, 1.0]]]), [0.0, 0.0], 1.0, -0.5
        )
    assert info.value.field == "friction"


def test_upper_bound_rejects_negative_friction():
    with pytest.raises(ValidationError):
        quality_upper_bound(-1.0)


def test_fewer_than_four_wrenches_score_zero():
    w = np.random.default_rng(8).normal(size=(5, 3, 3))
    assert ferrari_canny_from_wrenches(w).tolist() == [0.0] * 5
