"""A robot's cold call and how good its answer was: cases, ground truth, regret.

Shared by ``bench/bench_robot.py`` and ``bench/load/robots.py --cold``.

- :func:`make_case`: a new object from a generated family
  (:mod:`graspbandit.workers.objects.families`, seen through the simulated
  camera) plus ``grasps`` new two-finger grasp plans (``random_grasps``), all from
  ``(seed, stream, index)``. The plans are placed from the object's true extent
  (centre of its outline, radius of the disc that holds it), as a robot would
  from its segmentation, so a case does not depend on any fit.
- :func:`plan_body`: the ``POST /v1/plan`` body, observations inline.
- :func:`ground_truth`: ``E[Q]`` of every arm from an in-process run of the
  exact route (:class:`~graspbandit.workers.evaluator.GraspEvaluator`, every
  arm ``samples`` pulls, a random stream of its own), on the GPIS fitted the
  service's way (``GPIS(seed=FIT_SEED)``, set-up route ``exact``), with its
  centre of mass and torque scale. :class:`TruthCache` keeps it under
  ``bench/results/`` keyed by seed, with the fitted model, and recomputes an
  entry whose case or fit changed.
- :func:`grade` and :func:`quality_summary`: simple regret (SPEC §6) of an
  answer, as a share of the best ``E[Q]``, and whether it is ε-good.
"""

from __future__ import annotations

import hashlib
import inspect
import json
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from graspbandit.api.grasps import random_grasps
from graspbandit.service.shapes import FIT_SEED
from graspbandit.workers.evaluator import GraspEvaluator, validate_plans
from graspbandit.workers.gpis import GPIS
from graspbandit.workers.mass import mass_properties
from graspbandit.workers.objects.families import family_of, make_family_object
from graspbandit.workers.observations import GridObservations

__all__ = [
    "EPS_GOOD",
    "TRUTH_SAMPLES",
    "Case",
    "Truth",
    "TruthCache",
    "fit_key",
    "grade",
    "ground_truth",
    "make_case",
    "plan_body",
    "quality_summary",
    "reference_gpis",
]

TRUTH_SAMPLES = 5000
"""Pulls per arm of the ground-truth run (the issue asks for at least 5,000)."""
EPS_GOOD = 0.05
"""An answer is ε-good when its E[Q] is within this share of the best arm's."""
_TRUTH_VERSION = 1  # bump when the ground-truth computation changes
_STREAMS = {"d0.5": 1, "d1": 2, "moon": 3, "load": 4, "test": 5, "warm": 6}


@dataclass(frozen=True)
class Case:
    """One cold call: a generated object and its candidate grasps.

    Attributes
    ----------
    key : str
        ``"<stream>/<index>/n<n>/g<grasps>"``, unique within a seed.
    name : str
        The object, ``"<family>#<object seed>"``.
    observations : GridObservations
    plans : ndarray of shape (G, 2, 2, 2)
    fingerprint : str
        Hash of the observations and plans (a cached truth must match it).
    """

    key: str
    name: str
    observations: GridObservations
    plans: np.ndarray
    fingerprint: str


def _stream_id(stream: str) -> int:
    if stream not in _STREAMS:
        raise ValueError(f"unknown stream {stream!r}; known: {', '.join(_STREAMS)}")
    return _STREAMS[stream]


def make_case(seed: int, stream: str, index: int, grasps: int = 100, n: int = 25) -> Case:
    """Case ``index`` of ``stream`` (family ``family_of(index)``), fully seeded."""
    ss = np.random.SeedSequence([seed, _stream_id(stream), index])
    obj_seed = int(ss.generate_state(1)[0])
    obj = make_family_object(family_of(index), obj_seed, n)
    loops = np.concatenate(obj.outline)
    centre = 0.5 * (loops.min(axis=0) + loops.max(axis=0))
    radius = float(np.max(np.hypot(*(loops - centre).T)))
    rng = np.random.default_rng(ss.spawn(1)[0])
    plans = random_grasps(centre, radius, grasps, rng)
    obs = obj.observations
    h = hashlib.sha256()
    for arr in (obs.sdf, obs.observed, obs.noise, plans):
        h.update(np.ascontiguousarray(arr).tobytes())
    return Case(
        key=f"{stream}/{index}/n{n}/g{grasps}",
        name=obj.name,
        observations=obs,
        plans=plans,
        fingerprint=h.hexdigest()[:24],
    )


