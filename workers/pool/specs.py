"""Which job specs the pool keeps in the object store, and for how long.

A job's :class:`~graspbandit.workers.pool.pieces.JobSpec` is put once per
*distinct* spec (its ``state_key``): jobs with the same spec share the stored
copy, and the actors' evaluators and line caches with it. When the last job
using a spec ends, the spec becomes *idle*; it *expires* once it has been idle
for its ``retain_s``, the longest any job that used it asked for (a robot that
re-plans the same grasps a few seconds later finds everything built). The pool
then drops the expired specs' state from its actors.

:class:`SpecRetention` is the bookkeeping alone: the store (``put``) and the
clock are handed in, so it is tested without Ray.
"""

from __future__ import annotations

import pickle
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from graspbandit.workers.pool.pieces import JobSpec

__all__ = ["RetainedSpec", "SpecRetention"]


@dataclass
class RetainedSpec:
    """One distinct spec in the store and the open jobs that use it.

    Attributes
    ----------
    key : str
        The spec's ``state_key`` (the actors hold its state under it).
    ref : Any
        What ``put`` returned (a Ray ``ObjectRef`` in the pool).
    spec_bytes : int
        Pickled size of the spec.
    jobs : set of str
        Ids of the open jobs using it.
    idle_since : float or None
        When its last job ended (None while a job uses it).
    retain_s : float
        Seconds it is kept once idle: the most any job that used it asked for.
    """

    key: str
    ref: Any
    spec_bytes: int
    jobs: set[str] = field(default_factory=set)
    idle_since: float | None = None
    retain_s: float = 0.0


class SpecRetention:
    """The specs in the store: acquired by opening jobs, released by ending ones.

    Parameters
    ----------
    put : callable
        Stores a spec and returns its reference (``ray.put`` in the pool);
        called once per distinct spec while it is retained.
    clock : callable, default=time.monotonic
        Seconds, for the idle times.
    """

    def __init__(
        self, put: Callable[[JobSpec], Any], *, clock: Callable[[], float] = time.monotonic
    ) -> None:
        self._put = put
        self._clock = clock
        self._key_to_spec: dict[str, RetainedSpec] = {}  # get a retained spec from its state key
        self._job_to_spec: dict[str, RetainedSpec] = {}  # get the retained spec an open job uses

    def __len__(self) -> int:
        return len(self._key_to_spec)

    def __contains__(self, key: object) -> bool:
        return key in self._key_to_spec

    def acquire(self, job_id: str, spec: JobSpec, retain_s: float) -> RetainedSpec:
        """Job ``job_id`` uses ``spec``: put it unless an equal spec is retained.

        ``retain_s`` is how long the job asks the spec be kept once idle; the
        longest asked by any job that used it applies.
        """
        if job_id in self._job_to_spec:
            raise ValueError(f"job {job_id} already holds a spec")
        key = spec.state_key
        kept = self._key_to_spec.get(key)
        if kept is None:
            kept = RetainedSpec(key, self._put(spec), len(pickle.dumps(spec, protocol=5)))
            self._key_to_spec[key] = kept
        kept.jobs.add(job_id)
        kept.idle_since = None
        kept.retain_s = max(kept.retain_s, float(retain_s))
        self._job_to_spec[job_id] = kept
        return kept

    def of_job(self, job_id: str) -> RetainedSpec:
        """The retained spec open job ``job_id`` uses (``KeyError`` if none)."""
        return self._job_to_spec[job_id]

    def release(self, job_id: str) -> RetainedSpec | None:
        """Job ``job_id`` ended: its spec is idle from now if no other job uses it.

        Returns the spec it used (None if it held none).
        """
        kept = self._job_to_spec.pop(job_id, None)
        if kept is None:
            return None
        kept.jobs.discard(job_id)
        if not kept.jobs:
            kept.idle_since = self._clock()
        return kept

    def expired(self, older_than_s: float | None = None) -> list[str]:
        """Forget the specs idle for their ``retain_s``; returns their keys.

        Parameters
        ----------
        older_than_s : float or None
            Those idle for at least this long instead (0: every idle spec).
        """
        now = self._clock()
        gone = []
        for key, kept in list(self._key_to_spec.items()):
            if kept.jobs or kept.idle_since is None:
                continue
            limit = kept.retain_s if older_than_s is None else older_than_s
            if now - kept.idle_since < limit:
                continue
            del self._key_to_spec[key]
            gone.append(key)
        return gone
