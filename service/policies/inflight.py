"""The in-flight cap (issue #15, SPEC §6 "Batching"): a batch may not pile onto one arm.

Every pull of a batch is chosen from the same frozen statistics, so an adaptive rule asked
for B pulls at once can give most of them to its current leader before any of their
results could correct it. :func:`cap_in_flight` bounds each arm's pulls in flight (the
request included) by ``max(1, share · completed pulls)``, so a batch at most doubles an
arm's pulls (``share`` = 1); what the caps cut off is water-filled over the pullable arms,
lowest virtual count first, so a batch larger than the information behind it explores
evenly instead of betting on one arm. One pull at a time the cap never binds (an arm with no
pull in flight may always take one), so the sequential rule is unchanged.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

__all__ = ["cap_in_flight"]

IntArray = NDArray[np.int64]
Spread = Callable[[IntArray, int, IntArray], tuple[IntArray, IntArray]]


def cap_in_flight(
    arms: IntArray,
    counts: IntArray,
    pulls: IntArray,
    in_flight: IntArray,
    pullable: IntArray,
    share: float,
    spread: Spread,
) -> tuple[IntArray, IntArray]:
    """Cap a request ``(arms, counts)`` (distinct arms) and water-fill the excess.

    Parameters
    ----------
    arms, counts : shape (A,)
        The rule's request.
    pulls, in_flight : shape (K,)
        Completed pulls and pulls in flight before the request.
    pullable : shape (P,)
        Arms that may take the excess (active and available), ascending.
    share : float
        The cap's share of completed pulls.
    spread : callable
        ``spread(arms, total, virtual)``: :meth:`Policy._spread`.

    Returns
    -------
    (arms, counts), distinct arms, the same total as the request.
    """
    cap = np.maximum(1, np.floor(share * pulls[arms]).astype(np.int64))
    room = np.maximum(cap - in_flight[arms], 0)
    keep = np.minimum(counts, room)
    excess = int((counts - keep).sum())
    if excess == 0:
        return arms, counts
    K = pulls.size
    got = np.zeros(K, dtype=np.int64)
    got[arms] = keep
    virtual = pulls[pullable] + in_flight[pullable] + got[pullable]
    more, give = spread(pullable, excess, virtual)
    np.add.at(got, more, give)
    nz = np.flatnonzero(got)
    return nz.astype(np.int64), got[nz]
