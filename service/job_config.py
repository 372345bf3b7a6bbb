"""How one job runs: :class:`JobConfig`, checked when it is made."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

from graspbandit.workers.errors import ValidationError

__all__ = ["JobConfig"]


@dataclass(frozen=True)
class JobConfig:
    """How one job runs (all but ``seed`` may change on resume).

    Attributes
    ----------
    seed : int
        Job seed: batch ``i`` uses ``batch_seed(seed, i)``.
    budget : int or None
        Sample budget (pulls), or None.
    deadline_s : float or None
        Wall-clock limit in seconds from the start (a resumed job counts the
        time it already ran), or None.
    stop_on_confidence : bool
        Stop when the policy certifies its confidence target (default True).
    stop_on_single_arm : bool
        Stop when one arm is left in the active set (default True).
    batch_size : int
        Most pulls per batch (default 16); with ``max_batch_size`` set, the least.
    max_batch_size : int or None
        None (the default): every batch has at most ``batch_size`` pulls. Set,
        each new batch is sized to the sampler's ``preferred_batch_size`` (read
        when the batch is made; a sampler without one keeps ``batch_size``),
        clamped to ``[batch_size, max_batch_size]``. The Ray pool's preferred
        size follows its measured sample cost, so batch sizes — and with them
        the policy's later choices — then depend on timing as well as the seed.
    batch_growth : float or None
        With ``max_batch_size`` set: a new batch holds at most
        ``max(batch_size, ceil(batch_growth · samples completed))`` pulls, so the
        batches grow geometrically with what the policy has seen instead of jumping
        to the largest size on the job's first call (None, the default: no such
        limit). A batch larger than the information it is chosen from is spent
        half-blind; with two batches in flight and a growth of 0.25 the default
        policy's samples to an ε-good answer stay within 1.5× of one pull at a time
        at every batch size in the benchmark (docs/policies.md "Batching", #15).
    max_in_flight : int
        Most batches out at once (default 4).
    max_retries : int
        Retries of a failed batch, each with the same seed (default 2).
    snapshot_interval_s : float
        Least time between published answers (default 0.1 s).
    top_k : int
        Arms listed in each answer (default 5).
    overlap_setup : bool
        Build the arms while sampling (default False): with a sampler that has
        ``prepare``, pulls go only to arms already built. The service sets it for
        jobs with a deadline; without it a seeded job repeats exactly on any
        sampler.
    setup_order : tuple of int or None
        With ``overlap_setup``, the arms in the order they are built (the service's
        nominal-quality order, best first, :mod:`graspbandit.workers.nominal`; a
        policy's own ``setup_order()`` wins); also the answer while no arm has a pull.
    """

    seed: int = 0
    budget: int | None = None
    deadline_s: float | None = None
    stop_on_confidence: bool = True
    stop_on_single_arm: bool = True
    batch_size: int = 16
    max_batch_size: int | None = None
    batch_growth: float | None = None
    max_in_flight: int = 4
    max_retries: int = 2
    snapshot_interval_s: float = 0.1
    top_k: int = 5
    overlap_setup: bool = False
    setup_order: tuple[int, ...] | None = None

    def __post_init__(self) -> None:
        def positive_int(name: str, minimum: int) -> None:
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < minimum:
                raise ValidationError(f"job.{name}", f"must be an integer >= {minimum}, got {v!r}")

        positive_int("seed", 0)
        positive_int("batch_size", 1)
        positive_int("max_in_flight", 1)
        positive_int("max_retries", 0)
        positive_int("top_k", 1)
        if self.budget is not None:
            positive_int("budget", 1)
        if self.max_batch_size is not None:
            positive_int("max_batch_size", self.batch_size)
        if self.batch_growth is not None and not (
            isinstance(self.batch_growth, int | float)
            and not isinstance(self.batch_growth, bool)
            and math.isfinite(self.batch_growth)
            and self.batch_growth > 0
        ):
            raise ValidationError(
                "job.batch_growth", f"must be a positive number or None, got {self.batch_growth!r}"
            )
        if self.deadline_s is not None and not (
            math.isfinite(self.deadline_s) and self.deadline_s > 0
        ):
            raise ValidationError(
                "job.deadline_s", f"must be a positive number of seconds, got {self.deadline_s!r}"
            )
        if not (math.isfinite(self.snapshot_interval_s) and self.snapshot_interval_s >= 0):
            raise ValidationError("job.snapshot_interval_s", "must be >= 0")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)
