"""Betting confidence sequences for rewards in ``[0, b]`` (Waudby-Smith & Ramdas 2023).

For one arm with rewards ``X_1, X_2, …`` scaled to ``x_i = X_i / b ∈ [0, 1]`` and
a candidate mean ``m``, the two capital processes

    K⁺_t(m) = Π_{i≤t} (1 + λ⁺_i(m) (x_i − m)),    K⁻_t(m) = Π_{i≤t} (1 − λ⁻_i(m) (x_i − m))

are non-negative martingales when ``m`` is the true mean, for any bets
``λ_i`` fixed before ``x_i`` is seen (predictable). Ville's inequality gives
``P(∃t: K⁺_t(μ) ≥ 1/α) ≤ α``, so ``{m : K⁺_t(m) < 1/α and K⁻_t(m) < 1/α}`` holds
the mean at every time with probability ≥ 1 − 2α (WSR 2023, Thm. 3, the
hedged capital process with θ = 1/2). No union over times is needed; the
union over K arms sets ``α = δ / (2K)``, so every arm's interval holds at every
time with probability ≥ 1 − δ, whatever the sampling rule (each arm's capital
is a martingale in the arm's own pull index).

Bets: the predictable plug-in of WSR eq. (26)-(27),

    λ_t  = sqrt(2 log(1/α) / (σ̂²_{t−1} t log(1 + t))),
    μ̂_t  = (1/2 + Σ_{i≤t} x_i) / (t + 1),   σ̂²_t = (1/4 + Σ_{i≤t} (x_i − μ̂_i)²) / (t + 1),
    λ⁺_t(m) = min(λ_t, c / m),   λ⁻_t(m) = min(λ_t, c / (1 − m)),   c = 1/2,

so every factor is at least ``1 − c > 0``. With these truncations each factor
of ``K⁺`` decreases in ``m`` and each of ``K⁻`` increases, so the rejected means
are ``[0, L_t) ∪ (U_t, 1]``: the set is an interval, and on a grid
``m_0 < … < m_{G−1}`` the largest rejected grid point below is a valid lower
bound (and the smallest above a valid upper one), off by at most one grid step.
The grid is quadratic, ``m_j = (j / (G − 1))²``, fine near 0 where grasp
qualities sit. The log-capital of every arm on the grid is kept, (K, G) per
side, and updated with each reward: O(G) per reward, vectorised.
"""

from __future__ import annotations

import base64
import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["DEFAULT_GRID", "TRUNCATION", "BettingCS", "log_capital", "plugin_bets"]

FloatArray = NDArray[np.float64]
DEFAULT_GRID = 400
TRUNCATION = 0.5


