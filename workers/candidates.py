"""A seeded generator of candidate grasp plans (paper §VI: random two-finger plans).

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

import numpy as np

from graspbandit.workers.errors import ValidationError

__all__ = ["random_grasp_plans"]


def random_grasp_plans(
    center: np.ndarray,
    radius: float,
    count: int,
    rng: np.random.Generator,
    *,
    margin: float = 0.3,
    offset: float = 0.6,
    max_angle: float = np.pi / 6,
) -> np.ndarray:
    """Draw ``count`` two-finger grasp plans around an object.

    Parameters
    ----------
    center : ndarray of shape (2,)
        Centre of the object, metres.
    radius : float
        Radius of the disc that holds the object, metres.
    count : int
    rng : numpy.random.Generator
    margin : float
        Fingers start at ``radius · (1 + margin)`` from the centre.
    offset : float
        Largest sideways offset of a line, as a fraction of ``radius``.
    max_angle : float
        Largest deviation of finger 2 from exactly opposing finger 1, radians.

    Returns
    -------
    ndarray of shape (count, 2, 2, 2)
        ``plans[i, j] = [a_j, b_j]`` for finger j of plan i.
    """
    if count < 1:
        raise ValidationError("generate.count", f"must be at least 1, got {count}")
    if not np.isfinite(radius) or radius <= 0:
        raise ValidationError("radius", f"must be positive, got {radius}")
    center = np.asarray(center, dtype=float)
    theta = rng.uniform(0.0, 2.0 * np.pi, count)
    delta = rng.uniform(-max_angle, max_angle, count)
    angles = np.stack([theta, theta + np.pi + delta], axis=1)  # (count, 2)
    u = rng.uniform(-offset * radius, offset * radius, (count, 2))
    d = np.stack([np.cos(angles), np.sin(angles)], axis=-1)  # (count, 2, 2) outward
    perp = np.stack([-d[..., 1], d[..., 0]], axis=-1)
    r_out = radius * (1.0 + margin)
    a = center + r_out * d + u[..., None] * perp
    b = a - r_out * d
    return np.stack([a, b], axis=2)
