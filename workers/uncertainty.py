"""Uncertainty beyond shape: friction, object pose and finger placement (SPEC §3, §5).

* :class:`FrictionDist` is the friction coefficient ``mu`` of a job: a number,
  a uniform ``U[low, high]`` or a normal truncated to ``[0, max]``. A pull draws
  ``mu`` per sample, independently of the shape draw (jointly sampled, not
  correlated); the reward bound is ``sqrt(1 + mu_max²)``.
* :class:`Perturbation` moves the lines of action relative to the GPIS: a
  planar rigid motion of the object about the expected centre of mass
  (``translation_std`` metres per axis, ``rotation_std`` radians) per plan,
  and finger placement noise per line (``lateral_std`` across the line,
  ``approach_std`` along it). Moving a line costs a line set-up, so a job
  builds ``K = draws`` perturbed copies of every plan once and each sample
  draws one copy uniformly: rewards are exact draws from the K-point
  quadrature of the perturbation mixture, whose expectation differs from the
  continuous mixture's by a fixed, seeded Monte-Carlo error of order
  ``sd_k(E[Q | copy k]) / sqrt(K)`` that more pulls do not shrink.

Everything here takes arrays and explicit generators; no global state.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.special import ndtr, ndtri

from graspbandit.workers.errors import ValidationError

__all__ = [
    "DEFAULT_PERTURBATION_DRAWS",
    "MAX_PERTURBATION_DRAWS",
    "FrictionDist",
    "Perturbation",
    "perturb_lines",
    "sample_copies",
]

DEFAULT_PERTURBATION_DRAWS = 16
"""Perturbed copies of each plan (K) when a job does not choose."""

MAX_PERTURBATION_DRAWS = 256
"""Most copies: each costs one line set-up per line of every plan."""


def _number(value: Any, field: str, *, positive: bool = False) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ValidationError(field, f"must be a number, got {value!r}") from None
    if not math.isfinite(x) or x < 0 or (positive and x == 0):
        raise ValidationError(field, f"must be a finite value {'>' if positive else '>='} 0")
    return x


@dataclass(frozen=True)
class FrictionDist:
    """Distribution of the friction coefficient ``mu >= 0``.

    Attributes
    ----------
    kind : {"fixed", "uniform", "normal"}
    low, high : float
        Support ``[low, high]``: ``low = high = mu`` when fixed; ``[0, max]`` for
        the truncated normal.
    mean, std : float
        Of the untruncated normal (``kind == "normal"``); 0 otherwise.
    """

    kind: str
    low: float
    high: float
    mean: float = 0.0
    std: float = 0.0

    @classmethod
    def of(cls, value: Any, field: str = "friction") -> FrictionDist:
        """From a number, ``{"low", "high"}`` or ``{"mean", "std", "max"}`` (``max``
        required when ``std > 0``: the normal's support is unbounded)."""
        if isinstance(value, FrictionDist):
            return value
        if isinstance(value, Mapping):
            keys = set(value) - {"kind"}
            if keys == {"low", "high"}:
                low = _number(value["low"], f"{field}.low")
                high = _number(value["high"], f"{field}.high")
                if low > high:
                    raise ValidationError(f"{field}.high", f"must be >= low ({low}), got {high}")
                return cls("fixed", low, low) if low == high else cls("uniform", low, high)
            if keys in ({"mean", "std"}, {"mean", "std", "max"}):
                mean = _number(value["mean"], f"{field}.mean")
                std = _number(value["std"], f"{field}.std")
                top = value.get("max")
                if top is None:
                    if std > 0:
                        raise ValidationError(
                            f"{field}.max",
                            "is required: a normal has unbounded support, and the reward "
                            "bound sqrt(1 + mu_max²) needs a largest mu",
                        )
                    return cls("fixed", mean, mean)
                top = _number(top, f"{field}.max", positive=True)
                if top < mean:
                    raise ValidationError(f"{field}.max", f"must be >= mean ({mean}), got {top}")
                if std == 0:
                    return cls("fixed", mean, mean)
                return cls("normal", 0.0, top, mean, std)
            raise ValidationError(
                field,
                "must be a number, {'low', 'high'} (uniform) or {'mean', 'std', 'max'} "
                f"(normal truncated to [0, max]); got keys {sorted(keys)}",
            )
        mu = _number(value, field)
        return cls("fixed", mu, mu)

    @property
    def fixed(self) -> bool:
        return self.kind == "fixed"

    @property
    def upper(self) -> float:
        """``mu_max``, the largest coefficient drawn."""
        return self.high

    def draw(self, rng: np.random.Generator, size: int) -> float | np.ndarray:
        """``size`` coefficients (a float, drawing nothing, when fixed)."""
        if self.kind == "fixed":
            return self.low
        if self.kind == "uniform":
            return rng.uniform(self.low, self.high, size)
        # Inverse CDF on [Φ(α), Φ(β)]: exact for the truncated normal, and the
        # clip absorbs the last ulp of ndtri's rounding at the ends.
        lo = ndtr((self.low - self.mean) / self.std)
        hi = ndtr((self.high - self.mean) / self.std)
        x = self.mean + self.std * ndtri(rng.uniform(lo, hi, size))
        return np.clip(x, self.low, self.high)

    def expectation(self, f: Callable[[np.ndarray], np.ndarray], nodes: int = 2001) -> float:
        """``E[f(mu)]`` by the trapezoid rule on the support (a reference for tests)."""
        if self.kind == "fixed":
            return float(f(np.array([self.low]))[0])
        x = np.linspace(self.low, self.high, nodes)
        if self.kind == "uniform":
            w = np.ones_like(x)
        else:
            w = np.exp(-0.5 * ((x - self.mean) / self.std) ** 2)
        return float(np.trapezoid(w * f(x), x) / np.trapezoid(w, x))

    def to_dict(self) -> float | dict[str, Any]:
        """The resolved distribution as reported in a job's settings (a number when fixed)."""
        if self.kind == "fixed":
            return self.low
        if self.kind == "uniform":
            return {"kind": "uniform", "low": self.low, "high": self.high}
        return {
            "kind": "truncated_normal",
            "mean": self.mean,
            "std": self.std,
            "low": self.low,
            "max": self.high,
        }


@dataclass(frozen=True)
class Perturbation:
    """Pose and finger-placement noise of a job's grasp plans, and its K-point quadrature.

    Attributes
    ----------
    translation_std : float
        Object translation, metres per axis (isotropic normal).
    rotation_std : float
        Object rotation about the expected centre of mass, radians (normal).
    lateral_std : float
        Finger offset across each line of action, metres (normal, per line).
    approach_std : float
        Finger offset along each line of action, metres (normal, per line).
    draws : int
        K, the perturbed copies of every plan built once per job.
    seed : int
        Seed of the copies (the job's seed): every worker builds the same ones.
    """

    translation_std: float = 0.0
    rotation_std: float = 0.0
    lateral_std: float = 0.0
    approach_std: float = 0.0
    draws: int = DEFAULT_PERTURBATION_DRAWS
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("translation_std", "rotation_std", "lateral_std", "approach_std"):
            _number(getattr(self, name), name)
        if not 1 <= self.draws <= MAX_PERTURBATION_DRAWS:
            raise ValidationError(
                "perturbation_draws", f"must lie in [1, {MAX_PERTURBATION_DRAWS}], got {self.draws}"
            )

    @classmethod
    def of(
        cls,
        pose: Mapping[str, Any] | None,
        finger: Mapping[str, Any] | None,
        draws: int | None = None,
        seed: int = 0,
    ) -> Perturbation | None:
        """None when neither kind is given (the lines stay as planned)."""
        if pose is None and finger is None:
            return None
        pose, finger = pose or {}, finger or {}
        return cls(
            translation_std=_number(
                pose.get("translation_std", 0.0), "pose_uncertainty.translation_std"
            ),
            rotation_std=_number(pose.get("rotation_std", 0.0), "pose_uncertainty.rotation_std"),
            lateral_std=_number(finger.get("lateral_std", 0.0), "finger_noise.lateral_std"),
            approach_std=_number(finger.get("approach_std", 0.0), "finger_noise.approach_std"),
            draws=DEFAULT_PERTURBATION_DRAWS if draws is None else int(draws),
            seed=int(seed),
        )

    def to_dict(self) -> dict[str, Any]:
        return {
            "pose_uncertainty": {
                "translation_std": self.translation_std,
                "rotation_std": self.rotation_std,
            },
            "finger_noise": {"lateral_std": self.lateral_std, "approach_std": self.approach_std},
            "perturbation_draws": self.draws,
            "seed": self.seed,
        }

    def offsets(self, arm_lines: list[int]) -> dict[str, np.ndarray]:
        """The K seeded draws: ``translation`` (K, G, 2), ``rotation`` (K, G),
        ``lateral`` and ``approach`` (K, total_lines)."""
        k, g, total = self.draws, len(arm_lines), int(sum(arm_lines))
        pose = np.random.default_rng([self.seed, 19, 1])
        finger = np.random.default_rng([self.seed, 19, 2])
        return {
            "translation": pose.normal(0.0, 1.0, (k, g, 2)) * self.translation_std,
            "rotation": pose.normal(0.0, 1.0, (k, g)) * self.rotation_std,
            "lateral": finger.normal(0.0, 1.0, (k, total)) * self.lateral_std,
            "approach": finger.normal(0.0, 1.0, (k, total)) * self.approach_std,
        }

    def copies(
        self, lines: np.ndarray, arm_lines: list[int], center_of_mass: np.ndarray
    ) -> np.ndarray:
        """The K perturbed copies of every line, shape (K, total_lines, 2, 2)."""
        o = self.offsets(arm_lines)
        plan_of = np.repeat(np.arange(len(arm_lines)), arm_lines)
        return perturb_lines(
            lines,
            center_of_mass,
            o["translation"][:, plan_of],
            o["rotation"][:, plan_of],
            o["lateral"],
            o["approach"],
        )


def perturb_lines(
    lines: np.ndarray,
    center_of_mass: np.ndarray,
    translation: np.ndarray,
    rotation: np.ndarray,
    lateral: np.ndarray,
    approach: np.ndarray,
) -> np.ndarray:
    """Lines of action in the object's frame after finger and pose noise.

    A finger lands ``lateral`` across and ``approach`` along its commanded line
    (both ends move); then the object, displaced by ``translation`` and rotated
    by ``rotation`` about ``z`` in the gripper's frame, sees the gripper moved
    by the inverse motion: ``q' = R(-θ)(q - z - t) + z``.

    Parameters
    ----------
    lines : ndarray of shape (n, 2, 2)
    center_of_mass : ndarray of shape (2,)
    translation : ndarray of shape (..., n, 2)
    rotation, lateral, approach : ndarray of shape (..., n)

    Returns
    -------
    ndarray of shape (..., n, 2, 2)
    """
    a, b = lines[:, 0], lines[:, 1]
    d = (b - a) / np.linalg.norm(b - a, axis=1, keepdims=True)  # (n, 2)
    across = np.stack([-d[:, 1], d[:, 0]], axis=1)
    shift = lateral[..., None] * across + approach[..., None] * d  # (..., n, 2)
    q = lines + shift[..., None, :] - translation[..., None, :] - center_of_mass  # (..., n, 2, 2)
    cos, sin = np.cos(rotation)[..., None], np.sin(rotation)[..., None]  # (..., n, 1)
    x, y = q[..., 0], q[..., 1]
    # R(-θ) = [[cos, sin], [-sin, cos]]
    return np.stack([cos * x + sin * y, -sin * x + cos * y], axis=-1) + center_of_mass


def sample_copies(
    sample: Callable[[np.ndarray, int], tuple[np.ndarray, np.ndarray, np.ndarray]],
    rows: np.ndarray,
    count: int,
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``count`` grasps of each of A arms, each sample from a uniformly drawn copy.

    Parameters
    ----------
    sample : callable
        ``sample(rows, n)`` draws ``n`` contacts on each line row, returning
        contacts (R, n, 2), normals (R, n, 2) and valid (R, n), as
        :func:`graspbandit.workers.lines.sample_contacts`.
    rows : ndarray of int, shape (K, A, m)
        Line rows of copy k of arm a.
    count : int
    rng : numpy.random.Generator

    Returns
    -------
    contacts, normals : ndarray of shape (A, count, m, 2)
    valid : ndarray of bool, shape (A, count, m)

    Each arm draws its own copy per sample. The arms whose copy k was drawn
    about as often share one call: multiplicities are rounded up to a ladder
    of ratio ≈ 1.5, the surplus draws are discarded (keeping the first t of
    t' i.i.d. draws is still an i.i.d. draw), so the loop runs over a few
    (copy, rung) groups, never over samples.
    """
    k_all, arms, m = rows.shape
    which = rng.integers(k_all, size=(arms, count))
    c = np.empty((arms, count, m, 2))
    n = np.empty((arms, count, m, 2))
    v = np.empty((arms, count, m), dtype=bool)
    for k in range(k_all):
        mask = which == k  # (A, count)
        times = mask.sum(axis=1)
        rung = np.where(times > 0, _ladder(times), 0)
        for t in np.unique(rung[rung > 0]).tolist():
            sel = np.nonzero(rung == t)[0]
            cc, nn, vv = sample(rows[k, sel].ravel(), t)  # (|sel|·m, t, ...)
            a_idx, s_idx = np.nonzero(mask[sel])  # row-major: arm, then sample
            # The j-th sample of an arm in this group takes that arm's j-th draw.
            first = np.concatenate([[0], np.cumsum(times[sel])[:-1]])
            j_idx = np.arange(a_idx.size) - first[a_idx]
            arm_rows = sel[a_idx]
            cc = cc.reshape(sel.size, m, t, 2)[a_idx, :, j_idx]
            nn = nn.reshape(sel.size, m, t, 2)[a_idx, :, j_idx]
            vv = vv.reshape(sel.size, m, t)[a_idx, :, j_idx]
            c[arm_rows, s_idx], n[arm_rows, s_idx], v[arm_rows, s_idx] = cc, nn, vv
    return c, n, v


def _ladder(times: np.ndarray) -> np.ndarray:
    """Round counts ≥ 1 up to 1, 2, 3, 4, 6, 9, 13, 19, 28, ... (each ≈ 1.5× the last)."""
    rungs = [1, 2, 3, 4]
    while rungs[-1] < times.max():
        rungs.append(math.ceil(rungs[-1] * 1.5))
    ladder = np.asarray(rungs)
    return ladder[np.searchsorted(ladder, times)]
