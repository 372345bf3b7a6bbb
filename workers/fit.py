"""The GPIS hyperparameter fit: maximum marginal likelihood, fast and within a time budget.

:class:`~graspbandit.workers.gpis.GPIS` decides what is free, the bounds and the
starts; this module maximises the log marginal likelihood over them (SPEC §2)
in log space for the positive parameters (a constant mean's ``c`` in raw
units). The schedule (``docs/core.md``, "Hyperparameter fitting"):

1. **ladder**: the deterministic starts (a lengthscale ladder) are scored on an
   evenly strided *coarse* subset of at most :data:`COARSE_FIT_POINTS` points
   (values only, a Cholesky each);
2. **coarse**: L-BFGS-B with analytic gradients from the best of them, on the
   coarse subset;
3. **polish**: on the whole fitting set, a bounded quasi-Newton search whose
   first Hessian is the coarse optimum's (finite differences of the analytic
   gradient, scaled by the ratio of the set sizes), so that it lands in a few
   evaluations; it stops when a step gains less than :data:`POLISH_NATS`;
4. **restarts** (``n_restarts``, default 0): L-BFGS-B from seeded log-uniform
   starts on the whole fitting set; the best wins.

With a ``time_budget_s`` the clock is checked before every likelihood
evaluation on the whole fitting set; when the budget is spent the fit stops and
returns the best point so far of the furthest stage reached, and its
:class:`FitReport` says ``cut_short``. The ladder and the coarse stage always
run (at most 200 points: 15–40 ms of CPU): a ladder point alone can be far
enough off that conditioning on it costs seconds (the low-rank route falls back
to the exact one at 64×64: 2.5 s of CPU on three bundled objects), while the
coarse optimum kept the low-rank route on the four objects checked (its
lengthscale within 1.6× of the full fit's).
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy import linalg, optimize
from scipy.linalg import lapack

from graspbandit.workers.linalg import psd_factor

__all__ = [
    "COARSE_FIT_POINTS",
    "POLISH_EVALUATIONS",
    "POLISH_NATS",
    "FitReport",
    "fit_hyperparameters",
    "lml_and_grad",
]

log = logging.getLogger(__name__)

#: The ladder and the coarse stage use at most this many (evenly strided) fitting points.
COARSE_FIT_POINTS = 200
#: Most likelihood evaluations of the polish on the whole fitting set.
POLISH_EVALUATIONS = 8
#: The polish stops when a step gains (or is predicted to gain) less than this, nats.
POLISH_NATS = 0.01
#: Largest polish step in any log parameter (a factor e per step).
_MAX_STEP = 1.0
#: Finite-difference step of the coarse Hessian, in log units.
_FD_STEP = 1e-4


@dataclass(frozen=True)
class FitReport:
    """What one hyperparameter fit did.

    Attributes
    ----------
    stages : tuple of str
        Stages completed, in order: ``ladder``, ``coarse``, ``polish``, ``restarts``.
    evaluations : int
        Likelihood evaluations, all stages.
    cut_short : bool
        The time budget ran out before the schedule ended; the parameters are
        the best point so far, not the full fit's.
    seconds : float
        Clock time of the fit.
    time_budget_s : float or None
    fit_points, coarse_points : int
        Sizes of the fitting set and of the coarse subset.
    """

    stages: tuple[str, ...]
    evaluations: int
    cut_short: bool
    seconds: float
    time_budget_s: float | None
    fit_points: int
    coarse_points: int

    def to_dict(self) -> dict[str, Any]:
        return {
            "stages": list(self.stages),
            "evaluations": self.evaluations,
            "cut_short": self.cut_short,
            "seconds": self.seconds,
            "time_budget_s": self.time_budget_s,
            "fit_points": self.fit_points,
            "coarse_points": self.coarse_points,
        }


class _OutOfTime(Exception):
    """Raised by an objective whose budget is spent (caught by :func:`fit_hyperparameters`)."""


@dataclass
class _Budget:
    clock: Callable[[], float]
    seconds: float | None
    start: float = field(init=False)
    evaluations: int = 0

    def __post_init__(self) -> None:
        self.start = self.clock()

    def elapsed(self) -> float:
        return self.clock() - self.start

    def check(self) -> None:
        if self.seconds is not None and self.elapsed() >= self.seconds:
            raise _OutOfTime


class _Coordinates:
    """The optimiser's coordinates: log values, except the noise floor's, which is
    ``u = log(noise_floor + n0)`` with ``n0`` the median measurement noise.

    The likelihood is flat in ``log noise_floor`` far below the measurement noise
    and steep near it; in ``u`` it is close to quadratic, so Newton steps from a
    coarse optimum (where the floor is often negligible) do not stall or overshoot.
    With noise-free data (``n0 = 0``) ``u`` is the log noise floor.
    """

    def __init__(self, free: Sequence[str], noise: np.ndarray, log_floor_min: float) -> None:
        self.j = free.index("noise_floor") if "noise_floor" in free else None
        self.n0 = float(np.median(noise)) if noise.size else 0.0
        self.floor_min = math.exp(log_floor_min) if self.j is not None else 0.0

    def inner(self, theta: np.ndarray) -> np.ndarray:
        """Log coordinates → the optimiser's."""
        out = np.array(theta, dtype=float)
        if self.j is not None:
            out[self.j] = math.log(math.exp(out[self.j]) + self.n0)
        return out

    def outer(self, u: np.ndarray) -> np.ndarray:
        """The optimiser's coordinates → log coordinates."""
        out = np.array(u, dtype=float)
        if self.j is not None:
            out[self.j] = math.log(max(math.exp(out[self.j]) - self.n0, self.floor_min))
        return out

    def chain(self, grad: np.ndarray, vals: dict[str, float]) -> np.ndarray:
        """A gradient in log coordinates → in the optimiser's."""
        if self.j is None:
            return grad
        out = grad.copy()
        nf = vals["noise_floor"]
        out[self.j] *= (nf + self.n0) / nf
        return out


