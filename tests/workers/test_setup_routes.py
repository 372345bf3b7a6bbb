"""The accuracy contract of the low-rank set-up route against the exact route (SPEC §3).

On every bundled object at 25×25 (and 64×64, marked slow), for the lines of
random two-finger plans about the expected centre of mass:

* per line, max |Δμ_k| ≤ 0.01 σ_k for values and both gradient components;
* relative Frobenius error ≤ 1 % of the value block, the gradient block and
  the value–gradient block of the 3L×3L joint covariance;
* a two-sample KS test of contact positions and normal angles drawn by the
  two routes' samplers passes;
* per arm, |ΔE[Q]| between the two routes' joint distributions, estimated with
  20,000 paired draws (common random numbers through the symmetric square root
  of each covariance), is below the Monte-Carlo standard error at 20,000 samples.

The reference is ``setup="exact"``: the training set itself as the basis and
every line point predicted from it.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy import linalg, stats

from graspbandit.api.grasps import random_grasps
from graspbandit.workers import gpis as gpis_module
from graspbandit.workers.gpis import GPIS
from graspbandit.workers.lines import (
    apply_contact_rule,
    build_line_distributions,
    discretise_lines,
    line_joint_posterior,
    sample_contacts,
)
from graspbandit.workers.mass import mass_properties
from graspbandit.workers.objects import OBJECT_NAMES, make_object
from graspbandit.workers.quality import ferrari_canny

L = 50
SAMPLES = 20_000


class Case:
    """One object on one grid: both routes on the same fitted model, and its plans."""

    def __init__(self, name: str, n: int, plans: int) -> None:
        obs = make_object(name, n).observations
        fitted = GPIS(seed=0).fit(obs)
        self.exact = GPIS.from_params(fitted.params_, setup="exact").fit(obs)
        self.fast = GPIS.from_params(fitted.params_, setup="lowrank").fit(obs)
        mp = mass_properties(self.exact)
        self.com, self.rho = mp.center_of_mass, mp.torque_scale
        self.plans = random_grasps(self.com, self.rho, plans, np.random.default_rng(7))
        self.lines = np.concatenate(self.plans)
        self.points = discretise_lines(self.lines, L)
        self.mean_e, self.cov_e = line_joint_posterior(self.exact, self.points)
        self.mean_f, self.cov_f = line_joint_posterior(self.fast, self.points, setup="lowrank")


_CASES: dict[tuple[str, int], Case] = {}


def case(name: str, n: int) -> Case:
    key = (name, n)
    if key not in _CASES:
        _CASES[key] = Case(name, n, plans=20 if n <= 32 else 8)
    return _CASES[key]


def _check_moments(c: Case) -> None:
    sd = np.sqrt(np.maximum(np.einsum("nii->ni", c.cov_e), 0.0))  # (n, 3L)
    dmu = np.abs(c.mean_f - c.mean_e)
    # Where the exact sd is 0 the fast route must be exact too (to rounding).
    ratio = np.where(sd > 0, dmu / np.where(sd > 0, sd, 1.0), dmu * 1e12)
    assert ratio.max() <= 0.01, f"max |Δμ|/σ = {ratio.max():.3g}"
    blocks = {
        "values": (slice(0, L), slice(0, L)),
        "gradients": (slice(L, 3 * L), slice(L, 3 * L)),
        "value-gradient": (slice(L, 3 * L), slice(0, L)),
    }
    for label, (r, k) in blocks.items():
        ref = c.cov_e[:, r, k]
        err = np.linalg.norm(c.cov_f[:, r, k] - ref, axis=(1, 2)) / np.linalg.norm(ref, axis=(1, 2))
        assert err.max() <= 0.01, f"{label}: relative Frobenius error {err.max():.3g}"


def _check_samplers(c: Case) -> None:
    d_exact = build_line_distributions(c.exact, c.lines, setup="exact")
    d_fast = build_line_distributions(c.fast, c.lines, setup="lowrank")
    # The lines whose contacts are most uncertain give the test its power.
    spread = np.sqrt(np.einsum("nii->ni", c.cov_e[:, :L, :L])).max(axis=1)
    rows = np.argsort(spread)[-4:]
    n = 4000
    c1, n1, v1 = sample_contacts(d_exact, n, np.random.default_rng(1), rows=rows)
    c2, n2, v2 = sample_contacts(d_fast, n, np.random.default_rng(2), rows=rows)
    for j, line in enumerate(c.lines[rows]):
        p1, p2 = v1[j].mean(), v2[j].mean()
        pooled = (p1 + p2) / 2
        assert abs(p1 - p2) <= 4 * np.sqrt(max(pooled * (1 - pooled), 1e-12) * 2 / n) + 1e-12
        if v1[j].sum() < 50 or v2[j].sum() < 50:
            continue
        direction = (line[1] - line[0]) / np.linalg.norm(line[1] - line[0])
        t1, t2 = (c1[j][v1[j]] - line[0]) @ direction, (c2[j][v2[j]] - line[0]) @ direction
        a1 = np.arctan2(n1[j][v1[j], 1], n1[j][v1[j], 0])
        a2 = np.arctan2(n2[j][v2[j], 1], n2[j][v2[j], 0])
        assert stats.ks_2samp(t1, t2).pvalue > 1e-3, "contact positions differ"
        assert stats.ks_2samp(a1, a2).pvalue > 1e-3, "normal angles differ"


def _paired_contacts(
    mean: np.ndarray, cov: np.ndarray, points: np.ndarray, z: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Contacts from draws ``mean + Σ^½ z`` (symmetric root, so two close Σ pair up)."""
    w, U = linalg.eigh(0.5 * (cov + cov.T))
    root = (U * np.sqrt(np.maximum(w, 0.0))) @ U.T
    x = mean + z @ root  # (S, 3L)
    f, gx, gy = x[:, :L], x[:, L : 2 * L], x[:, 2 * L :]
    hit, k, s, contact = apply_contact_rule(points[None], f)
    rows = np.arange(x.shape[0])
    g = np.stack(
        [(1 - s) * gx[rows, k - 1] + s * gx[rows, k], (1 - s) * gy[rows, k - 1] + s * gy[rows, k]],
        axis=1,
    )
    norm = np.hypot(g[:, 0], g[:, 1])
    valid = hit & (norm > 0)
    normal = np.where(valid[:, None], -g / np.where(valid, norm, 1.0)[:, None], 0.0)
    return contact, normal, valid


