"""Fixed glibc heap thresholds: freed buffers are reused, not faulted in again."""

from __future__ import annotations

import ctypes.util
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from graspbandit.workers.heap import keep_freed_memory, minor_faults


def _glibc() -> bool:
    name = ctypes.util.find_library("c")
    return name is not None and hasattr(ctypes.CDLL(name), "gnu_get_libc_version")


needs_glibc = pytest.mark.skipif(not _glibc(), reason="glibc's allocator only")

# A sampler piece in miniature: a few megabytes of temporaries, touched, then freed.
# A 4-MiB block freed first lifts glibc's adaptive thresholds to about 4 MiB (mmap)
# and 8 MiB (trim), as a pull does in a fresh process; the 12 MiB a piece frees
# then exceeds the trim threshold and goes back to the kernel every time.
_PIECES = textwrap.dedent("""
    import sys
    import numpy as np
    from graspbandit.workers.heap import keep_freed_memory, minor_faults
    if sys.argv[1] == "kept":
        assert keep_freed_memory(64, 32)
    MB = 2**20
    big = np.ones(4 * MB // 8)
    del big
    def piece():
        parts = [np.ones(3 * MB // 8) for _ in range(4)]
        return sum(float(p[0]) for p in parts)
    piece()
    f0 = minor_faults()
    for _ in range(20):
        piece()
    print((minor_faults() - f0) / 20)
""")


def _faults_per_piece(mode: str) -> float:
    out = subprocess.run(
        [sys.executable, "-c", _PIECES, mode],
        capture_output=True,
        text=True,
        check=True,
        timeout=60,
    )
    return float(out.stdout.strip())


@needs_glibc
def test_freed_pieces_are_faulted_in_again_unless_the_thresholds_are_fixed() -> None:
    adaptive = _faults_per_piece("adaptive")
    kept = _faults_per_piece("kept")
    # 12 MiB is 3,072 pages of 4 KiB: glibc's own thresholds fault most of them in again.
    assert adaptive > 1_000
    assert kept < 10


def test_minor_faults_count_the_pages_a_process_touches() -> None:
    f0 = minor_faults()
    block = np.ones(64 * 2**20 // 8)  # above any mmap threshold: fresh pages
    assert minor_faults() > f0
    assert block[-1] == 1.0


def test_thresholds_must_be_positive() -> None:
    with pytest.raises(ValueError, match="positive"):
        keep_freed_memory(0, 32)
    with pytest.raises(ValueError, match="positive"):
        keep_freed_memory(256, -1)


_RELEASE = textwrap.dedent("""
    import numpy as np
    from graspbandit.workers.heap import keep_freed_memory, release_freed_memory
    def rss_mb():
        with open("/proc/self/status") as f:
            return next(int(l.split()[1]) for l in f if l.startswith("VmRSS:")) / 1024
    assert keep_freed_memory(64, 32)
    blocks = [np.ones(2**20 // 8) for _ in range(48)]  # 48 MiB of heap, touched
    held = rss_mb()
    del blocks
    kept = rss_mb()  # below the trim threshold: the heap keeps it
    assert release_freed_memory()
    print(held, kept, rss_mb())
""")


@needs_glibc
def test_released_memory_goes_back_to_the_kernel() -> None:
    out = subprocess.run(
        [sys.executable, "-c", _RELEASE], capture_output=True, text=True, check=True, timeout=60
    )
    held, kept, released = map(float, out.stdout.split())
    assert kept > held - 8  # freed, but kept for reuse
    assert released < kept - 40  # handed back by malloc_trim
