"""The contact rule and p(g): the fast conditional route against the full 3L joint."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from graspbandit.workers.errors import ValidationError
from graspbandit.workers.gpis import GPIS
from graspbandit.workers.lines import (
    apply_contact_rule,
    build_line_distributions,
    discretise_lines,
    sample_contacts,
    sample_contacts_joint,
)


def test_discretisation_is_evenly_spaced_and_includes_both_ends() -> None:
    pts = discretise_lines(np.array([[[0.0, 0.0], [1.0, 2.0]]]), 5)
    np.testing.assert_allclose(pts[0], [[0, 0], [0.25, 0.5], [0.5, 1], [0.75, 1.5], [1, 2]])
    with pytest.raises(ValidationError):
        discretise_lines(np.zeros((1, 2, 2)), 1)


def test_contact_rule_first_crossing_and_interpolation() -> None:
    pts = discretise_lines(np.array([[[0.0, 0.0], [4.0, 0.0]]]), 5)[0]
    f = np.array(
        [
            [2.0, 1.0, -1.0, 1.0, -3.0],  # crosses between 1 and 2 at s = 0.5
            [-0.1, 1.0, -1.0, 1.0, 1.0],  # starts inside: no contact
            [1.0, 1.0, 0.5, 0.1, 0.2],  # never crosses
            [1.0, 0.0, -1.0, -1.0, -1.0],
        ]
    )  # touches zero exactly at k = 1
    hit, k, s, c = apply_contact_rule(pts[None], f)
    np.testing.assert_array_equal(hit, [True, False, False, True])
    assert k[0] == 2 and s[0] == pytest.approx(0.5)
    np.testing.assert_allclose(c[0], [1.5, 0.0])
    np.testing.assert_allclose(c[3], [1.0, 0.0])


@pytest.fixture(scope="module")
def uncertain_lines() -> np.ndarray:
    # Lines into the occluded top of the ellipse (uncertain), the seen bottom and sideways.
    return np.array(
        [[[0.15, 0.29], [0.15, 0.12]], [[0.15, 0.01], [0.15, 0.2]], [[0.02, 0.22], [0.2, 0.15]]]
    )


def test_fast_route_matches_full_joint_distribution(
    ellipse_gpis: GPIS, uncertain_lines: np.ndarray
) -> None:
    n = 4000
    dist = build_line_distributions(ellipse_gpis, uncertain_lines)
    c1, n1, v1 = sample_contacts(dist, n, np.random.default_rng(1))
    c2, n2, v2 = sample_contacts_joint(ellipse_gpis, uncertain_lines, n, np.random.default_rng(2))
    for j, line in enumerate(uncertain_lines):
        # Hit rates: two-proportion z-test.
        p1, p2 = v1[j].mean(), v2[j].mean()
        pooled = (p1 + p2) / 2
        se = np.sqrt(max(pooled * (1 - pooled), 1e-12) * 2 / n)
        assert abs(p1 - p2) <= 4 * se + 1e-12
        direction = (line[1] - line[0]) / np.linalg.norm(line[1] - line[0])
        t1 = (c1[j][v1[j]] - line[0]) @ direction
        t2 = (c2[j][v2[j]] - line[0]) @ direction
        a1 = np.arctan2(n1[j][v1[j], 1], n1[j][v1[j], 0])
        a2 = np.arctan2(n2[j][v2[j], 1], n2[j][v2[j], 0])
        # Two-sample Kolmogorov–Smirnov on where the finger lands and the normal's angle.
        assert stats.ks_2samp(t1, t2).pvalue > 1e-3, f"line {j}: contact position differs"
        assert stats.ks_2samp(a1, a2).pvalue > 1e-3, f"line {j}: normal angle differs"
    # The occluded line really is uncertain, so the test has power.
    t_top = c1[0][v1[0]] @ np.array([0.0, 1.0])
    assert t_top.std() > 3e-3


def test_contacts_lie_on_their_lines_and_normals_are_unit(
    ellipse_gpis: GPIS, uncertain_lines: np.ndarray
) -> None:
    dist = build_line_distributions(ellipse_gpis, uncertain_lines, line_points=20)
    c, n, v = sample_contacts(dist, 500, np.random.default_rng(0))
    for j, (a, b) in enumerate(uncertain_lines):
        d = b - a
        rel = c[j][v[j]] - a
        cross = rel[:, 0] * d[1] - rel[:, 1] * d[0]
        np.testing.assert_allclose(cross, 0, atol=1e-12)
        t = rel @ d / (d @ d)
        assert np.all((t >= 0) & (t <= 1))
    np.testing.assert_allclose(np.linalg.norm(n[v], axis=1), 1.0, rtol=1e-12)
    assert np.all(n[~v] == 0)


def test_line_starting_inside_never_makes_contact(ellipse_gpis: GPIS) -> None:
    lines = np.array([[[0.15, 0.15], [0.15, 0.29]]])  # from the centre outwards
    dist = build_line_distributions(ellipse_gpis, lines)
    _, _, v = sample_contacts(dist, 300, np.random.default_rng(0))
    assert not v.any()


def test_row_subset_equals_building_that_subset(
    ellipse_gpis: GPIS, uncertain_lines: np.ndarray
) -> None:
    dist = build_line_distributions(ellipse_gpis, uncertain_lines)
    sub = build_line_distributions(ellipse_gpis, uncertain_lines[[2, 0]])
    a = sample_contacts(dist, 50, np.random.default_rng(5), rows=np.array([2, 0]))
    b = sample_contacts(sub, 50, np.random.default_rng(5))
    for x, y in zip(a, b, strict=True):
        np.testing.assert_allclose(x, y, atol=1e-12)


def test_measuring_cup_handle_gives_two_contact_modes() -> None:
    """Paper Fig. 6: a line through the handle lands on the handle or, past its hole, the body."""
    from graspbandit.workers.objects import make_object

    cup = make_object("measuring_cup", 25)
    gp = GPIS(seed=0).fit(cup.observations)
    y = 0.15  # a row through the handle, its hole and the body
    row = cup.occupancy[round(y / cup.workspace.resolution)]
    assert np.count_nonzero(np.diff(row.astype(int))) >= 4  # body | hole | handle
    line = np.array([[[0.295, y], [0.10, y]]])
    c, _, v = sample_contacts(build_line_distributions(gp, line), 4000, np.random.default_rng(0))
    x = c[0][v[0], 0]
    handle = np.mean((x > 0.21) & (x < 0.26))
    body = np.mean((x > 0.14) & (x < 0.19))
    gap = np.mean((x > 0.19) & (x < 0.205))
    assert handle > 0.5 and body > 0.01
    # Two separate modes: the hole between them holds less mass per metre than the body mode.
    assert gap / 0.015 < 0.5 * body / 0.05


def test_skipping_impossible_segments_changes_no_draw(
    ellipse_gpis: GPIS, uncertain_lines: np.ndarray
) -> None:
    """Gradient tables only where a crossing is possible give the very same samples."""
    lean = build_line_distributions(ellipse_gpis, uncertain_lines)
    full = build_line_distributions(ellipse_gpis, uncertain_lines, crossing_sigmas=np.inf)
    assert full.seg_ok.all() and not lean.seg_ok.all()
    a = sample_contacts(lean, 2000, np.random.default_rng(3))
    b = sample_contacts(full, 2000, np.random.default_rng(3))
    np.testing.assert_array_equal(a[2], b[2])
    for x, y in zip(a[:2], b[:2], strict=True):
        np.testing.assert_allclose(x, y, rtol=1e-9, atol=1e-12)


def test_tables_do_not_depend_on_which_lines_share_a_build(ellipse_gpis: GPIS) -> None:
    """Workers build arms in different groupings; a retried batch must replay bit for bit."""
    from graspbandit.api.grasps import random_grasps
    from graspbandit.workers.lines import LineDistributions

    lines = random_grasps(np.array([0.15, 0.15]), 0.09, 12, np.random.default_rng(0)).reshape(
        -1, 2, 2
    )
    together = build_line_distributions(ellipse_gpis, lines)
    apart = LineDistributions.concatenate(
        [
            build_line_distributions(ellipse_gpis, lines[i : i + k])
            for i, k in ((0, 1), (1, 5), (6, 18))
        ]
    )
    for name in ("mean_f", "factor", "seg_mean", "seg_gain", "seg_cov", "seg_ok", "rank"):
        np.testing.assert_array_equal(getattr(together, name), getattr(apart, name), name)
