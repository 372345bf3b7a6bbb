"""Expected centre of mass and torque scale of the uncertain shape (SPEC §4)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.special import ndtr

from graspbandit.workers.gpis import GPIS

__all__ = ["MassProperties", "mass_properties", "occupancy_probability"]


def occupancy_probability(gpis: GPIS, chunk: int = 4096) -> np.ndarray:
    """``P(x) = Φ(-μ(x)/σ(x))`` on every workspace cell, shape (rows, cols).

    σ is the latent posterior standard deviation (no measurement noise); where
    σ is 0 the probability is the indicator ``μ(x) < 0`` (½ on the surface).
    """
    ws = gpis.workspace_
    X = ws.cell_centers()
    out = np.empty(X.shape[0])
    for i in range(0, X.shape[0], chunk):
        mu, sd = gpis.predict(X[i : i + chunk], return_std=True)
        with np.errstate(divide="ignore", invalid="ignore"):
            p = ndtr(-mu / sd)
        out[i : i + chunk] = np.where(sd > 0, p, 0.5 * (1.0 - np.sign(mu)))
    return out.reshape(ws.size)


@dataclass(frozen=True)
class MassProperties:
    """Attributes
    ----------
    center_of_mass : ndarray of shape (2,)
        ``z = Σ x P(x) / Σ P(x)`` (paper Eq. 16), metres.
    torque_scale : float
        ρ: largest ``|x - z|`` over cells with ``P(x) ≥ 0.5``, else half the diagonal.
    occupancy : ndarray of shape (rows, cols)
        ``P(x)``.
    """

    center_of_mass: np.ndarray
    torque_scale: float
    occupancy: np.ndarray


def mass_properties(gpis: GPIS) -> MassProperties:
    """Centre of mass and torque scale of a fitted GPIS (SPEC §4)."""
    ws = gpis.workspace_
    P = occupancy_probability(gpis)
    X = ws.cell_centers()
    w = P.ravel()
    total = float(w.sum())
    # With nothing occupied at all the ratio is undefined; the workspace centre
    # is the only neutral choice.
    z = (w @ X) / total if total > 0 else X.mean(axis=0)
    inside = w >= 0.5
    if inside.any():
        rho = float(np.max(np.linalg.norm(X[inside] - z, axis=1)))
    else:
        rho = 0.5 * ws.diagonal
    if rho <= 0:
        rho = 0.5 * ws.diagonal
    return MassProperties(center_of_mass=z, torque_scale=rho, occupancy=P)
