"""Validation of constructor parameters and checkpoint arrays, each error naming its field."""

from __future__ import annotations

import math
import numbers
from typing import Any

import numpy as np

from graspbandit.workers.errors import ValidationError

__all__ = ["REWARD_SLACK", "array_field", "check_float", "check_int", "in_reward_range"]

REWARD_SLACK = 1e-6
"""Rewards may exceed the bound by this fraction of it (float32 rounding of stored tables)."""


def check_int(value: Any, field: str, minimum: int) -> int:
    """``value`` as an int ≥ ``minimum``, or :class:`ValidationError` naming ``field``."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < minimum:
        raise ValidationError(field, f"must be an integer >= {minimum}, got {value!r}")
    return int(value)


def check_float(
    value: Any,
    field: str,
    low: float,
    high: float,
    *,
    low_open: bool = False,
    high_open: bool = False,
) -> float:
    """``value`` as a finite float in the given interval, or :class:`ValidationError`."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(value):
        raise ValidationError(field, f"must be a finite number, got {value!r}")
    v = float(value)
    if v < low or v > high or (low_open and v == low) or (high_open and v == high):
        lb, hb = "(" if low_open else "[", ")" if high_open else "]"
        raise ValidationError(field, f"must lie in {lb}{low}, {high}{hb}, got {v}")
    return v


def array_field(values: Any, dtype: Any, size: int, field: str) -> np.ndarray:
    """``values`` as a (size,) array of ``dtype``, or :class:`ValidationError` naming
    ``checkpoint.state.<field>``."""
    arr = np.asarray(values, dtype=dtype)
    if arr.shape != (size,):
        raise ValidationError(f"checkpoint.state.{field}", f"must have {size} entries")
    return arr


def in_reward_range(rewards: np.ndarray, reward_bound: float) -> bool:
    """Whether all ``rewards`` (any shape) are finite and in ``[0, b]``, up to :data:`REWARD_SLACK`.

    The one reward-range check of the service (the policy's and the coordinator's).
    """
    if rewards.size == 0:
        return True
    lo, hi = float(rewards.min()), float(rewards.max())
    slack = REWARD_SLACK * reward_bound
    return math.isfinite(lo) and math.isfinite(hi) and lo >= -slack and hi <= reward_bound + slack
