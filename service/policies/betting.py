"""Betting confidence sequences for rewards in ``[0, b]`` (Waudby-Smith & Ramdas 2023).

For one arm with rewards ``X_1, X_2, …`` scaled to ``x_i = X_i / b ∈ [0, 1]`` and
a candidate mean ``m``, the two capital processes

    K⁺_t(m) = Π_{i≤t} (1 + λ⁺_i(m) (x_i − m)),    K⁻_t(m) = Π_{i≤t} (1 − λ⁻_i(m) (x_i − m))

are non-negative martingales when ``m`` is the true mean, for any bets
``λ_i ≥ 0`` fixed before ``x_i`` is seen (predictable: they may depend on every
reward seen before, of any arm). Ville's inequality gives
``P(∃t: K⁺_t(μ) ≥ 1/α) ≤ α`` (WSR 2023, Thm. 3, one side of the hedged capital
process). A rejection of ``m`` by ``K⁺`` excludes means below it, one by ``K⁻``
means above it.

**Cells, not monotonicity.** The capital is kept on a grid ``0 = m_0 < … <
m_{G−1} = 1`` (quadratic, ``m_j = (j/(G−1))²``, G = 1000 by default, fine near 0 where grasp
qualities sit), and the bet of grid point ``m_j`` is used for every mean of its
cell: ``(m_{j−1}, m_j]`` for ``K⁺``, ``[m_j, m_{j+1})`` for ``K⁻``. Each factor
``1 + λ (x − m)`` decreases in ``m`` for a fixed ``λ ≥ 0`` (and ``1 − λ (x − m)``
increases), so the capital at ``m_j`` is a lower bound of the capital of every
mean of its cell: a rejected grid point rejects its whole cell, whatever the
bets, and the largest run of rejected cells from 0 (from 1) gives a valid lower
(upper) bound. A rejected cell stays rejected (its log-capital is set to +inf):
on the event that the CS holds at every time, no past rejection held the mean.
Truncating ``λ⁺(m_j) ≤ c/m_j`` and ``λ⁻(m_j) ≤ c/(1 − m_j)``, ``c = 1/2``, keeps
every factor of the cell at least ``1 − c > 0``.

**Bets** (``bets``), both predictable, with ``μ̂_{t−1} = (1/2 + Σ_{i<t} x_i)/t``
and ``σ̂²_{t−1} = (1/4 + Σ_{i<t} (x_i − μ̂_i)²)/t`` (μ̂_i includes x_i):

* ``"hybrid"`` (default): the larger of the two below at each grid point (the
  plug-in bet only on the side of ``μ̂_{t−1}`` it tests), so it bets like the
  plug-in early and like aGRAPA late (any predictable bet is valid);
* ``"grapa"`` (WSR §5.3, aGRAPA): the approximate growth-rate-optimal
  bet of each grid point, ``λ⁺_t(m) = (μ̂_{t−1} − m)₊ / (σ̂²_{t−1} + (μ̂_{t−1} − m)²)``
  and ``λ⁻_t(m) = (m − μ̂_{t−1})₊ / (σ̂²_{t−1} + (μ̂_{t−1} − m)²)``; its capital
  grows at the Kelly rate ``≈ (μ − m)²/(2σ²)``, so widths approach the
  fixed-n ``sqrt(2σ² log(1/α)/n)`` at large n;
* ``"plugin"`` (WSR eqs. (26)-(27)): one bet for every grid point,
  ``λ_t = sqrt(2 log(1/α) / (σ̂²_{t−1} t log(1 + t)))``, tuned for early n; it is
  about 1.5× wider than the fixed-n width at n = 10⁴.

**Union over arms** (``union``): ``"both"`` splits δ over both sides of all K
arms, ``α = δ/(2K)`` per side, so every interval holds at every time w.p.
≥ 1 − δ. ``"lower"`` (what the confidence target needs) keeps ``α = δ/(2K)``
for every arm's lower bound and gives the upper bound of each arm ``α = δ/2``,
with no union over arms: each arm's upper bound holds at all times w.p.
≥ 1 − δ/2, and the lower bounds of all arms and the upper bound of the best
arm ``a*`` (a fixed arm) hold together w.p. ≥ 1 − δ. That is what a certificate
``L_r ≥ U_j − ε`` (or ``(1 − ε_rel) U_j``) for all ``j ≠ r`` uses: if
``r ≠ a*``, ``μ_r ≥ L_r ≥ U_{a*} − ε ≥ μ* − ε``; eliminating arms whose upper
bound is below the best lower bound never drops ``a*`` on the same event.

The log-capital of every arm on the grid is kept, (K, G) per side, and a batch
of rewards of any arms is bet on in one vectorised pass (:meth:`BettingCS.add_many`).
"""

