"""How one batch of pulls is cut into pieces, and what a piece's rewards are.

The pool never samples a batch as a whole: it cuts it into *pieces* that any
actor may run, and the rewards of a batch are defined piece by piece, so they
are a pure function of ``(job, arms, counts, seed)`` — not of how many actors
there are, which one ran what, or how often a piece was retried:

1. arm ``a`` belongs to *block* ``a // block_arms`` (``block_arms`` is fixed per
   job, :class:`JobSpec`); the batch's entries are grouped by block;
2. a block whose entries ask for ``S`` samples is split into
   ``n = ceil(S / piece_samples)`` *parts*; each entry's count is spread over
   the parts as evenly as possible (remainders rotate, so parts differ by at
   most one sample per entry);
3. part ``j`` of block ``b`` is one vectorised
   :meth:`~graspbandit.workers.evaluator.GraspEvaluator.pull` with the
   ``Generator`` of ``SeedSequence(seed.entropy, spawn_key=(*seed.spawn_key, b, j))``;
4. an entry's rewards are its parts' rewards concatenated in part order.

Blocks are the unit of affinity (an actor that built a block's arms keeps
getting them) and parts the unit of load balancing. :class:`PieceSampler` runs
the same plan in-process: the pool's rewards equal its rewards exactly.
"""

from __future__ import annotations

import asyncio
import hashlib
import json
import math
import threading
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from graspbandit.workers.errors import ValidationError
from graspbandit.workers.evaluator import GraspEvaluator
from graspbandit.workers.gpis import GPIS
from graspbandit.workers.quality import quality_upper_bound
from graspbandit.workers.uncertainty import FrictionDist, Perturbation

__all__ = [
    "DEFAULT_ARM_BLOCKS",
    "DEFAULT_PIECE_SAMPLES",
    "JobSpec",
    "Piece",
    "PieceSampler",
    "SeedKey",
    "assemble",
    "piece_seed",
    "piece_seed_key",
    "plan_pieces",
    "pull_piece",
    "sample_batch",
    "seed_from_key",
    "seed_key",
]

DEFAULT_ARM_BLOCKS = 16
"""Blocks a job's arms are cut into when the job does not fix ``block_arms``."""

DEFAULT_PIECE_SAMPLES = 8192
"""Most samples of one piece (about 10 ms of sampling for two-line grasps)."""


@dataclass(frozen=True)
class JobSpec:
    """Everything an actor needs to rebuild a job's evaluator: put once per job.

    Attributes
    ----------
    gpis : GPIS
        The fitted GPIS (its posterior is shipped as is; nothing is refitted).
    plans : tuple of ndarray of shape (m_i, 2, 2)
        Grasp plans, validated.
    friction : float or FrictionDist
    line_points : int
    center_of_mass : ndarray of shape (2,)
    torque_scale : float
    rank_rtol : float
    setup : {"lowrank", "exact"}
        Line set-up route (SPEC §3); part of the job's reward definition.
    block_arms : int
        Arms per block (affinity unit); part of the job's reward definition.
    piece_samples : int
        Most samples per piece; part of the job's reward definition.
    perturbation : Perturbation or None
        Pose and finger noise (its seeded copies are rebuilt identically).
    """

    gpis: GPIS
    plans: tuple[np.ndarray, ...]
    friction: float | FrictionDist
    line_points: int
    center_of_mass: np.ndarray
    torque_scale: float
    rank_rtol: float
    block_arms: int
    piece_samples: int
    perturbation: Perturbation | None = None
    setup: str = "lowrank"

    def __post_init__(self) -> None:
        if self.block_arms < 1:
            raise ValidationError("pool.block_arms", f"must be >= 1, got {self.block_arms}")
        if self.piece_samples < 1:
            raise ValidationError("pool.piece_samples", f"must be >= 1, got {self.piece_samples}")

    @classmethod
    def from_evaluator(
        cls,
        evaluator: GraspEvaluator,
        *,
        block_arms: int | None = None,
        piece_samples: int = DEFAULT_PIECE_SAMPLES,
    ) -> JobSpec:
        """The spec of ``evaluator``'s job (its cache is not shipped)."""
        n = evaluator.num_arms
        if block_arms is None:
            block_arms = max(1, math.ceil(n / DEFAULT_ARM_BLOCKS))
        return cls(
            gpis=evaluator.gpis,
            plans=tuple(evaluator.plans),
            friction=evaluator.friction,
            line_points=evaluator.line_points,
            center_of_mass=np.asarray(evaluator.center_of_mass, dtype=float),
            torque_scale=evaluator.torque_scale,
            rank_rtol=evaluator.rank_rtol,
            setup=evaluator.setup,
            block_arms=int(block_arms),
            piece_samples=int(piece_samples),
            perturbation=evaluator.perturbation,
        )

    @property
    def num_arms(self) -> int:
        return len(self.plans)

    @property
    def num_blocks(self) -> int:
        return math.ceil(self.num_arms / self.block_arms)

    @property
    def reward_bound(self) -> float:
        return quality_upper_bound(FrictionDist.of(self.friction).upper)

    @cached_property
    def state_key(self) -> str:
        """Content key of everything the actors build from this spec.

        Jobs whose specs have the same key (the same fitted GPIS — parameters
        and training set, which determine the posterior exactly — the same
        plans and quality parameters) share one evaluator and line cache in
        each actor. ``block_arms`` and ``piece_samples`` only cut batches, so
        they are not part of it.
        """
        g = self.gpis
        h = hashlib.blake2b(digest_size=16)
        h.update(
            json.dumps(
                {
                    "gp": g.params_.to_dict(),
                    "friction": FrictionDist.of(self.friction).to_dict(),
                    "perturbation": None
                    if self.perturbation is None
                    else self.perturbation.to_dict(),
                    "line_points": self.line_points,
                    "rank_rtol": self.rank_rtol,
                    "setup": self.setup,
                    "torque_scale": self.torque_scale,
                },
                sort_keys=True,
                default=float,
            ).encode()
        )
        for arr in (g.X_train_, g.y_train_, g.noise_, self.center_of_mass, *self.plans):
            a = np.ascontiguousarray(arr, dtype=np.float64)
            h.update(str(a.shape).encode())
            h.update(a.tobytes())
        return h.hexdigest()

    def evaluator(self) -> GraspEvaluator:
        """A fresh evaluator of this job, with an empty line cache."""
        return GraspEvaluator(
            self.gpis,
            list(self.plans),
            friction=self.friction,
            line_points=self.line_points,
            center_of_mass=self.center_of_mass,
            torque_scale=self.torque_scale,
            rank_rtol=self.rank_rtol,
            perturbation=self.perturbation,
            setup=self.setup,
        )