def _check_qualities(c: Case, arms: int = 4) -> None:
    rng = np.random.default_rng(11)
    for a in range(arms):
        q = []
        z = [rng.standard_normal((SAMPLES, 3 * L)) for _ in range(2)]
        for mean, cov in ((c.mean_e, c.cov_e), (c.mean_f, c.cov_f)):
            parts = [
                _paired_contacts(mean[2 * a + j], cov[2 * a + j], c.points[2 * a + j], z[j])
                for j in range(2)
            ]
            contacts = np.stack([p[0] for p in parts], axis=1)
            normals = np.stack([p[1] for p in parts], axis=1)
            valid = np.stack([p[2] for p in parts], axis=1)
            q.append(ferrari_canny(contacts, normals, valid, c.com, c.rho, 0.5))
        se = q[0].std(ddof=1) / np.sqrt(SAMPLES)
        delta = abs(q[1].mean() - q[0].mean())
        assert delta <= max(se, 1e-12), f"arm {a}: |ΔE[Q]| = {delta:.3g} > SE {se:.3g}"


@pytest.mark.parametrize("name", OBJECT_NAMES)
def test_lowrank_route_meets_the_contract_at_25(name: str) -> None:
    c = case(name, 25)
    _check_moments(c)
    _check_samplers(c)
    _check_qualities(c, arms=2)


@pytest.mark.slow
@pytest.mark.parametrize("name", OBJECT_NAMES)
def test_lowrank_route_meets_the_contract_at_64(name: str) -> None:
    c = case(name, 64)
    assert c.fast.route_ == "lowrank"  # at 64×64 the basis is smaller than the training set
    _check_moments(c)
    _check_samplers(c)
    _check_qualities(c, arms=1)


def test_contract_check_fails_when_the_whitener_drops_too_much(monkeypatch) -> None:
    # Dropping the directions informed by up to 30 % of their prior precision
    # overstates covariances by up to 30 %: the contract's check must catch it
    # (at the default 1e-4 the same lines are 100× inside the bound).
    monkeypatch.setattr(gpis_module, "LINE_INFORMATION_RTOL", 0.3)
    c = Case("tape_roll", 25, plans=20)
    assert c.fast.line_basis().whitener.W.shape[0] < c.fast.line_basis().size
    with pytest.raises(AssertionError, match="relative Frobenius error"):
        _check_moments(c)
