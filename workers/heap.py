"""Keep a sampler process's freed memory instead of handing it back to the kernel.

A pull allocates and frees a few megabytes of temporaries per piece
(:func:`~graspbandit.workers.lines.sample_contacts`). glibc's allocator adapts
two thresholds as a process runs: blocks above ``M_MMAP_THRESHOLD`` get pages
of their own, and free memory above ``M_TRIM_THRESHOLD`` at the top of the
heap is returned to the kernel. Both start small (128 KiB and 256 KiB) and
only grow when a large mapped block is freed, so where they end depends on
the process's history. In a sampler actor that builds its arms a few at a
time they can stay low: then every piece's temporaries are handed back and
faulted in again, page by page. Measured on the pool's actors
(docs/benchmarks.md): one actor of two took 225,000 minor page faults per
3-s run, spent 37 % of its CPU time in the kernel and sampled at 55 % of the
rate of its twin, which had none of it.

:func:`keep_freed_memory` fixes both thresholds (``mallopt``), which also
turns the adaptation off: blocks below ``mmap_mb`` come from the heap, and
up to ``trim_mb`` of free heap stays in the process for the next piece. The
cost is resident memory up to the largest working set a piece had, which a
worker reuses anyway; :func:`release_freed_memory` (``malloc_trim``) hands
it back when a larger working set ends, as when an actor drops a job's line
cache. Outside glibc (musl, macOS) both do nothing.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging
from functools import cache
from typing import Any

__all__ = ["heap_thresholds", "keep_freed_memory", "minor_faults", "release_freed_memory"]

log = logging.getLogger(__name__)

MIB = 2**20
_M_TRIM_THRESHOLD = -1  # <malloc.h>
_M_MMAP_THRESHOLD = -3


@cache
def _glibc() -> Any:
    """glibc's ``CDLL``, or None (another C library, or none found)."""
    name = ctypes.util.find_library("c")
    if name is None:
        return None
    try:
        libc = ctypes.CDLL(name)
        libc.gnu_get_libc_version  # noqa: B018 - present in glibc only
        libc.mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
        libc.mallopt.restype = ctypes.c_int
        libc.malloc_trim.argtypes = [ctypes.c_size_t]
        libc.malloc_trim.restype = ctypes.c_int
    except (OSError, AttributeError):
        return None
    return libc


def heap_thresholds(trim_mb: float, mmap_mb: float) -> tuple[float, float] | None:
    """``(trim_mb, mmap_mb)`` for :func:`keep_freed_memory`, or None where a setting is 0.

    The settings' convention: 0 for either keeps glibc's adaptive thresholds.
    """
    return (trim_mb, mmap_mb) if trim_mb > 0 and mmap_mb > 0 else None


def keep_freed_memory(trim_mb: float, mmap_mb: float) -> bool:
    """Fix glibc's trim and mmap thresholds for this process (module docstring).

    Parameters
    ----------
    trim_mb : float
        Free heap kept before any is returned to the kernel, MiB (> 0).
    mmap_mb : float
        Blocks at least this large get pages of their own, MiB (> 0). A
        piece's temporaries stay well below the default 32 MiB.

    Returns
    -------
    bool
        Whether both thresholds were set (False outside glibc or when glibc
        refused a value; the process then keeps glibc's own behaviour).
    """
    if trim_mb <= 0 or mmap_mb <= 0:
        raise ValueError("trim_mb and mmap_mb must be positive")
    libc = _glibc()
    if libc is None:
        log.debug("not glibc: heap thresholds left as they are")
        return False
    ok = bool(libc.mallopt(_M_TRIM_THRESHOLD, int(trim_mb * MIB)))
    ok = bool(libc.mallopt(_M_MMAP_THRESHOLD, int(mmap_mb * MIB))) and ok
    if not ok:
        log.warning("glibc refused heap thresholds trim=%s MiB mmap=%s MiB", trim_mb, mmap_mb)
    return ok


def release_freed_memory() -> bool:
    """Return the free heap of every arena to the kernel now (glibc's ``malloc_trim``).

    For when a large working set ends (a job's line cache is dropped): with the
    thresholds fixed, glibc would otherwise keep up to ``trim_mb`` of it.
    Returns whether any memory was released (False outside glibc).
    """
    libc = _glibc()
    return bool(libc.malloc_trim(0)) if libc is not None else False


def minor_faults() -> int:
    """Minor page faults of this process so far (all threads; 0 where not counted)."""
    try:
        import resource
    except ImportError:  # pragma: no cover - not a POSIX system
        return 0
    return int(resource.getrusage(resource.RUSAGE_SELF).ru_minflt)
