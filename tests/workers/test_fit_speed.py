"""The fast hyperparameter fit (#14 item 3) against an independent three-start fit, and its
time budget (#15 item 3).

Accuracy only: the speed goals (100 ms at 25×25, 300 ms at 64×64) are measured by
``bench/bench_fit.py``. The reference is scikit-learn's ``GaussianProcessRegressor``
with ``n_restarts_optimizer=2`` (three L-BFGS-B starts, as the fit before #14 had) on
the same model, fitting set and bounds; both fits are scored by scikit-learn's log
marginal likelihood on the *whole* training set.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import RBF, ConstantKernel, WhiteKernel

from graspbandit.workers.gpis import GPIS, GPParams
from graspbandit.workers.means import PriorMean, estimate_radial
from graspbandit.workers.objects import list_objects, make_object

OBJECTS = list_objects()  # the 7 household objects and 3 glyphs


def _radial(X: np.ndarray, y: np.ndarray) -> PriorMean:
    center, radius = estimate_radial(X, y, None)
    return PriorMean(kind="radial", center=center, radius=radius)


def _kernel(v: float, ell: float, nf: float, bounds: dict | None = None) -> object:
    b = bounds or {"v": "fixed", "l": "fixed", "nf": "fixed"}
    return ConstantKernel(v, b["v"]) * RBF(ell, b["l"]) + WhiteKernel(nf, b["nf"])


def sklearn_three_start(obs: object, seed: int = 0, max_fit_points: int = 800) -> GPParams:
    """The SPEC §2 model fitted by scikit-learn from three starts (the heuristic start
    and two random ones), on GPIS's fitting subset and within GPIS's documented bounds."""
    X, y, noise = obs.training_set()
    mean = _radial(X, y)
    rng = np.random.default_rng(seed)
    if len(y) > max_fit_points:  # the seeded subset GPIS fits on (docs/core.md)
        idx = np.sort(rng.choice(len(y), max_fit_points, replace=False))
        X, y, noise = X[idx], y[idx], noise[idx]
    resid = y - mean(X)
    v = float(np.mean(resid**2)) + 1e-2 * float(np.var(y))
    ws = obs.workspace
    h = ws.resolution
    bounds = {
        "v": (1e-4 * v, 1e2 * v),
        "l": (0.5 * h, max(ws.diagonal, h)),
        "nf": (1e-10 * v, 1e-1 * v),
    }
    gpr = GaussianProcessRegressor(
        _kernel(v, 4 * h, 1e-4 * v, bounds),
        alpha=noise,
        n_restarts_optimizer=2,
        random_state=seed,
    ).fit(X, resid)
    k = gpr.kernel_
    return GPParams(
        mean=mean,
        variance=float(k.k1.k1.constant_value),
        lengthscale=float(k.k1.k2.length_scale),
        noise_floor=float(k.k2.noise_level),
    )


def sklearn_lml(obs: object, p: GPParams) -> float:
    """scikit-learn's log marginal likelihood of ``p`` on the whole training set."""
    X, y, noise = obs.training_set()
    gpr = GaussianProcessRegressor(
        _kernel(p.variance, p.lengthscale, p.noise_floor), alpha=noise, optimizer=None
    ).fit(X, y - p.mean(X))
    return float(gpr.log_marginal_likelihood_value_)


def _check(name: str, n: int) -> None:
    obs = make_object(name, n).observations
    fast = GPIS(seed=0, setup="exact").fit(obs)
    assert fast.fit_report_ is not None and not fast.fit_report_.cut_short
    ref = sklearn_three_start(obs)
    gap = sklearn_lml(obs, fast.params_) - sklearn_lml(obs, ref)
    assert gap >= -1.0, (name, n, gap, fast.params_, ref)
    # The same likelihood as ours (an independent implementation of SPEC §2's).
    assert sklearn_lml(obs, fast.params_) == pytest.approx(
        fast.log_marginal_likelihood(), abs=1e-6 * len(obs.training_set()[1])
    )


@pytest.mark.parametrize("name", OBJECTS[:1])
def test_fit_is_within_one_nat_of_three_starts_at_25(name: str) -> None:
    _check(name, 25)


@pytest.mark.slow
@pytest.mark.parametrize("name", OBJECTS[1:])
def test_fit_is_within_one_nat_of_three_starts_at_25_on_every_object(name: str) -> None:
    _check(name, 25)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["water_bottle"])  # the worst gap measured (bench_fit: all)
def test_fit_is_within_one_nat_of_three_starts_at_64(name: str) -> None:
    _check(name, 64)


# ------------------------------------------------------------------ time budget
def _ticks() -> object:
    """A clock that advances one second each time it is read: the fit's budget is
    then a number of likelihood evaluations, the same on any machine."""
    counter = itertools.count()
    return lambda: float(next(counter))


@pytest.fixture(scope="module")
def obs25() -> object:
    return make_object("stapler", 25).observations


def test_a_spent_budget_returns_the_coarse_optimum_marked_cut_short(obs25: object) -> None:
    # The ladder and the coarse stage (≤ 200 points) always run; the budget stops the rest.
    gp = GPIS(seed=0).fit(obs25, time_budget_s=0.0)
    report = gp.fit_report_
    assert report.cut_short and report.stages == ("ladder", "coarse")
    full = GPIS(seed=0).fit(obs25)
    assert not full.fit_report_.cut_short
    assert full.fit_report_.stages == ("ladder", "coarse", "polish")
    # A usable model, worse than the full fit's but a real likelihood.
    assert np.isfinite(gp.log_marginal_likelihood())
    assert gp.log_marginal_likelihood() < full.log_marginal_likelihood()
    assert np.all(np.isfinite(gp.predict(gp.X_train_[:5])))


def test_an_ample_budget_gives_the_full_fit_exactly(obs25: object) -> None:
    full = GPIS(seed=0).fit(obs25)
    timed = GPIS(seed=0).fit(obs25, time_budget_s=1e6, clock=_ticks())
    assert not timed.fit_report_.cut_short
    assert timed.params_.to_dict() == full.params_.to_dict()
    assert timed.fit_report_.evaluations == full.fit_report_.evaluations


def test_a_fit_cut_in_its_polish_keeps_its_best_point_so_far(obs25: object) -> None:
    full = GPIS(seed=0).fit(obs25)
    needed = full.fit_report_.evaluations
    seen = set()
    cut_in_polish = []
    before_polish = None
    for budget in range(1, needed + 2):
        gp = GPIS(seed=0).fit(obs25, time_budget_s=float(budget), clock=_ticks())
        r = gp.fit_report_
        seen.add(r.stages)
        if not r.cut_short:
            assert gp.params_.to_dict() == full.params_.to_dict()
            continue
        assert r.stages == ("ladder", "coarse")  # they always run
        if before_polish is None:  # cut before the polish's first evaluation
            before_polish = gp.log_marginal_likelihood()
        cut_in_polish.append(gp.log_marginal_likelihood())
    assert ("ladder", "coarse") in seen and ("ladder", "coarse", "polish") in seen
    assert before_polish is not None and len(cut_in_polish) > 1
    # At 25×25 the fitting set is the training set: a polish's best point so far never
    # falls below the coarse optimum it started from, and the full fit is the best.
    assert min(cut_in_polish) >= before_polish - 1e-3
    assert full.log_marginal_likelihood() >= max(cut_in_polish) - 1e-9
