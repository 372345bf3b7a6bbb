"""Small synthetic observations shared by the tests (import as ``from builders import ...``)."""

from __future__ import annotations

import numpy as np

from graspbandit.workers.observations import GridObservations


def ellipse_observations(
    n: int = 25, *, seed: int = 0, occlude: bool = True, std: float = 0.003
) -> GridObservations:
    """A noisy ellipse in a 0.3 m workspace; with ``occlude`` its top half is unseen."""
    h = 0.3 / (n - 1)
    gx, gy = np.meshgrid(np.arange(n) * h, np.arange(n) * h)
    sdf = np.hypot((gx - 0.15) / 1.3, gy - 0.15) - 0.06
    rng = np.random.default_rng(seed)
    observed = np.ones((n, n), bool)
    if occlude:
        observed[gy > 0.17] = False
    return GridObservations.create(
        sdf + rng.normal(0, std, sdf.shape), [0.0, 0.0], h, observed=observed, noise=std**2
    )
