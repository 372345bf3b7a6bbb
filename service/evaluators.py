"""The server's cache of grasp evaluators: an identical grasp set on the same shape, with
the same set-up and uncertainty settings, reuses its line-of-action distributions."""

from __future__ import annotations

import collections
import hashlib
from typing import Any

import numpy as np

from graspbandit.api import JobCreate
from graspbandit.service import admission
from graspbandit.service.shapes import FittedShape
from graspbandit.workers.evaluator import GraspEvaluator

__all__ = ["EvaluatorCache", "plans_digest"]


def plans_digest(plans: list[np.ndarray]) -> str:
    """SHA-256 of the grasp plans (their line counts and coordinates)."""
    h = hashlib.sha256()
    for p in plans:
        h.update(np.int64(p.shape[0]).tobytes())
        h.update(np.ascontiguousarray(p, dtype=np.float64).tobytes())
    return h.hexdigest()


class EvaluatorCache:
    """The ``size`` most recently used evaluators (0: none kept), least recent dropped."""

    def __init__(self, size: int) -> None:
        self.size = size
        # get an evaluator from (shape, plans digest, line points, set-up, friction,
        # perturbation, centre of mass, torque scale)
        self._key_to_evaluator: collections.OrderedDict[tuple[Any, ...], GraspEvaluator] = (
            collections.OrderedDict()
        )

    def get(
        self,
        fitted: FittedShape,
        plans: list[np.ndarray],
        body: JobCreate,
        com: np.ndarray,
        rho: float,
    ) -> GraspEvaluator:
        """The arms of a job, from the cache or built (line distributions built lazily)."""
        friction, perturbation = admission.resolve_uncertainty(body)
        key = (
            # A cut-short fit is not the shape's fit (docs/core.md): its arms are its own.
            (fitted.id, id(fitted.gpis)) if fitted.cut_short else fitted.id,
            plans_digest(plans),
            body.line_points,
            body.setup,
            friction,
            perturbation,
            tuple(float(c) for c in com),
            float(rho),
        )
        hit = self._key_to_evaluator.get(key)
        if hit is not None:
            self._key_to_evaluator.move_to_end(key)
            return hit
        ev = GraspEvaluator(
            fitted.gpis,
            plans,
            friction=friction,
            perturbation=perturbation,
            line_points=body.line_points,
            center_of_mass=com,
            torque_scale=rho,
            setup=body.setup,
        )
        if self.size > 0:
            self._key_to_evaluator[key] = ev
            while len(self._key_to_evaluator) > self.size:
                self._key_to_evaluator.popitem(last=False)
        return ev