@dataclass(frozen=True)
class Piece:
    """One part of one block of a batch.

    Attributes
    ----------
    block, part : int
    entries : ndarray of int, shape (A_p,)
        Positions in the batch of the entries this piece samples.
    counts : ndarray of int, shape (A_p,)
        Samples of each, all ≥ 1.
    """

    block: int
    part: int
    entries: NDArray[np.intp]
    counts: NDArray[np.int64]

    @property
    def samples(self) -> int:
        return int(self.counts.sum())


def _check_batch(arms: ArrayLike, counts: ArrayLike) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    a = np.asarray(arms, dtype=np.int64).ravel()
    c = np.asarray(counts, dtype=np.int64).ravel()
    if a.shape != c.shape:
        raise ValidationError("counts", "must have one count per arm")
    if c.size and c.min() < 0:
        raise ValidationError("counts", "must be non-negative")
    if a.size and a.min() < 0:
        raise ValidationError("arms", "arm indices must be non-negative")
    return a, c


def plan_pieces(
    arms: ArrayLike, counts: ArrayLike, block_arms: int, piece_samples: int
) -> list[Piece]:
    """Cut a batch into pieces (module docstring, steps 1–2), ordered by (block, part).

    Parameters
    ----------
    arms, counts : array_like of int, shape (A,)
    block_arms, piece_samples : int
        Of the job (:class:`JobSpec`).
    """
    a, c = _check_batch(arms, counts)
    block = a // int(block_arms)
    order = np.argsort(block, kind="stable")
    pieces: list[Piece] = []
    bounds = np.flatnonzero(np.diff(block[order])) + 1
    for idx in np.split(order, bounds) if order.size else []:
        cb = c[idx]
        total = int(cb.sum())
        if total == 0:
            continue
        b = int(block[idx[0]])
        if total <= piece_samples:  # one part (what the general case gives for n = 1)
            keep = cb > 0
            pieces.append(Piece(b, 0, idx[keep].astype(np.intp), cb[keep].astype(np.int64)))
            continue
        n = math.ceil(total / int(piece_samples))
        base, rem = np.divmod(cb, n)
        # Entry e's `rem[e]` extra samples go to parts off[e], off[e]+1, ... (mod n):
        # the offsets rotate so every part gets about the same total.
        off = np.concatenate([[0], np.cumsum(rem)[:-1]]) % n
        j = np.arange(n)[:, None]
        extra = ((j - off[None, :]) % n) < rem[None, :]
        split = base[None, :] + extra  # (n, A_b)
        for part in range(n):
            keep = split[part] > 0
            if keep.any():
                pieces.append(
                    Piece(b, part, idx[keep].astype(np.intp), split[part][keep].astype(np.int64))
                )
    return pieces


SeedKey = tuple[Any, tuple[int, ...], int]
"""``(entropy, spawn_key, pool_size)``: what a ``SeedSequence`` is made from, as plain data."""


