"""The one exception hierarchy of graspbandit's core.

Every error the core raises on bad input is a :class:`ValidationError` that
names the offending field, so the API can map it to a 4xx body
``{"field": ..., "reason": ...}`` without parsing messages.
"""

from __future__ import annotations


class GraspBanditError(Exception):
    """Base class of every error raised by graspbandit."""


class ValidationError(GraspBanditError, ValueError):
    """Input that violates the contract (SPEC §1): names the field and the reason.

    Parameters
    ----------
    field : str
        Dotted path of the offending input, e.g. ``"observations.noise"``.
    reason : str
        What is wrong with it, in plain words.
    """

    def __init__(self, field: str, reason: str) -> None:
        self.field = field
        self.reason = reason
        super().__init__(f"{field}: {reason}")

    def to_dict(self) -> dict[str, str]:
        return {"field": self.field, "reason": self.reason}


class NumericalError(GraspBanditError, ArithmeticError):
    """A computation that cannot be completed even after the documented fallbacks."""


class LimitExceeded(ValidationError):
    """A request whose computation would exceed a resource bound (memory), refused up front.

    A :class:`ValidationError`, so the API answers it with a 4xx naming the field;
    the reason names the limit and what to change.
    """
