"""The lowrank route's line model: values and normal derivatives at Chebyshev anchors (SPEC §3).

The along-line derivative comes from differentiating the value interpolant, so
these tests check the model against analytic functions and the kernel's own
derivative covariances, and the line basis against its stated budget.
"""

from __future__ import annotations

import numpy as np
import pytest

from graspbandit.workers.anchor_tables import anchor_rows
from graspbandit.workers.anchors import (
    anchor_count,
    chebyshev_nodes,
    line_model,
    residual_variance,
)
from graspbandit.workers.gpis import GPIS
from graspbandit.workers.kernel import se_value_gradient_cross
from graspbandit.workers.lowrank import LINE_PERTURBATION_BUDGET
from graspbandit.workers.objects import make_object


def _field(p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """An analytic test function and its gradient: f = sin(3x) cos(2y) + x y."""
    x, y = p[..., 0], p[..., 1]
    f = np.sin(3 * x) * np.cos(2 * y) + x * y
    fx = 3 * np.cos(3 * x) * np.cos(2 * y) + y
    fy = -2 * np.sin(3 * x) * np.sin(2 * y) + x
    return f, fx, fy


@pytest.mark.parametrize("angle", [0.0, 0.7, 2.4, -1.9])
def test_line_model_carries_values_and_normal_derivatives_to_every_gradient(angle: float) -> None:
    L, m = 50, 16
    a = np.array([0.3, -0.2])
    u = np.array([np.cos(angle), np.sin(angle)])
    length = 1.3
    v = np.array([-u[1], u[0]])
    t = np.linspace(0.0, 1.0, L)
    pts = a + t[:, None] * length * u
    anchors = a + chebyshev_nodes(m)[:, None] * length * u
    fa, fxa, fya = _field(anchors)
    x_anchors = np.concatenate([fa, fxa * v[0] + fya * v[1]])  # [f, ∂_v f]
    got = line_model(L, m, length, u) @ x_anchors
    f, fx, fy = _field(pts)
    np.testing.assert_allclose(got, np.concatenate([f, fx, fy]), atol=1e-9)


def test_anchor_count_meets_its_residual_and_grows_with_the_line() -> None:
    counts = []
    for length in (0.5, 1.0, 2.0, 3.0):
        m = anchor_count(length, 50, 1e-8)
        assert residual_variance(np.ceil(length * 8) / 8, 50, m) <= 1e-8
        assert m == 4 or residual_variance(np.ceil(length * 8) / 8, 50, m - 1) > 1e-8
        counts.append(m)
    assert counts == sorted(counts) and counts[0] < counts[-1]


def test_anchor_rows_match_the_kernel_derivative_covariances() -> None:
    rng = np.random.default_rng(4)
    X = rng.uniform(0, 0.3, (40, 2))
    a = rng.uniform(0, 0.3, (5, 2))
    ab = rng.normal(0, 0.1, (5, 2))
    u = ab / np.linalg.norm(ab, axis=1)[:, None]
    v = np.stack([-u[:, 1], u[:, 0]], axis=1)
    nodes = chebyshev_nodes(9)
    rows = anchor_rows(a, ab, v, nodes, X, 2e-4, 0.05)  # (5, 2, 9, 40)
    pts = a[:, None, :] + nodes[None, :, None] * ab[:, None, :]
    ref = se_value_gradient_cross(pts.reshape(-1, 2), X, 2e-4, 0.05).reshape(3, 5, 9, 40)
    np.testing.assert_allclose(rows[:, 0], ref[0], rtol=1e-12, atol=1e-20)
    normal = v[:, 0, None, None] * ref[1] + v[:, 1, None, None] * ref[2]
    np.testing.assert_allclose(rows[:, 1], normal, rtol=1e-10, atol=1e-18)


def test_line_basis_is_smaller_and_within_its_perturbation_budget() -> None:
    obs = make_object("tape_roll", 64).observations
    gp = GPIS(seed=0).fit(obs)
    lines, full = gp.line_basis(), gp.basis("lowrank")
    assert lines.route == full.route == "lowrank"
    assert lines.size < full.size
    N = gp.X_train_.shape[0]
    # Measured on the training points: at most twice the budget (the grid's tolerance).
    assert N * lines.error_bound / gp.noise_.min() <= 2 * LINE_PERTURBATION_BUDGET
    assert full.error_bound <= 1e-8 * gp.params_.variance  # predict and COM keep this one
    assert gp.basis_ is full


def test_exact_gpis_builds_lowrank_lines_on_request_only() -> None:
    obs = make_object("loofa", 25).observations
    params = GPIS(seed=0).fit(obs).params_
    gp = GPIS.from_params(params, setup="exact").fit(obs)
    assert "lines" not in gp._bases
    assert gp.line_basis().size <= gp.X_train_.shape[0]
