"""The Gaussian process implicit surface (SPEC §2).

Written after scikit-learn's ``GaussianProcessRegressor``: the constructor only
stores parameters; :meth:`GPIS.fit` estimates what was not given and keeps the
learned state in trailing-underscore attributes (``params_``, ``factor_``,
``alpha_``); all solves go through a Cholesky (or, for numerically singular
covariances, an eigen) factor, never an explicit inverse.

The fitted model is summarised by :class:`GPParams`, a plain JSON-serialisable
record from which the same posterior is rebuilt exactly:
``GPIS.from_params(params).fit(observations)`` fits nothing and reproduces it.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from graspbandit.workers.errors import LimitExceeded, ValidationError
from graspbandit.workers.fit import FitReport, fit_hyperparameters, unpack
from graspbandit.workers.fit import lml_and_grad as _lml_and_grad
from graspbandit.workers.kernel import se_joint_prior, se_kernel, se_value_gradient_cross
from graspbandit.workers.linalg import PSDFactor, psd_factor
from graspbandit.workers.lowrank import (
    LINE_INFORMATION_RTOL,
    LINE_PERTURBATION_BUDGET,
    PosteriorBasis,
    exact_basis,
    lowrank_bases,
)
from graspbandit.workers.means import PriorMean, estimate_radial
from graspbandit.workers.observations import GridObservations, PointObservations, Workspace

__all__ = ["DEFAULT_SETUP", "GPIS", "MEMORY_LIMIT_BYTES", "SETUP_ROUTES", "GPParams"]

log = logging.getLogger(__name__)

#: Set-up routes (SPEC §3): ``lowrank`` (the default, see :mod:`graspbandit.workers.lowrank`)
#: and ``exact``, the reference.
SETUP_ROUTES = ("lowrank", "exact")
DEFAULT_SETUP = "lowrank"
#: Deterministic lengthscale starts tried on the coarse subset (see :mod:`.fit`).
LADDER_STEPS = 8
#: Peak memory a GPIS may plan for; requests above it are refused before any work.
MEMORY_LIMIT_BYTES = 2 * 1024**3
_GiB = 1024**3


@dataclass(frozen=True)
class GPParams:
    """The full GPIS model: prior mean and kernel hyperparameters.

    Attributes
    ----------
    mean : PriorMean
        Complete (every parameter set) once fitted.
    variance : float
        Kernel signal variance ``s2``, m².
    lengthscale : float
        Kernel lengthscale ``l``, metres.
    noise_floor : float
        Variance added to every measurement's own noise, m², ≥ 0.
    """

    mean: PriorMean
    variance: float
    lengthscale: float
    noise_floor: float

    def to_dict(self) -> dict[str, Any]:
        return {
            "mean": self.mean.to_dict(),
            "variance": self.variance,
            "lengthscale": self.lengthscale,
            "noise_floor": self.noise_floor,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> GPParams:
        return cls(
            mean=PriorMean.from_dict(d["mean"]),
            variance=float(d["variance"]),
            lengthscale=float(d["lengthscale"]),
            noise_floor=float(d["noise_floor"]),
        )


def _positive(value: float | None, field: str, *, allow_zero: bool = False) -> float | None:
    if value is None:
        return None
    v = float(value)
    if not math.isfinite(v) or v < 0 or (v == 0 and not allow_zero):
        raise ValidationError(
            field, f"must be {'non-negative' if allow_zero else 'positive'} and finite, got {value}"
        )
    return v


class GPIS:
    """Gaussian process implicit surface over a 2-D workspace.

    Parameters
    ----------
    mean : PriorMean, dict, str or None
        Prior mean (default ``radial`` estimated from the data, SPEC §2).
    variance, lengthscale, noise_floor : float or None
        Fixed hyperparameters; the ones left ``None`` are fitted by maximising
        the log marginal likelihood (:mod:`graspbandit.workers.fit`).
    n_restarts : int, default 0
        Extra optimiser starts drawn log-uniformly inside the bounds.
    max_fit_points : int
        Hyperparameters are fitted on at most this many training points (a
        seeded random subset) since each likelihood evaluation costs O(N³);
        the posterior always uses every point.
    seed : int
        Seeds the restarts and the subset.
    lengthscale_bounds : tuple of float
        Bounds as multiples of the workspace resolution (lower) and diagonal (upper).
    setup : {"lowrank", "exact"}, default "lowrank"
        Route of the posterior basis every prediction uses (SPEC §3 and
        :mod:`graspbandit.workers.lowrank`). ``lowrank`` falls back to ``exact``
        where it would not be smaller or not be exact to its bound; :attr:`route_`
        says which was used.
    memory_limit : int, default 2 GiB
        Conditioning that would need more memory raises :class:`LimitExceeded`.

    Attributes
    ----------
    params_ : GPParams
        The complete fitted model.
    X_train_ : ndarray of shape (N, 2)
    y_train_ : ndarray of shape (N,)
    noise_ : ndarray of shape (N,)
        Per-point variance ``noise_i + noise_floor``.
    factor_ : PSDFactor
        Factor of ``K(X, X) + diag(noise_)``.
    alpha_ : ndarray of shape (N,)
        ``K⁻¹ (y - m(X))``.
    basis_ : PosteriorBasis
        What predictions are computed from (route ``route_``).
    route_ : {"lowrank", "exact"}
    workspace_ : Workspace
    log_marginal_likelihood_value_ : float
    fit_report_ : FitReport or None
        What the hyperparameter fit did (None when every parameter was given).
    """

    def __init__(
        self,
        mean: PriorMean | dict[str, Any] | str | None = None,
        variance: float | None = None,
        lengthscale: float | None = None,
        noise_floor: float | None = None,
        *,
        n_restarts: int = 0,
        max_fit_points: int = 800,
        seed: int = 0,
        lengthscale_bounds: tuple[float, float] = (0.5, 1.0),
        setup: str = DEFAULT_SETUP,
        memory_limit: int = MEMORY_LIMIT_BYTES,
    ) -> None:
        self.mean = PriorMean.from_dict(mean)
        self.variance = _positive(variance, "gp.variance")
        self.lengthscale = _positive(lengthscale, "gp.lengthscale")
        self.noise_floor = _positive(noise_floor, "gp.noise_floor", allow_zero=True)
        self.n_restarts = int(n_restarts)
        self.max_fit_points = int(max_fit_points)
        self.seed = int(seed)
        self.lengthscale_bounds = lengthscale_bounds
        if setup not in SETUP_ROUTES:
            raise ValidationError("setup", f"must be one of {list(SETUP_ROUTES)}, got {setup!r}")
        self.setup = setup
        self.memory_limit = int(memory_limit)

    @classmethod
    def from_params(cls, params: GPParams | dict[str, Any], **kwargs: Any) -> GPIS:
        """A GPIS that fits nothing: rebuilds exactly the posterior ``params`` describe."""
        if isinstance(params, dict):
            params = GPParams.from_dict(params)
        return cls(
            mean=params.mean,
            variance=params.variance,
            lengthscale=params.lengthscale,
            noise_floor=params.noise_floor,
            **kwargs,
        )

    # ------------------------------------------------------------------ fit
    def fit(
        self,
        observations: GridObservations | PointObservations,
        *,
        time_budget_s: float | None = None,
        clock: Callable[[], float] = time.perf_counter,
    ) -> GPIS:
        """Estimate the missing parameters and condition on ``observations``.

        Parameters
        ----------
        observations : GridObservations or PointObservations
        time_budget_s : float or None, default None
            Seconds (by ``clock``) the hyperparameter fit may take; when they run
            out it returns its best point so far and ``fit_report_.cut_short`` is
            true. Its ladder and coarse stage (≤ 200 points) always run, and the
            conditioning after the fit is not counted. ``None``: the whole fit
            schedule of :mod:`graspbandit.workers.fit`.
        clock : callable, default ``time.perf_counter``
        """
        X, y, noise = observations.training_set()
        self.fit_report_: FitReport | None = None
        self.workspace_: Workspace = observations.workspace
        mean = self.mean
        if mean.kind == "radial" and not mean.is_complete:
            # The radius is estimated about the centre the model uses, given or not.
            center, radius = estimate_radial(X, y, mean.center)
            mean = PriorMean(
                kind="radial",
                center=center,
                radius=radius if mean.radius is None else mean.radius,
            )
        free = [
            name
            for name in ("variance", "lengthscale", "noise_floor")
            if getattr(self, name) is None
        ]
        fit_constant = mean.kind == "constant" and mean.value is None
        if free or fit_constant:
            params = self._optimise(X, y, noise, mean, free, fit_constant, time_budget_s, clock)
        else:
            params = GPParams(
                mean=mean,
                variance=self.variance,
                lengthscale=self.lengthscale,
                noise_floor=self.noise_floor,
            )
        self._condition(X, y, noise, params)
        return self

    def _condition(self, X: np.ndarray, y: np.ndarray, noise: np.ndarray, params: GPParams) -> None:
        self.params_ = params
        self.X_train_ = X
        self.y_train_ = y
        self.noise_ = noise + params.noise_floor
        self._bases: dict[str, PosteriorBasis] = {}
        self._exact: tuple[PSDFactor, np.ndarray, float] | None = None
        self._line_lowrank: PosteriorBasis | None = None
        self.basis_ = self.basis(self.setup)
        self.route_ = self.basis_.route

    def check_setup(self, route: str) -> None:
        """Raise before any work if ``route`` is unknown or would exceed the memory limit."""
        if route not in SETUP_ROUTES:
            raise ValidationError("setup", f"must be one of {list(SETUP_ROUTES)}, got {route!r}")
        if route == "exact" and self._exact is None:
            self._check_exact_memory()

    def _check_exact_memory(self, after_lowrank: bool = False) -> None:
        N = self.X_train_.shape[0]
        need = 3 * 8 * N * N  # K, its factor and a work copy
        if need > self.memory_limit:
            advice = "use setup 'lowrank' or fewer observed cells"
            if after_lowrank:  # the low-rank basis was tried and refused
                advice = (
                    "no low-rank basis met its error bound on these data; use fewer observed "
                    "cells (a coarser grid) or a longer lengthscale"
                )
            raise LimitExceeded(
                "setup",
                f"the exact route for {N:,} training points needs about {need / _GiB:.1f} GiB, "
                f"over the memory limit of {self.memory_limit / _GiB:.1f} GiB; {advice}",
            )

    def _exact_factor(self) -> tuple[PSDFactor, np.ndarray, float]:
        if self._exact is None:
            self._check_exact_memory()
            X, p = self.X_train_, self.params_
            K = se_kernel(X, X, p.variance, p.lengthscale)
            K[np.diag_indices_from(K)] += self.noise_
            factor = psd_factor(K)
            del K
            resid = self.y_train_ - p.mean(X)
            alpha = factor.solve(resid)
            lml = float(
                -0.5 * resid @ alpha
                - 0.5 * factor.logdet()
                - 0.5 * len(resid) * math.log(2 * math.pi)
            )
            if factor.method != "cholesky" or factor.jitter > 0:
                log.info("GPIS covariance needed %s (jitter %.3g)", factor.method, factor.jitter)
            self._exact = (factor, alpha, lml)
        return self._exact

    @property
    def factor_(self) -> PSDFactor:
        """Factor of ``K + D`` (built on first use when the route is ``lowrank``)."""
        self._check_fitted()
        return self._exact_factor()[0]

    @property
    def alpha_(self) -> np.ndarray:
        """``K⁻¹ (y - m(X))`` (built on first use when the route is ``lowrank``)."""
        self._check_fitted()
        return self._exact_factor()[1]

    @property
    def log_marginal_likelihood_value_(self) -> float:
        """Log marginal likelihood of the conditioned model on the route used, nats."""
        self._check_fitted()
        if self.route_ == "lowrank":
            return self._lowrank_lml
        return self._exact_factor()[2]

    def basis(self, route: str) -> PosteriorBasis:
        """The posterior basis of ``route`` (built once, then cached).

        ``lowrank`` gives the exact basis where a low-rank one would not be
        smaller than the training set or not meet its error bound.
        """
        self._check_fitted()
        if route not in SETUP_ROUTES:
            raise ValidationError("setup", f"must be one of {list(SETUP_ROUTES)}, got {route!r}")
        if route not in self._bases:
            if route == "lowrank":
                built = self._lowrank()
                if built is None:
                    if self._exact is None:
                        self._check_exact_memory(after_lowrank=True)
                    factor, alpha, _ = self._exact_factor()
                    basis = exact_basis(self.X_train_, factor, alpha, dense=True)
                else:
                    basis = built
            else:
                factor, alpha, _ = self._exact_factor()
                basis = exact_basis(self.X_train_, factor, alpha)
            self._bases[route] = basis
        return self._bases[route]

    def line_basis(self) -> PosteriorBasis:
        """The basis the ``lowrank`` route builds line distributions from (built once).

        A low-rank basis stopped at ``LINE_PERTURBATION_BUDGET`` (the neglected
        covariance at 1 % of the smallest noise variance): a prefix of
        :meth:`basis`'s pivots, whose 1e-12·s2 tolerance the centre of mass,
        ``predict`` and the shape route keep (both come from one pivoted
        Cholesky). The line distributions' accuracy contract (docs/core.md) is
        checked with it; where it is not built, ``basis("lowrank")``.
        """
        self._check_fitted()
        if "lines" not in self._bases:
            full = self.basis("lowrank")  # builds the line basis alongside
            self._bases["lines"] = full if self._line_lowrank is None else self._line_lowrank
        return self._bases["lines"]

    def _lowrank(self) -> PosteriorBasis | None:
        X, p = self.X_train_, self.params_
        full, lines = lowrank_bases(
            X,
            self.y_train_ - p.mean(X),
            self.noise_,
            p.variance,
            p.lengthscale,
            self.workspace_.extent,
            memory_limit=self.memory_limit,
            budgets=(0.0, LINE_PERTURBATION_BUDGET),
            information_rtols=(0.0, LINE_INFORMATION_RTOL),
        )
        self._line_lowrank = None if lines is None else lines.basis
        if full is None:
            return None
        self._lowrank_lml = full.log_marginal_likelihood
        return full.basis

    # --------------------------------------------------- marginal likelihood
    def _bounds(self, X: np.ndarray, y_scale: float) -> dict[str, tuple[float, float]]:
        ws = self.workspace_
        lo_l = self.lengthscale_bounds[0] * ws.resolution
        hi_l = self.lengthscale_bounds[1] * max(ws.diagonal, 2 * lo_l)
        v = max(y_scale, 1e-12)
        return {
            "variance": (1e-4 * v, 1e2 * v),
            "lengthscale": (lo_l, hi_l),
            "noise_floor": (1e-10 * v, 1e-1 * v),
        }

    def _optimise(
        self,
        X: np.ndarray,
        y: np.ndarray,
        noise: np.ndarray,
        mean: PriorMean,
        free: list[str],
        fit_constant: bool,
        time_budget_s: float | None = None,
        clock: Callable[[], float] = time.perf_counter,
    ) -> GPParams:
        rng = np.random.default_rng(self.seed)
        if X.shape[0] > self.max_fit_points:
            idx = np.sort(rng.choice(X.shape[0], self.max_fit_points, replace=False))
            Xf, yf, nf = X[idx], y[idx], noise[idx]
        else:
            Xf, yf, nf = X, y, noise
        base = mean if not fit_constant else PriorMean(kind="constant", value=0.0)
        resid = yf - base(Xf)
        y_scale = float(np.mean(resid**2)) + float(np.var(yf)) * 1e-2
        bounds = self._bounds(Xf, y_scale)
        fixed = {
            "variance": self.variance,
            "lengthscale": self.lengthscale,
            "noise_floor": self.noise_floor,
        }
        log_bounds = [tuple(np.log(bounds[name])) for name in free]
        if fit_constant:
            # The constant mean is searched on the data's range in raw units.
            log_bounds.append((float(yf.min()), float(yf.max())))
        D2 = np.sum((Xf[:, None, :] - Xf[None, :, :]) ** 2, axis=-1)
        starts = self._initial_ladder(free, bounds, fit_constant, yf)
        theta, report = fit_hyperparameters(
            D2,
            resid,
            nf,
            free,
            fixed,
            fit_constant,
            log_bounds,
            starts,
            n_restarts=self.n_restarts,
            rng=rng,
            time_budget_s=time_budget_s,
            clock=clock,
        )
        self.fit_report_ = report
        if report.cut_short:
            log.info("GPIS fit cut short after %.3f s (%s)", report.seconds, report.stages)
        vals = unpack(theta, free, fixed)
        if fit_constant:
            mean = PriorMean(kind="constant", value=float(theta[len(free)]))
        return GPParams(
            mean=mean,
            variance=vals["variance"],
            lengthscale=vals["lengthscale"],
            noise_floor=vals["noise_floor"],
        )

    def _initial_ladder(
        self,
        free: list[str],
        bounds: dict[str, tuple[float, float]],
        fit_constant: bool,
        y: np.ndarray,
    ) -> list[np.ndarray]:
        """Deterministic starts: the heuristic one with a ladder of lengthscales."""
        base = self._initial(free, bounds, fit_constant, y)
        if "lengthscale" not in free:
            return [base]
        i = free.index("lengthscale")
        lo, hi = np.log(bounds["lengthscale"])
        hi = min(hi, np.log(self.workspace_.diagonal / 2)) if hi > lo else hi
        out = []
        for v in np.linspace(lo, max(hi, lo), LADDER_STEPS):
            th = base.copy()
            th[i] = v
            out.append(th)
        return out

    def _initial(
        self,
        free: list[str],
        bounds: dict[str, tuple[float, float]],
        fit_constant: bool,
        y: np.ndarray,
    ) -> np.ndarray:
        guess = {
            "variance": bounds["variance"][0] * 1e4,
            "lengthscale": 4.0 * self.workspace_.resolution,
            "noise_floor": bounds["noise_floor"][0] * 1e6,
        }
        theta = [np.log(np.clip(guess[n], *bounds[n])) for n in free]
        if fit_constant:
            theta.append(float(np.median(y)))
        return np.array(theta)

    def log_marginal_likelihood(self, params: GPParams | None = None) -> float:
        """Log marginal likelihood of the training data under ``params`` (default: fitted)."""
        params = params or self.params_
        X = self.X_train_
        D2 = np.sum((X[:, None, :] - X[None, :, :]) ** 2, axis=-1)
        vals = {
            "variance": params.variance,
            "lengthscale": params.lengthscale,
            "noise_floor": params.noise_floor,
        }
        noise = self.noise_ - self.params_.noise_floor
        lml, _ = _lml_and_grad(D2, self.y_train_ - params.mean(X), noise, vals, [], False)
        return lml

    # ------------------------------------------------------------ posterior
    def _check_fitted(self) -> None:
        if not hasattr(self, "params_"):
            raise RuntimeError("GPIS is not fitted; call fit(observations) first")

    def predict(
        self, P: np.ndarray, *, return_std: bool = False, return_cov: bool = False
    ) -> tuple[np.ndarray, ...] | np.ndarray:
        """Posterior of the latent SDF (no measurement noise) at points P.

        Parameters
        ----------
        P : ndarray of shape (n, 2)

        Returns
        -------
        mean : ndarray of shape (n,)
        std : ndarray of shape (n,), if ``return_std``
        cov : ndarray of shape (n, n), if ``return_cov``
        """
        self._check_fitted()
        p = self.params_
        P = np.asarray(P, dtype=float)
        b = self.basis_
        Ks = se_kernel(P, b.points, p.variance, p.lengthscale)  # (n, M)
        mu = p.mean(P) + Ks @ b.alpha
        if not (return_std or return_cov):
            return mu
        V = b.whiten(Ks.T)  # (r, n)
        out: list[np.ndarray] = [mu]
        if return_std:
            var = p.variance - np.einsum("ij,ij->j", V, V)
            out.append(np.sqrt(np.maximum(var, 0.0)))
        if return_cov:
            out.append(se_kernel(P, P, p.variance, p.lengthscale) - V.T @ V)
        return tuple(out)

    def predict_joint(self, P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Joint posterior of values and gradients ``[f(P), ∂xf(P), ∂yf(P)]``.

        Parameters
        ----------
        P : ndarray of shape (L, 2)

        Returns
        -------
        mean : ndarray of shape (3L,)
            Values, then x-derivatives, then y-derivatives.
        cov : ndarray of shape (3L, 3L)
        """
        self._check_fitted()
        p = self.params_
        P = np.asarray(P, dtype=float)
        L = P.shape[0]
        b = self.basis_
        cross = se_value_gradient_cross(P, b.points, p.variance, p.lengthscale)
        cross = cross.reshape(3 * L, -1)  # (3L, M)
        prior_mean = np.concatenate([p.mean(P), p.mean.gradient(P).T.ravel()])
        mu = prior_mean + cross @ b.alpha
        V = b.whiten(cross.T)  # (r, 3L)
        cov = se_joint_prior(P, p.variance, p.lengthscale) - V.T @ V
        return mu, cov
