"""The seeded generator of candidate grasp plans (paper §VI: random two-finger plans).

One implementation for the server's ``generate`` field, the core's benchmarks and
tests, and the client (which wraps the plans in :class:`~graspbandit.api.models.GraspIn`):
the same centre, radius, count and seed draw the same plans everywhere.

Each plan has two lines of action that approach the object from outside its
extent, from roughly opposite sides, as parallel-jaw fingers would:

1. ``θ ~ U[0, 2π)`` is the approach direction of finger 1; finger 2 comes
   from ``θ + π + δ`` with ``δ ~ U[-max_angle, max_angle]``.
2. Each finger's line is offset sideways (perpendicular to its approach) by
   ``u ~ U[-offset·R, offset·R]``, so plans cover off-centre and tangential grasps.
3. A line starts at distance ``R_out = R · (1 + margin)`` from the centre
   (outside the object, which lies within radius ``R`` of its centre) and
   ends ``R_out`` further in — at the centre's depth.

``center`` and ``R`` default to the expected centre of mass and the torque scale
of the GPIS (SPEC §4), i.e. the radius of the likely-occupied region.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

__all__ = ["random_grasps"]


def random_grasps(
    center: Sequence[float] | NDArray[np.floating],
    radius: float,
    count: int,
    seed: int | np.random.Generator = 0,
    *,
    margin: float = 0.3,
    offset: float = 0.6,
    max_angle: float = math.pi / 6,
) -> NDArray[np.float64]:
    """Draw ``count`` two-finger grasp plans around an object.

    Parameters
    ----------
    center : array-like of shape (2,)
        Centre of the object, metres.
    radius : float
        Radius R of the disc that holds the object, metres.
    count : int
        Number of plans, at least 1.
    seed : int or numpy.random.Generator, default=0
        An int seeds ``numpy.random.default_rng(seed)`` (as the server's
        ``generate.seed`` does); a Generator is drawn from as is.
    margin : float, default=0.3
        Fingers start at ``radius · (1 + margin)`` from the centre.
    offset : float, default=0.6
        Largest sideways offset of a line, as a fraction of ``radius``.
    max_angle : float, default=π/6
        Largest deviation of finger 2 from exactly opposing finger 1, radians.

    Returns
    -------
    ndarray of shape (count, 2, 2, 2)
        ``plans[i, j] = [a_j, b_j]`` for finger j of plan i (a = finger start).

    Raises
    ------
    ValueError
        ``count``, ``radius`` or ``center`` is invalid (the message names it).
    """
    if isinstance(count, bool) or int(count) != count or count < 1:
        raise ValueError(f"count must be a positive integer, got {count!r}")
    count = int(count)
    try:
        radius = float(radius)
    except (TypeError, ValueError):
        raise ValueError(f"radius must be a number, got {radius!r}") from None
    if not math.isfinite(radius) or radius <= 0:
        raise ValueError(f"radius must be positive and finite, got {radius!r}")
    c = np.asarray(center, dtype=float)
    if c.shape != (2,) or not np.all(np.isfinite(c)):
        raise ValueError(f"center must be a finite [x, y], got {center!r}")
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    theta = rng.uniform(0.0, 2.0 * np.pi, count)
    delta = rng.uniform(-max_angle, max_angle, count)
    angles = np.stack([theta, theta + np.pi + delta], axis=1)  # (count, 2)
    u = rng.uniform(-offset * radius, offset * radius, (count, 2))
    d = np.stack([np.cos(angles), np.sin(angles)], axis=-1)  # (count, 2, 2), outward
    perp = np.stack([-d[..., 1], d[..., 0]], axis=-1)
    r_out = radius * (1.0 + margin)
    a = c + r_out * d + u[..., None] * perp
    b = a - r_out * d
    return np.stack([a, b], axis=2)  # (count, 2 fingers, 2 ends, 2)