from __future__ import annotations

import base64
import math
import zlib
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "BETS",
    "DEFAULT_GRID",
    "TRUNCATION",
    "UNIONS",
    "BatchCS",
    "BettingCS",
    "grapa_bets",
    "log_capital",
    "plugin_bets",
    "running_estimates",
]

FloatArray = NDArray[np.float64]
DEFAULT_GRID = 1000
TRUNCATION = 0.5
BETS = ("hybrid", "grapa", "plugin")
UNIONS = ("lower", "both")
_CHUNK = 2048  # rewards per vectorised block: (_CHUNK, G) temporaries


def running_estimates(
    x: FloatArray, t0: Any = 0, sx0: Any = 0.0, sv0: Any = 0.0
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
    """Predictable estimates before each reward of ``x`` (..., k) (module docstring).

    ``t0, sx0, sv0`` (broadcast to ``x.shape[:-1]``) are the count, ``Σ x`` and
    ``Σ (x_i − μ̂_i)²`` of the rewards before ``x``. Returns ``(t, mu_prev,
    var_prev, sx, sv)``: the 1-based index of each reward, ``μ̂_{t−1}``,
    ``σ̂²_{t−1}`` (each (..., k)), and the updated sums (...).
    """
    k = x.shape[-1]
    t0 = np.asarray(t0, dtype=np.float64)[..., None]
    t = t0 + np.arange(1, k + 1, dtype=np.float64)
    sx0 = np.asarray(sx0, dtype=np.float64)[..., None]
    csum = sx0 + np.cumsum(x, axis=-1)
    mu_hat = (0.5 + csum) / (t + 1.0)  # μ̂_t includes x_t
    dev = np.cumsum((x - mu_hat) ** 2, axis=-1)
    sv0 = np.asarray(sv0, dtype=np.float64)[..., None]
    sv_prev = sv0 + np.concatenate([np.zeros_like(dev[..., :1]), dev[..., :-1]], axis=-1)
    cs_prev = csum - x
    mu_prev = (0.5 + cs_prev) / t
    var_prev = (0.25 + sv_prev) / t
    return t, mu_prev, var_prev, csum[..., -1], sv0[..., 0] + dev[..., -1]


def plugin_bets(
    x: FloatArray, log_inv_alpha: float, t0: Any = 0, sx0: Any = 0.0, sv0: Any = 0.0
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """WSR predictable plug-in bets ``λ_t`` for scaled rewards ``x`` (..., k).

    Returns ``(lam (..., k), sx (...), sv (...))``: the bets and the updated sums
    (:func:`running_estimates`).
    """
    t, _, var_prev, sx, sv = running_estimates(x, t0, sx0, sv0)
    lam = np.sqrt(2.0 * log_inv_alpha / (var_prev * t * np.log1p(t)))
    return lam, sx, sv


def grapa_bets(
    mu_prev: FloatArray, var_prev: FloatArray, m: FloatArray, c: float = TRUNCATION
) -> tuple[FloatArray, FloatArray]:
    """aGRAPA bets ``(λ⁺, λ⁻)`` of shape (k, G), truncated to ``c/m`` and ``c/(1 − m)``."""
    gap = mu_prev[:, None] - m[None, :]
    kelly = gap / (var_prev[:, None] + gap * gap)
    with np.errstate(divide="ignore"):
        cap_hi = np.where(m > 0, c / m, np.inf)
        cap_lo = np.where(m < 1, c / (1.0 - m), np.inf)
    return np.minimum(np.maximum(kelly, 0.0), cap_hi), np.minimum(np.maximum(-kelly, 0.0), cap_lo)


def log_capital(
    x: FloatArray, lam: FloatArray, m: FloatArray, c: float = TRUNCATION
) -> tuple[FloatArray, FloatArray]:
    """Increments of ``log K⁺`` and ``log K⁻`` at means ``m`` (G,), summed over ``x`` (k,).

    ``lam`` (k,) are one bet per reward (plug-in), truncated here per grid
    point. Returns two (G,) arrays.
    """
    with np.errstate(divide="ignore"):
        cap_hi = np.where(m > 0, c / m, np.inf)
        cap_lo = np.where(m < 1, c / (1.0 - m), np.inf)
    d = x[:, None] - m[None, :]  # (k, G)
    lp = np.minimum(lam[:, None], cap_hi[None, :])
    lm = np.minimum(lam[:, None], cap_lo[None, :])
    return np.log1p(lp * d).sum(axis=0), np.log1p(-lm * d).sum(axis=0)


class BatchCS:
    """What every per-arm CS of this package shares: one arm's rewards are a batch of
    one arm (:meth:`add`), and a batch's arrays are flattened once (:meth:`_batch`).
    Subclasses implement :meth:`add_many`."""

    def __init__(self, num_arms: int, reward_bound: float, delta: float) -> None:
        if not 0.0 < delta < 1.0:
            raise ValueError(f"delta must lie in (0, 1), got {delta}")
        self.num_arms = int(num_arms)
        self.reward_bound = float(reward_bound)
        self.delta = float(delta)

    def add(self, arm: int, rewards: ArrayLike) -> None:
        """The rewards (k,) of one arm, in their order (one-arm :meth:`add_many`)."""
        r = np.asarray(rewards, dtype=np.float64).ravel()
        self.add_many(np.array([arm], dtype=np.int64), np.array([r.size]), r)

    def add_many(self, arms: ArrayLike, lengths: ArrayLike, flat: ArrayLike) -> None:
        raise NotImplementedError

    @staticmethod
    def _batch(
        arms: ArrayLike, lengths: ArrayLike, flat: ArrayLike
    ) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.float64]]:
        """``(arms, lengths, flat)`` as flat int64 / int64 / float64 arrays."""
        return (
            np.asarray(arms, dtype=np.int64).ravel(),
            np.asarray(lengths, dtype=np.int64).ravel(),
            np.asarray(flat, dtype=np.float64).ravel(),
        )


