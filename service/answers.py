"""What a job answers: why it stopped, each arm's summary, the anytime answer (SPEC §6).

:class:`~graspbandit.service.coordinator.Coordinator` makes these; the job store and
the API views read them.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from enum import StrEnum
from typing import Any

__all__ = ["Answer", "ArmSummary", "StopReason"]


class StopReason(StrEnum):
    """Why a job stopped (API values)."""

    CANCELLED = "cancelled"
    CONFIDENCE = "confidence"
    SINGLE_ARM = "single_arm"
    BUDGET = "budget"
    DEADLINE = "deadline"
    EXHAUSTED = "exhausted"
    FAILED = "failed"


@dataclass(frozen=True)
class ArmSummary:
    """One arm in an answer: its mean reward, interval, completed pulls, whether it is
    still in the active set, and its force-closure count: ``positives`` of ``fc_pulls``
    counted pulls had Q > 0 (``fc_pulls`` < ``pulls`` only after restoring a checkpoint
    from before the count existed)."""

    arm: int
    mean: float
    lower: float
    upper: float
    pulls: int
    active: bool = True
    positives: int = 0
    fc_pulls: int = 0

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class Answer:
    """The anytime answer of a job (SPEC §6).

    Attributes
    ----------
    seq : int
        Increases by one per answer made.
    recommendation : ArmSummary
        The arm the policy names now.
    samples : int
        Rewards received by this job so far.
    in_flight : int
        Pulls out (at the end: pulls abandoned by the stop).
    active : int
        Size of the active set.
    top_k : tuple of ArmSummary
        Best arms under the policy's recommendation rule, best first.
    elapsed_s : float
        Wall-clock seconds the job has run (over all resumes).
    batches : int
        Batches completed.
    retries : int
        Batches re-sent after a failure.
    stop_reason : StopReason or None
        None while the job runs.
    error : str or None
        Why the job failed (``stop_reason == "failed"``).
    """

    seq: int
    recommendation: ArmSummary
    samples: int
    in_flight: int
    active: int
    top_k: tuple[ArmSummary, ...]
    elapsed_s: float
    batches: int
    retries: int
    stop_reason: StopReason | None = None
    error: str | None = None

    @property
    def done(self) -> bool:
        return self.stop_reason is not None

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["stop_reason"] = None if self.stop_reason is None else self.stop_reason.value
        d["done"] = self.done
        return d
