"""The benchmark harnesses' own pieces, imported from bench/ and bench/load/."""

from __future__ import annotations

import sys
from pathlib import Path

BENCH = Path(__file__).resolve().parents[2] / "bench"
for _path in (BENCH, BENCH / "load"):
    if str(_path) not in sys.path:
        sys.path.insert(0, str(_path))