def seed_key(seed: np.random.SeedSequence) -> SeedKey:
    """The :data:`SeedKey` of ``seed`` (plain ints and tuples)."""
    entropy = seed.entropy
    if not isinstance(entropy, int):
        entropy = tuple(int(e) for e in entropy)
    return (entropy, tuple(int(k) for k in seed.spawn_key), int(seed.pool_size))


def piece_seed_key(seed: np.random.SeedSequence, block: int, part: int) -> SeedKey:
    """:func:`piece_seed` as a :data:`SeedKey`, without building the ``SeedSequence``.

    The driver only ships piece seeds; building each one (about 10 µs, it
    hashes the entropy pool) is left to the actor that draws with it.
    """
    entropy, spawn_key, pool_size = seed_key(seed)
    return (entropy, (*spawn_key, int(block), int(part)), pool_size)


def seed_from_key(key: SeedKey) -> np.random.SeedSequence:
    """The ``SeedSequence`` a :data:`SeedKey` describes."""
    entropy, spawn_key, pool_size = key
    return np.random.SeedSequence(entropy, spawn_key=spawn_key, pool_size=pool_size)


def piece_seed(seed: np.random.SeedSequence, block: int, part: int) -> np.random.SeedSequence:
    """Seed of part ``part`` of block ``block`` of the batch seeded by ``seed``."""
    return seed_from_key(piece_seed_key(seed, block, part))


def pull_piece(
    evaluator: GraspEvaluator, arms: ArrayLike, counts: ArrayLike, seed: np.random.SeedSequence
) -> list[NDArray[np.float64]]:
    """Rewards of one piece: ``evaluator.pull`` with the piece's own ``Generator``."""
    rewards = evaluator.pull(arms, counts, np.random.default_rng(seed))
    return [np.asarray(r, dtype=np.float64) for r in rewards]


def assemble(
    num_entries: int, pieces: list[Piece], rewards: list[list[NDArray[np.float64]]]
) -> list[NDArray[np.float64]]:
    """Each entry's rewards: its pieces' rewards concatenated in (block, part) order.

    Parameters
    ----------
    num_entries : int
        ``A``, entries of the batch.
    pieces : list of Piece
        As :func:`plan_pieces` returned them.
    rewards : list of lists of ndarray
        ``rewards[p][i]``: rewards of entry ``pieces[p].entries[i]`` from piece ``p``.
    """
    parts: list[list[NDArray[np.float64]]] = [[] for _ in range(num_entries)]
    for piece, got in zip(pieces, rewards, strict=True):
        for e, r in zip(piece.entries.tolist(), got, strict=True):
            parts[e].append(r)
    return [np.concatenate(p) if p else np.empty(0) for p in parts]


def sample_batch(
    evaluator: GraspEvaluator,
    arms: ArrayLike,
    counts: ArrayLike,
    seed: np.random.SeedSequence,
    *,
    block_arms: int,
    piece_samples: int,
) -> list[NDArray[np.float64]]:
    """The rewards the pool returns for this batch, computed in-process.

    Returns
    -------
    list of A ndarrays, the i-th of shape (counts[i],)
    """
    a, c = _check_batch(arms, counts)
    pieces = plan_pieces(a, c, block_arms, piece_samples)
    got = [
        pull_piece(evaluator, a[p.entries], p.counts, piece_seed(seed, p.block, p.part))
        for p in pieces
    ]
    return assemble(a.size, pieces, got)


class PieceSampler:
    """In-process :class:`~graspbandit.service.sampling.Sampler` with the pool's rewards.

    The reference the pool is tested against, and the baseline of its
    benchmark: same pieces, same seeds, one batch at a time in a worker
    thread (the evaluator's cache is not thread-safe), no Ray.

    Parameters
    ----------
    spec : JobSpec
    """

    def __init__(self, spec: JobSpec) -> None:
        self.spec = spec
        self.evaluator = spec.evaluator()
        self._lock = threading.Lock()

    @property
    def num_arms(self) -> int:
        return self.spec.num_arms

    @property
    def reward_bound(self) -> float:
        return self.spec.reward_bound

    async def sample(
        self, arms: NDArray[np.int64], counts: NDArray[np.int64], seed: np.random.SeedSequence
    ) -> list[NDArray[np.float64]]:
        return await asyncio.to_thread(self.pull_now, arms, counts, seed)

    def pull_now(
        self, arms: ArrayLike, counts: ArrayLike, seed: np.random.SeedSequence
    ) -> list[NDArray[np.float64]]:
        """The synchronous work of :meth:`sample` (one caller at a time)."""
        with self._lock:
            return sample_batch(
                self.evaluator,
                arms,
                counts,
                seed,
                block_arms=self.spec.block_arms,
                piece_samples=self.spec.piece_samples,
            )
