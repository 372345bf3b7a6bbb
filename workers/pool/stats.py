"""What the pool reports: :class:`ActorStats`, :class:`PoolStats`, :class:`JobStats`.

Frozen records, built by :class:`~graspbandit.workers.pool.ledger.Ledger` from
its counters; nothing here imports Ray.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["ActorStats", "JobStats", "PoolStats"]


@dataclass(frozen=True)
class ActorStats:
    """One actor slot of the pool.

    Attributes
    ----------
    aid : int
        Slot index (stable across restarts and replacements).
    pid : int
        Process of the current incarnation.
    node_id : str
    healthy : bool
    calls, pieces, samples : int
        Completed by this slot.
    busy_s : float
        Seconds the actor spent in calls (building and sampling), as it measured.
    cpu_s : float
        CPU seconds of the actor process in those calls (less than ``busy_s``
        when other processes took its core).
    minor_faults : int
        Page faults of the actor process in those calls (near zero when its
        heap keeps freed buffers: ``PoolSettings.heap_trim_mb``).
    restarts : int
        Incarnations after the first (Ray restarts and replacements).
    max_in_flight : int
        Most calls it had out at once.
    """

    aid: int
    pid: int
    node_id: str
    healthy: bool
    calls: int
    pieces: int
    samples: int
    busy_s: float
    cpu_s: float
    restarts: int
    max_in_flight: int
    minor_faults: int = 0


@dataclass(frozen=True)
class PoolStats:
    """The pool at one moment.

    Attributes
    ----------
    actors : tuple of ActorStats
    wall_s : float
        Seconds since the pool started.
    lost_calls : int
        Calls that failed or timed out (their pieces were re-sent).
    resent_pieces : int
    discarded_pieces : int
        Results that came back for pieces already delivered or abandoned.
    """

    actors: tuple[ActorStats, ...]
    wall_s: float
    lost_calls: int
    resent_pieces: int
    discarded_pieces: int

    def utilisation(self, since: PoolStats | None = None) -> list[float]:
        """Busy share of each actor since ``since`` (default: since the pool started)."""
        wall = self.wall_s - (since.wall_s if since is not None else 0.0)
        before = {a.aid: a.busy_s for a in since.actors} if since is not None else {}
        return [
            (a.busy_s - before.get(a.aid, 0.0)) / wall if wall > 0 else 0.0 for a in self.actors
        ]


@dataclass(frozen=True)
class JobStats:
    """What the pool did for one job.

    Attributes
    ----------
    samples, batches, pieces : int
        Delivered to the coordinator (each exactly once).
    resent_pieces : int
        Pieces sent again after a lost call.
    duplicate_pieces : int
        Results discarded because the piece was already delivered.
    arms_built : int
        Distinct arms whose line distributions were built somewhere.
    builds : int
        Arm builds over all actors (a rebuild after an eviction or a restart counts).
    duplicate_build_ratio : float
        ``builds / arms_built``: 1 means every arm's set-up was paid once in the cluster.
    sample_s, build_s : float
        Actor seconds spent sampling and building for this job.
    busy_by_actor : dict of int to float
        Actor seconds per slot.
    samples_by_node : dict of str to int
    first_result_s : float or None
        From the first batch submitted to the first batch delivered.
    wall_s : float or None
        From the first batch submitted to the last delivered.
    spec_bytes : int
        Pickled size of the job spec (what each actor holds besides its cache).
    state_key : str
        The actors hold this job's evaluator and line cache under this key
        (shared with every open job with the same spec).
    """

    job_id: str
    samples: int
    batches: int
    pieces: int
    calls: int
    resent_pieces: int
    duplicate_pieces: int
    arms_built: int
    builds: int
    duplicate_build_ratio: float
    sample_s: float
    build_s: float
    busy_by_actor: dict[int, float]
    samples_by_node: dict[str, int]
    first_result_s: float | None
    wall_s: float | None
    spec_bytes: int
    state_key: str

    def utilisation(self, num_actors: int) -> float:
        """Share of ``num_actors`` actors' time this job kept busy over its wall time."""
        if not self.wall_s:
            return 0.0
        return (self.sample_s + self.build_s) / (num_actors * self.wall_s)