def plan_body(case: Case, deadline_s: float, job_seed: int = 0) -> bytes:
    """``POST /v1/plan`` JSON: the observations inline, the plans as ``grasps``."""
    body = {
        "shape": {"observations": case.observations.to_dict()},
        "grasps": [{"lines": p.tolist()} for p in case.plans],
        "budget": {"deadline_s": deadline_s},
        "seed": job_seed,
    }
    return json.dumps(body).encode()


@dataclass(frozen=True)
class Truth:
    """Ground truth of one case.

    Attributes
    ----------
    eq : ndarray of shape (G,)
        Monte-Carlo ``E[Q]`` of every arm.
    se : ndarray of shape (G,)
        Its standard error.
    samples : int
        Pulls per arm.
    center_of_mass : ndarray of shape (2,)
    torque_scale : float
        The mass properties of the in-process fit (a service answer whose
        resolved settings differ was graded on another model).
    """

    eq: np.ndarray
    se: np.ndarray
    samples: int
    center_of_mass: np.ndarray
    torque_scale: float

    @property
    def best(self) -> float:
        return float(self.eq.max())

    def to_dict(self, fingerprint: str) -> dict[str, Any]:
        return {
            "fingerprint": fingerprint,
            "version": _TRUTH_VERSION,
            "samples": self.samples,
            "eq": [float(f"{x:.6g}") for x in self.eq],
            "se": [float(f"{x:.3g}") for x in self.se],
            "center_of_mass": self.center_of_mass.tolist(),
            "torque_scale": self.torque_scale,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Truth:
        return cls(
            eq=np.asarray(d["eq"], dtype=float),
            se=np.asarray(d["se"], dtype=float),
            samples=int(d["samples"]),
            center_of_mass=np.asarray(d["center_of_mass"], dtype=float),
            torque_scale=float(d["torque_scale"]),
        )


def reference_gpis(case: Case) -> GPIS:
    """The GPIS of ``case`` fitted as the service fits it, on the exact set-up route."""
    if "setup" in inspect.signature(GPIS).parameters:  # GPIS with selectable routes
        return GPIS(seed=FIT_SEED, setup="exact").fit(case.observations)
    return GPIS(seed=FIT_SEED).fit(case.observations)  # exact is the only route


def fit_key(gpis: GPIS) -> str:
    """A fingerprint of a fitted model (its full parameters, SPEC §2)."""
    text = json.dumps(gpis.params_.to_dict(), sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def ground_truth(
    case: Case,
    samples: int = TRUTH_SAMPLES,
    seed: int = 0,
    chunk: int = 250,
    gpis: GPIS | None = None,
) -> Truth:
    """``E[Q]`` of every arm of ``case`` from ``samples`` exact-route pulls each.

    ``gpis`` is :func:`reference_gpis` of the case (fitted here if not given);
    the pulls use their own stream (``SeedSequence([seed, 7, fingerprint])``), so
    they share nothing with the service's samples.
    """
    gpis = reference_gpis(case) if gpis is None else gpis
    mp = mass_properties(gpis)
    ev = GraspEvaluator(
        gpis,
        validate_plans(case.plans),
        center_of_mass=mp.center_of_mass,
        torque_scale=mp.torque_scale,
    )
    arms = np.arange(len(case.plans))
    total = np.zeros(arms.size)
    total_sq = np.zeros(arms.size)
    rng = np.random.default_rng(np.random.SeedSequence([seed, 7, int(case.fingerprint, 16)]))
    done = 0
    while done < samples:
        step = min(chunk, samples - done)
        q = np.stack(ev.pull(arms, np.full(arms.size, step), rng))  # (G, step)
        total += q.sum(axis=1)
        total_sq += (q * q).sum(axis=1)
        done += step
    eq = total / samples
    var = np.maximum(total_sq / samples - eq * eq, 0.0) * samples / max(samples - 1, 1)
    return Truth(
        eq=eq,
        se=np.sqrt(var / samples),
        samples=samples,
        center_of_mass=np.asarray(mp.center_of_mass, dtype=float),
        torque_scale=float(mp.torque_scale),
    )


class TruthCache:
    """Ground truths of one seed in one JSON file (``<dir>/robot_truth_seed<seed>.json``).

    Entries are keyed by case key and pull count (a quick run's small truths
    never replace full ones) and used only if the case fingerprint, the fitted
    model (:func:`fit_key`: the case is refitted, which is cheap beside the
    pulls) and the truth version match; :meth:`get` computes and stores what is
    missing.
    """

    def __init__(self, directory: Path, seed: int, samples: int = TRUTH_SAMPLES) -> None:
        self.path = Path(directory) / f"robot_truth_seed{seed}.json"
        self.seed, self.samples = seed, samples
        self.entries: dict[str, Any] = {}
        if self.path.exists():
            self.entries = json.loads(self.path.read_text())
        self.hits = self.misses = 0
        self.compute_s = 0.0

    def get(self, case: Case) -> Truth:
        key = f"{case.key}/s{self.samples}"
        e = self.entries.get(key)
        gpis = reference_gpis(case)
        fit = fit_key(gpis)
        if (
            e is not None
            and e["fingerprint"] == case.fingerprint
            and e["version"] == _TRUTH_VERSION
            and e.get("fit") == fit
        ):
            self.hits += 1
            return Truth.from_dict(e)
        self.misses += 1
        t0 = time.process_time()
        truth = ground_truth(case, self.samples, self.seed, gpis=gpis)
        self.compute_s += time.process_time() - t0
        self.entries[key] = {**truth.to_dict(case.fingerprint), "fit": fit}
        return truth

    def save(self) -> None:
        """Write the file, keeping entries another run added since it was read."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if self.path.exists():
            self.entries = {**json.loads(self.path.read_text()), **self.entries}
        tmp = self.path.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_text(json.dumps(self.entries, separators=(",", ":"), sort_keys=True))
        os.replace(tmp, self.path)


def grade(truth: Truth, recommended: int | None, eps: float = EPS_GOOD) -> dict[str, Any]:
    """Simple regret of recommending arm ``recommended`` (None: no answer, the worst arm).

    Returns ``regret`` (``E[Q]`` of the best arm minus the recommendation's),
    ``regret_rel`` (that as a share of the best ``E[Q]``; 0 when every arm has
    ``E[Q] = 0``) and ``good`` (``regret <= eps · best``).
    """
    best = truth.best
    value = float(truth.eq.min() if recommended is None else truth.eq[recommended])
    regret = best - value
    rel = regret / best if best > 0 else 0.0
    return {"regret": regret, "regret_rel": rel, "good": bool(regret <= eps * best)}


def quality_summary(grades: list[dict[str, Any]]) -> dict[str, Any]:
    """Mean and p90 of the relative regret and the share of ε-good answers."""
    if not grades:
        return {"graded": 0, "regret_mean": None, "regret_p90": None, "p_good": None}
    rel = np.array([g["regret_rel"] for g in grades])
    good = np.array([g["good"] for g in grades], dtype=float)
    return {
        "graded": len(grades),
        "regret_mean": float(rel.mean()),
        "regret_p90": float(np.percentile(rel, 90)),
        "p_good": float(good.mean()),
        # binomial standard error of p_good, for the table's ± column
        "p_good_se": float(np.sqrt(good.mean() * (1 - good.mean()) / len(grades))),
    }