class _Objective:
    """Negative log marginal likelihood (and gradient) on one set of points.

    Keeps the best point evaluated, so that a fit cut short returns it.
    """

    def __init__(
        self,
        D2: np.ndarray,
        resid: np.ndarray,
        noise: np.ndarray,
        free: list[str],
        fixed: dict[str, float | None],
        fit_constant: bool,
        budget: _Budget,
        coords: _Coordinates,
        checked: bool = True,
    ) -> None:
        self.coords = coords
        self.checked = checked  # whether evaluations check the time budget
        self.D2, self.resid, self.noise = D2, resid, noise
        self.free, self.fixed, self.fit_constant = free, fixed, fit_constant
        self.budget = budget
        self.best_f = math.inf
        self.best_x: np.ndarray | None = None

    @property
    def size(self) -> int:
        return self.resid.shape[0]

    def _args(self, theta: np.ndarray) -> tuple[np.ndarray, dict[str, float]]:
        vals = unpack(self.coords.outer(theta), self.free, self.fixed)
        c = float(theta[len(self.free)]) if self.fit_constant else 0.0
        return self.resid - c, vals

    def _keep(self, theta: np.ndarray, f: float) -> None:
        if f < self.best_f:
            self.best_f, self.best_x = f, np.array(theta, dtype=float)

    def __call__(self, theta: np.ndarray) -> tuple[float, np.ndarray]:
        if self.checked:
            self.budget.check()
        self.budget.evaluations += 1
        resid, vals = self._args(theta)
        lml, grad = lml_and_grad(self.D2, resid, self.noise, vals, self.free, self.fit_constant)
        self._keep(theta, -lml)
        return -lml, -self.coords.chain(grad, vals)

    def value(self, theta: np.ndarray) -> float:
        """The objective without its gradient (never checks the budget)."""
        self.budget.evaluations += 1
        resid, vals = self._args(theta)
        f = -lml_and_grad(self.D2, resid, self.noise, vals, [], False)[0]
        self._keep(theta, f)
        return f


def unpack(
    theta: np.ndarray, free: Sequence[str], fixed: dict[str, float | None]
) -> dict[str, float]:
    """Kernel hyperparameters from ``theta`` (log values of ``free``, in order) and ``fixed``."""
    vals = dict(fixed)
    for i, name in enumerate(free):
        vals[name] = float(np.exp(theta[i]))
    return vals  # type: ignore[return-value]