class BettingCS(BatchCS):
    """Betting confidence sequences of K arms on a grid of means (module docstring).

    Parameters
    ----------
    num_arms : int
    reward_bound : float
        ``b``; rewards lie in ``[0, b]``.
    delta : float
        Total failure probability (of the certificate, or of every interval with
        ``union="both"``).
    grid : int, default=1000
        Grid points over ``[0, 1]`` (scaled means), quadratic spacing.
    bets : {"hybrid", "grapa", "plugin"}
    union : {"lower", "both"}

    Attributes
    ----------
    lower_, upper_ : ndarray of shape (K,)
        Running intersection of the intervals, in reward units.
    threshold, threshold_hi : float
        ``log(1/α)`` of the lower and of the upper bounds.
    """

    def __init__(
        self,
        num_arms: int,
        reward_bound: float,
        delta: float,
        grid: int = DEFAULT_GRID,
        bets: str = "hybrid",
        union: str = "lower",
    ) -> None:
        super().__init__(num_arms, reward_bound, delta)
        if bets not in BETS or union not in UNIONS:
            raise ValueError(f"bets must be one of {BETS} and union one of {UNIONS}")
        K = self.num_arms
        self.bets = bets
        self.union = union
        self.threshold = math.log(2.0 * K / delta)  # lower bounds: α = δ / (2K)
        self.threshold_hi = self.threshold if union == "both" else math.log(2.0 / delta)
        self.m = (np.arange(grid, dtype=np.float64) / (grid - 1)) ** 2
        self.t = np.zeros(K, dtype=np.int64)
        self.sx = np.zeros(K)
        self.sv = np.zeros(K)
        self.log_plus = np.zeros((K, grid))
        self.log_minus = np.zeros((K, grid))
        self.lower_ = np.zeros(K)
        self.upper_ = np.full(K, self.reward_bound)

    def add_many(self, arms: ArrayLike, lengths: ArrayLike, flat: ArrayLike) -> None:
        """Bet on a batch: ``flat`` holds ``lengths[i]`` rewards of ``arms[i]`` in turn.

        Arms may repeat; each arm's rewards are bet on in the order given.
        Refreshes the intervals of the arms touched.
        """
        arms, lengths, flat = self._batch(arms, lengths, flat)
        if flat.size == 0:
            return
        owner = np.repeat(arms, lengths)
        order = np.argsort(owner, kind="stable")  # each arm's rewards stay in order
        owner = owner[order]
        x = np.clip(flat[order] / self.reward_bound, 0.0, 1.0)
        uniq, starts, counts = np.unique(owner, return_index=True, return_counts=True)
        seg = np.repeat(np.arange(uniq.size), counts)
        pos = np.arange(x.size) - starts[seg]
        t = (self.t[uniq][seg] + pos + 1).astype(np.float64)
        cs = np.cumsum(x)
        cs_before = np.concatenate([[0.0], cs])[starts][seg]  # Σ x of the batch before
        csum = self.sx[uniq][seg] + cs - cs_before  # Σ x up to and including x
        mu_hat = (0.5 + csum) / (t + 1.0)
        dev = (x - mu_hat) ** 2
        cd = np.cumsum(dev)
        cd_before = np.concatenate([[0.0], cd])[starts][seg]
        sv_prev = self.sv[uniq][seg] + cd - dev - cd_before
        mu_prev = (0.5 + csum - x) / t
        var_prev = (0.25 + sv_prev) / t
        ends = starts + counts - 1
        self.sx[uniq] = csum[ends]
        self.sv[uniq] = sv_prev[ends] + dev[ends]
        self.t[uniq] += counts
        lam = np.sqrt(2.0 / (var_prev * t * np.log1p(t)))  # × sqrt(log 1/α) per side
        for a in range(0, x.size, _CHUNK):
            b = min(a + _CHUNK, x.size)
            if self.bets == "plugin":
                lp, lm = self._plugin_grid(lam[a:b])
            else:
                lp, lm = grapa_bets(mu_prev[a:b], var_prev[a:b], self.m)
                if self.bets == "hybrid":  # the larger bet: plug-in early, aGRAPA late
                    pp, pm = self._plugin_grid(lam[a:b])
                    lp = np.maximum(lp, np.where(self.m < mu_prev[a:b, None], pp, 0.0))
                    lm = np.maximum(lm, np.where(self.m > mu_prev[a:b, None], pm, 0.0))
            d = x[a:b, None] - self.m[None, :]
            gp = np.log1p(lp * d)
            gm = np.log1p(-lm * d)
            # Sum the rows of each arm within the block: groups start at the arm
            # boundaries inside it (and at the block's first row).
            cut = np.flatnonzero(np.diff(seg[a:b])) + 1
            first = np.concatenate([[0], cut])
            rows = uniq[seg[a:b][first]]
            self.log_plus[rows] += np.add.reduceat(gp, first, axis=0)
            self.log_minus[rows] += np.add.reduceat(gm, first, axis=0)
        self._intervals(uniq)

    def _plugin_grid(self, lam: FloatArray) -> tuple[FloatArray, FloatArray]:
        m, c = self.m, TRUNCATION
        with np.errstate(divide="ignore"):
            cap_hi = np.where(m > 0, c / m, np.inf)
            cap_lo = np.where(m < 1, c / (1.0 - m), np.inf)
        lp = np.minimum(lam[:, None] * math.sqrt(self.threshold), cap_hi[None, :])
        lm = np.minimum(lam[:, None] * math.sqrt(self.threshold_hi), cap_lo[None, :])
        return lp, lm

    def _intervals(self, arms: NDArray[np.int64]) -> None:
        G = self.m.size
        # A rejected cell stays rejected (its capital set to +inf): on the event that
        # every CS holds at every time, no past rejection held the mean either.
        lp, lm = self.log_plus[arms], self.log_minus[arms]
        rej_lo = lp >= self.threshold  # rejected cells below
        rej_hi = lm >= self.threshold_hi
        lp[rej_lo] = np.inf
        lm[rej_hi] = np.inf
        self.log_plus[arms] = lp
        self.log_minus[arms] = lm
        # Lower bound: the end of the run of rejected cells from 0.
        j = np.where(rej_lo.all(axis=1), G, np.argmin(rej_lo, axis=1))
        lo = np.where(j > 0, self.m[np.maximum(j - 1, 0)], 0.0)
        # Upper bound: the start of the run of rejected cells down from 1.
        jr = np.where(rej_hi.all(axis=1), 0, G - np.argmin(rej_hi[:, ::-1], axis=1))
        hi = np.where(jr < G, self.m[np.minimum(jr, G - 1)], 1.0)
        b = self.reward_bound
        self.lower_[arms] = np.maximum(self.lower_[arms], lo * b)
        self.upper_[arms] = np.minimum(self.upper_[arms], hi * b)

    def intervals(self, arms: NDArray[np.int64]) -> tuple[FloatArray, FloatArray]:
        """``(lower, upper)`` of ``arms``, copies."""
        return self.lower_[arms].copy(), self.upper_[arms].copy()

    def state(self) -> dict[str, Any]:
        """JSON-serialisable, exact: the capital grids as base64 of their zlib-compressed
        float64 bytes (rejected cells are +inf, which compresses well)."""
        return {
            "t": self.t.tolist(),
            "sx": self.sx.tolist(),
            "sv": self.sv.tolist(),
            "log_plus": _pack(self.log_plus),
            "log_minus": _pack(self.log_minus),
            "lower": self.lower_.tolist(),
            "upper": self.upper_.tolist(),
        }

    def load_state(self, st: dict[str, Any]) -> None:
        """Inverse of :meth:`state`."""
        shape = self.log_plus.shape
        self.t = np.asarray(st["t"], dtype=np.int64)
        self.sx = np.asarray(st["sx"], dtype=np.float64)
        self.sv = np.asarray(st["sv"], dtype=np.float64)
        self.log_plus = _unpack(st["log_plus"], shape)
        self.log_minus = _unpack(st["log_minus"], shape)
        self.lower_ = np.asarray(st["lower"], dtype=np.float64)
        self.upper_ = np.asarray(st["upper"], dtype=np.float64)


def _pack(a: FloatArray) -> str:
    return base64.b64encode(zlib.compress(a.tobytes(), 1)).decode()


def _unpack(s: str, shape: tuple[int, ...]) -> FloatArray:
    raw = base64.b64decode(s)
    try:
        raw = zlib.decompress(raw)
    except zlib.error:  # an uncompressed checkpoint of the first betting release
        pass
    return np.frombuffer(raw).reshape(shape).copy()