def plugin_bets(
    x: FloatArray, log_inv_alpha: float, t0: Any = 0, sx0: Any = 0.0, sv0: Any = 0.0
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """WSR predictable plug-in bets ``λ_t`` for scaled rewards ``x`` (..., k).

    ``t0, sx0, sv0`` (broadcast to ``x.shape[:-1]``) are the count, ``Σ x`` and
    ``Σ (x_i − μ̂_i)²`` of the rewards before ``x``. Returns ``(lam (..., k),
    sx (...), sv (...))``: the bets and the updated sums.
    """
    k = x.shape[-1]
    t0 = np.asarray(t0, dtype=np.float64)[..., None]
    t = t0 + np.arange(1, k + 1, dtype=np.float64)  # 1-based index of each reward
    csum = np.asarray(sx0, dtype=np.float64)[..., None] + np.cumsum(x, axis=-1)
    mu_hat = (0.5 + csum) / (t + 1.0)  # μ̂_t includes x_t
    dev = np.cumsum((x - mu_hat) ** 2, axis=-1)
    sv0 = np.asarray(sv0, dtype=np.float64)[..., None]
    sv_prev = sv0 + np.concatenate([np.zeros_like(dev[..., :1]), dev[..., :-1]], axis=-1)
    var_prev = (0.25 + sv_prev) / t  # σ̂²_{t−1} = (1/4 + Σ_{i<t}) / t
    lam = np.sqrt(2.0 * log_inv_alpha / (var_prev * t * np.log1p(t)))
    return lam, csum[..., -1], sv0[..., 0] + dev[..., -1]


def log_capital(
    x: FloatArray, lam: FloatArray, m: FloatArray, c: float = TRUNCATION
) -> tuple[FloatArray, FloatArray]:
    """Increments of ``log K⁺`` and ``log K⁻`` at means ``m`` (G,), summed over ``x`` (k,).

    ``lam`` (k,) are the plug-in bets of the rewards ``x`` (k,). Returns two (G,) arrays.
    """
    with np.errstate(divide="ignore"):
        cap_hi = np.where(m > 0, c / m, np.inf)
        cap_lo = np.where(m < 1, c / (1.0 - m), np.inf)
    d = x[:, None] - m[None, :]  # (k, G)
    lp = np.minimum(lam[:, None], cap_hi[None, :])
    lm = np.minimum(lam[:, None], cap_lo[None, :])
    return np.log1p(lp * d).sum(axis=0), np.log1p(-lm * d).sum(axis=0)


class BettingCS:
    """Betting confidence sequences of K arms on a grid of means (module docstring).

    Parameters
    ----------
    num_arms : int
    reward_bound : float
        ``b``; rewards lie in ``[0, b]``.
    delta : float
        Total failure probability over all arms and times.
    grid : int, default=400
        Grid points over ``[0, 1]`` (scaled means), quadratic spacing.

    Attributes
    ----------
    lower_, upper_ : ndarray of shape (K,)
        Running intersection of the intervals, in reward units.
    """

    def __init__(
        self, num_arms: int, reward_bound: float, delta: float, grid: int = DEFAULT_GRID
    ) -> None:
        if not 0.0 < delta < 1.0:
            raise ValueError(f"delta must lie in (0, 1), got {delta}")
        self.num_arms = K = int(num_arms)
        self.reward_bound = float(reward_bound)
        self.delta = float(delta)
        self.threshold = math.log(2.0 * K / delta)  # log(1/α), α = δ / (2K) per side
        self.m = (np.arange(grid, dtype=np.float64) / (grid - 1)) ** 2
        self.t = np.zeros(K, dtype=np.int64)
        self.sx = np.zeros(K)
        self.sv = np.zeros(K)
        self.log_plus = np.zeros((K, grid))
        self.log_minus = np.zeros((K, grid))
        self.lower_ = np.zeros(K)
        self.upper_ = np.full(K, self.reward_bound)

    def add(self, arm: int, rewards: FloatArray) -> None:
        """Bet on the rewards (k,) of one arm, in their order, and refresh its interval."""
        x = np.clip(np.asarray(rewards, dtype=np.float64) / self.reward_bound, 0.0, 1.0)
        if x.size == 0:
            return
        lam, self.sx[arm], self.sv[arm] = plugin_bets(
            x, self.threshold, self.t[arm], self.sx[arm], self.sv[arm]
        )
        self.t[arm] += x.size
        dp, dm = log_capital(x, lam, self.m)
        self.log_plus[arm] += dp
        self.log_minus[arm] += dm
        self._interval(arm)

    def _interval(self, arm: int) -> None:
        thr = self.threshold
        rej_lo = self.log_plus[arm] >= thr  # a prefix of the grid (K⁺ decreases in m)
        rej_hi = self.log_minus[arm] >= thr  # a suffix (K⁻ increases in m)
        G = self.m.size
        j = int(np.argmin(rej_lo)) if not rej_lo.all() else G  # first not rejected
        lo = self.m[j - 1] if j > 0 else 0.0
        jr = G - int(np.argmin(rej_hi[::-1])) if not rej_hi.all() else 0  # after last kept
        hi = self.m[jr] if jr < G else 1.0
        b = self.reward_bound
        self.lower_[arm] = max(self.lower_[arm], lo * b)
        self.upper_[arm] = min(self.upper_[arm], hi * b)

    def intervals(self, arms: NDArray[np.int64]) -> tuple[FloatArray, FloatArray]:
        """``(lower, upper)`` of ``arms``, copies."""
        return self.lower_[arms].copy(), self.upper_[arms].copy()

    def state(self) -> dict[str, Any]:
        """JSON-serialisable, exact (the capital grids as base64 of their float64 bytes)."""
        return {
            "t": self.t.tolist(),
            "sx": self.sx.tolist(),
            "sv": self.sv.tolist(),
            "log_plus": base64.b64encode(self.log_plus.tobytes()).decode(),
            "log_minus": base64.b64encode(self.log_minus.tobytes()).decode(),
            "lower": self.lower_.tolist(),
            "upper": self.upper_.tolist(),
        }

    def load_state(self, st: dict[str, Any]) -> None:
        """Inverse of :meth:`state`."""
        shape = self.log_plus.shape
        self.t = np.asarray(st["t"], dtype=np.int64)
        self.sx = np.asarray(st["sx"], dtype=np.float64)
        self.sv = np.asarray(st["sv"], dtype=np.float64)
        self.log_plus = np.frombuffer(base64.b64decode(st["log_plus"])).reshape(shape).copy()
        self.log_minus = np.frombuffer(base64.b64decode(st["log_minus"])).reshape(shape).copy()
        self.lower_ = np.asarray(st["lower"], dtype=np.float64)
        self.upper_ = np.asarray(st["upper"], dtype=np.float64)