def fit_hyperparameters(
    D2: np.ndarray,
    resid: np.ndarray,
    noise: np.ndarray,
    free: list[str],
    fixed: dict[str, float | None],
    fit_constant: bool,
    log_bounds: list[tuple[float, float]],
    starts: list[np.ndarray],
    *,
    n_restarts: int = 0,
    rng: np.random.Generator | None = None,
    time_budget_s: float | None = None,
    clock: Callable[[], float] = time.perf_counter,
    coarse_points: int = COARSE_FIT_POINTS,
) -> tuple[np.ndarray, FitReport]:
    """Maximise the log marginal likelihood; returns ``(theta, report)``.

    Parameters
    ----------
    D2 : ndarray of shape (n, n)
        Squared distances between the fitting points.
    resid : ndarray of shape (n,)
        ``y - m(X)``, with a constant mean's ``c`` left out (it is ``theta[-1]``).
    noise : ndarray of shape (n,)
        Per-point measurement variances, without the noise floor.
    free : list of str
        Kernel parameters fitted, in the order of ``theta`` (log values).
    fixed : dict
        Values of the kernel parameters not in ``free``.
    fit_constant : bool
        ``theta`` ends with a constant mean's value.
    log_bounds : list of (float, float)
        Bounds of every ``theta`` entry.
    starts : list of ndarray
        Deterministic starts, scored on the coarse subset; the best is optimised.
    n_restarts : int, default 0
        Extra L-BFGS-B runs from log-uniform starts drawn with ``rng``.
    time_budget_s : float or None, default None
        Seconds the fit may take (by ``clock``); ``None`` runs the whole schedule.
    clock : callable, default ``time.perf_counter``
    """
    budget = _Budget(clock, time_budget_s)
    n = resid.shape[0]
    stride = max(1, -(-n // coarse_points))
    j = free.index("noise_floor") if "noise_floor" in free else None
    coords = _Coordinates(free, noise, log_bounds[j][0] if j is not None else 0.0)
    starts = [coords.inner(x) for x in starts]
    outer_bounds, log_bounds = log_bounds, list(log_bounds)
    if j is not None:
        lo, hi = log_bounds[j]
        log_bounds[j] = (math.log(math.exp(lo) + coords.n0), math.log(math.exp(hi) + coords.n0))
    whole = _Objective(D2, resid, noise, free, fixed, fit_constant, budget, coords)
    coarse = (
        whole
        if stride == 1
        else _Objective(
            D2[::stride, ::stride],
            resid[::stride],
            noise[::stride],
            free,
            fixed,
            fit_constant,
            budget,
            coords,
            checked=False,
        )
    )
    stages: list[str] = []
    # The furthest stage's objective: its best point is the answer when time runs out.
    current = coarse
    x = min(starts, key=coarse.value)
    stages.append("ladder")
    cut = False
    try:
        # A coarse optimum that the polish refines need not be tight; one that is the
        # answer (a fitting set no larger than the coarse one) is converged fully.
        ftol = POLISH_NATS / max(coarse.size, 1) if stride > 1 else 2.2e-9
        res = _lbfgsb(coarse, x, log_bounds, ftol=ftol)
        if res is not None:
            x = res.x
        stages.append("coarse")
        if stride > 1:
            current = whole
            B = _fd_hessian(coarse, x, log_bounds) * _hessian_scale(
                free, fit_constant, whole.size / coarse.size
            )
            x = _polish(whole, x, B, log_bounds)
            stages.append("polish")
        if n_restarts > 0:
            current = whole
            rng = rng if rng is not None else np.random.default_rng(0)
            for _ in range(n_restarts):
                start = coords.inner(np.array([rng.uniform(lo, hi) for lo, hi in outer_bounds]))
                _lbfgsb(whole, start, log_bounds)
            stages.append("restarts")
    except _OutOfTime:
        cut = True
    # The best point evaluated on the furthest stage's set (the ladder's, before any other).
    best = current.best_x if current.best_x is not None else coarse.best_x
    theta = x if best is None else best
    report = FitReport(
        stages=tuple(stages),
        evaluations=budget.evaluations,
        cut_short=cut,
        seconds=budget.elapsed(),
        time_budget_s=time_budget_s,
        fit_points=n,
        coarse_points=coarse.size,
    )
    return coords.outer(theta), report


def _lbfgsb(
    obj: _Objective,
    x0: np.ndarray,
    log_bounds: list[tuple[float, float]],
    ftol: float = 2.2e-9,
) -> Any:
    try:
        return optimize.minimize(
            obj,
            x0,
            jac=True,
            method="L-BFGS-B",
            bounds=log_bounds,
            options={"maxiter": 15000, "ftol": ftol},
        )
    except (np.linalg.LinAlgError, FloatingPointError) as exc:  # pragma: no cover
        log.warning("GPIS optimisation failed: %s", exc)
        return None


def _hessian_scale(free: Sequence[str], fit_constant: bool, ratio: float) -> np.ndarray:
    """How the coarse Hessian grows with ``ratio`` times the points, per entry.

    Measured on the bundled objects: the noise floor's curvature grows with the
    number of points (each brings its own noise), the kernel's about with its
    square root (dense points are correlated, so they add less information).
    """
    k = np.array([ratio if name == "noise_floor" else math.sqrt(ratio) for name in free])
    if fit_constant:
        k = np.append(k, math.sqrt(ratio))
    return np.sqrt(np.outer(k, k))


def _fd_hessian(
    obj: _Objective, x: np.ndarray, log_bounds: list[tuple[float, float]]
) -> np.ndarray:
    """Hessian of ``obj`` at ``x`` by forward differences of its gradient, made positive."""
    d = x.shape[0]
    _, g0 = obj(x)
    H = np.empty((d, d))
    for i in range(d):
        h = _FD_STEP if x[i] + _FD_STEP <= log_bounds[i][1] else -_FD_STEP
        xi = x.copy()
        xi[i] += h
        H[:, i] = (obj(xi)[1] - g0) / h
    H = 0.5 * (H + H.T)
    w, V = np.linalg.eigh(H)
    floor = max(1e-6 * float(np.max(np.abs(w))), 1e-8)
    return (V * np.maximum(w, floor)) @ V.T


def _polish(
    obj: _Objective,
    x: np.ndarray,
    B: np.ndarray,
    log_bounds: list[tuple[float, float]],
    max_evaluations: int = POLISH_EVALUATIONS,
    tol: float = POLISH_NATS,
) -> np.ndarray:
    """Bounded quasi-Newton descent from ``x`` with Hessian guess ``B`` (BFGS updates)."""
    lo = np.array([b[0] for b in log_bounds])
    hi = np.array([b[1] for b in log_bounds])
    f, g = obj(x)
    radius = _MAX_STEP
    for _ in range(max_evaluations - 1):
        # Coordinates at a bound whose gradient points outward stay there.
        stuck = ((x <= lo) & (g > 0)) | ((x >= hi) & (g < 0))
        move = ~stuck
        if not move.any():
            break
        p = np.zeros_like(x)
        p[move] = _step(B[np.ix_(move, move)], g[move], radius)
        s = np.clip(x + p, lo, hi) - x
        predicted = -(g @ s + 0.5 * s @ B @ s)
        if predicted < tol:
            break
        fn, gn = obj(x + s)
        yv = gn - g
        sy = float(s @ yv)
        if sy > 1e-12 * float(s @ s):
            Bs = B @ s
            B = B - np.outer(Bs, Bs) / float(s @ Bs) + np.outer(yv, yv) / sy
        if fn < f:
            gain = f - fn
            x, f, g = x + s, fn, gn
            if gain < tol:
                break
            if gain > 0.75 * predicted:
                radius = max(radius, 2.0 * float(np.max(np.abs(s))))
        else:
            radius = 0.25 * float(np.max(np.abs(s)))
    return x


def _step(B: np.ndarray, g: np.ndarray, radius: float) -> np.ndarray:
    """Levenberg–Marquardt step: ``-(B + λI)⁻¹ g`` with the least λ ≥ 0 keeping it in
    ``radius`` (max norm), so that a nearly flat direction (a noise floor far below
    the measurement noise) cannot shrink the steps of the others."""
    eye = np.eye(B.shape[0])
    p = -np.linalg.solve(B, g)
    if float(np.max(np.abs(p))) <= radius:
        return p
    lo, hi = 0.0, float(np.max(np.abs(g))) / radius + float(np.max(np.abs(B)))
    for _ in range(40):  # bisection on λ: a few 4×4 solves
        lam = 0.5 * (lo + hi)
        p = -np.linalg.solve(B + lam * eye, g)
        if float(np.max(np.abs(p))) > radius:
            lo = lam
        else:
            hi = lam
    return -np.linalg.solve(B + hi * eye, g)


def lml_and_grad(
    D2: np.ndarray,
    resid: np.ndarray,
    noise: np.ndarray,
    vals: dict[str, float],
    free: Sequence[str],
    fit_constant: bool,
) -> tuple[float, np.ndarray]:
    """Log marginal likelihood and its gradient in log hyperparameters (and raw c).

    One Cholesky (LAPACK ``potrf``) and, for the gradient, the lower triangle of
    the inverse from it (``potri``): about N³ flops. The gradient's traces use
    ``K = K_f + D`` (D the diagonal noise) and the zero diagonal of ``D2``, so
    only the lengthscale term needs an N×N product.

    Parameters
    ----------
    D2 : ndarray of shape (N, N)
        Squared distances between training points.
    resid : ndarray of shape (N,)
        ``y - m(X)``.
    noise : ndarray of shape (N,)
        Per-point measurement variances, without the noise floor.
    vals : dict
        ``variance``, ``lengthscale`` and ``noise_floor``.
    free : sequence of str
        Parameters whose gradient is wanted, in order.
    fit_constant : bool
        Append the derivative in a constant mean's value.

    Returns
    -------
    lml : float
    grad : ndarray of shape (len(free) + fit_constant,)
    """
    s2, ell, nf = vals["variance"], vals["lengthscale"], vals["noise_floor"]
    n = resid.shape[0]
    d = noise + nf
    want_grad = bool(free or fit_constant)
    K = np.multiply(D2, -0.5 / ell**2)
    np.exp(K, out=K)
    K *= s2
    # K_f ∘ D2 (zero diagonal), the lengthscale derivative times l², before K is overwritten.
    E = np.multiply(K, D2) if "lengthscale" in free else None
    K.flat[:: n + 1] += d
    # K is symmetric: its transpose is a Fortran-ordered view LAPACK factorises in place.
    c, info = lapack.dpotrf(K.T, lower=1, clean=1, overwrite_a=1)
    diag = np.diagonal(c)
    W: np.ndarray | None = None
    if info == 0 and np.all(diag > 0):
        alpha = linalg.cho_solve((c, True), resid, check_finite=False)
        logdet = 2.0 * float(np.sum(np.log(diag)))
        if want_grad:
            # The lower triangle of K⁻¹ (the cleaned upper triangle stays 0).
            W, _ = lapack.dpotri(c, lower=1, overwrite_c=1)
            w_diag = np.diagonal(W).copy()
            tr_scale = 2.0  # Σ over the full symmetric product = 2 Σ_lower - Σ_diag
    else:  # numerically singular: the jitter / eigen fallbacks of psd_factor
        K = np.exp(D2 * (-0.5 / ell**2)) * s2
        K.flat[:: n + 1] += d
        F = psd_factor(K)
        alpha = F.solve(resid)
        logdet = F.logdet()
        if want_grad:
            W = F.solve(np.eye(n))
            w_diag = np.diagonal(W).copy()
            tr_scale = 1.0
    lml = -0.5 * float(resid @ alpha) - 0.5 * logdet - 0.5 * n * math.log(2 * math.pi)
    grad: list[float] = []
    if want_grad:
        assert W is not None
        # d lml / d θ = ½ (αᵀ dK α - tr(K⁻¹ dK))
        for name in free:
            if name == "variance":  # dK = K_f = K - D
                quad = float(resid @ alpha) - float(d @ (alpha * alpha))
                tr = n - float(d @ w_diag)
            elif name == "lengthscale":  # dK = K_f ∘ D2 / l²
                assert E is not None
                quad = float(alpha @ (E @ alpha)) / ell**2
                # W is Fortran-ordered and E symmetric: W.T and E flatten alike.
                tr = tr_scale * float(np.vdot(W.T, E)) / ell**2
            else:  # noise floor: dK = nf I
                quad = nf * float(alpha @ alpha)
                tr = nf * float(np.sum(w_diag))
            grad.append(0.5 * (quad - tr))
        if fit_constant:
            grad.append(float(np.sum(alpha)))
    return float(lml), np.asarray(grad)
