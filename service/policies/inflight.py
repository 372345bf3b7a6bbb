"""The in-flight cap (issue #15, SPEC §6 "Batching"): a batch may not pile onto one arm.

Every pull of a batch is chosen from the same frozen statistics, so an adaptive rule asked
for B pulls at once can give most of them to its current leader before any of their
results could correct it. :func:`cap_in_flight` bounds each arm's pulls in flight (the
request included) by ``max(1, share · completed pulls)``, so a batch at most doubles an
arm's pulls (``share`` = 1); what the caps cut off goes to the rule's next choices among
the arms with room, and only then is water-filled over the pullable arms, lowest virtual
count first, so a batch larger than the information behind it explores instead of betting
on one arm. One pull at a time the cap never binds (an arm with no
pull in flight may always take one), so the sequential rule is unchanged.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["cap_in_flight"]

IntArray = NDArray[np.int64]
ROUNDS = 8
"""Rounds of asking the rule again for what the caps cut off."""


def cap_in_flight(policy: Any, arms: IntArray, counts: IntArray) -> tuple[IntArray, IntArray]:
    """Cap a request ``(arms, counts)`` (distinct arms) of ``policy``'s rule.

    An arm's pulls in flight, the request included, stay ≤ ``max(1, share · completed
    pulls)`` (``share`` = ``policy.in_flight_share``). What the caps cut off is asked of the
    rule again (``policy._select``) with the full arms withheld and the pulls granted so far
    counted in flight, so the rule's own next choices (its next challengers) take it, for up
    to :data:`ROUNDS` rounds; what is left then is water-filled over the pullable arms,
    lowest virtual count first. Returns ``(arms, counts)``, distinct arms, the same total.
    """
    share = float(policy.in_flight_share)
    pulls, flying = policy.pulls_, policy.in_flight_
    cap = np.maximum(1, np.floor(share * pulls).astype(np.int64))
    got = np.zeros(pulls.size, dtype=np.int64)
    total = int(counts.sum())
    available = policy.available_.copy()
    try:
        for _ in range(ROUNDS):
            room = np.maximum(cap[arms] - flying[arms] - got[arms], 0)
            take = np.minimum(counts, room)
            got[arms] += take
            excess = total - int(got.sum())
            if excess == 0:
                break
            policy.available_ &= cap - flying - got > 0  # full arms: not pullable this round
            if not (policy.available_ & policy.active_).any():
                break
            policy.in_flight_ = flying + got  # the rule counts what it was granted
            arms, counts = policy._select(excess)
            if arms.size == 0:
                break
    finally:
        policy.in_flight_ = flying
        policy.available_ = available
    excess = total - int(got.sum())
    if excess > 0:
        act = policy._pullable()
        more, give = policy._spread(act, excess, pulls[act] + flying[act] + got[act])
        np.add.at(got, more, give)
    nz = np.flatnonzero(got)
    return nz.astype(np.int64), got[nz]
