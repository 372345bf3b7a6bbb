"""Writes store_release_0_1_0.db with release 0.1.0's own store code (commit f3e5716).

Run from the repository root: ``python tests/store/data/make_store_release_0_1_0.py``.
"""

from __future__ import annotations

import importlib.util
import sqlite3
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
OUT = HERE / "store_release_0_1_0.db"


def main() -> None:
    src = subprocess.run(
        ["git", "show", "f3e5716:service/store.py"], capture_output=True, text=True, check=True
    ).stdout
    with tempfile.NamedTemporaryFile("w", suffix=".py", delete=False) as f:
        f.write(src)
    spec = importlib.util.spec_from_file_location("store_v0", f.name)
    m = importlib.util.module_from_spec(spec)
    sys.modules["store_v0"] = m
    spec.loader.exec_module(m)
    OUT.unlink(missing_ok=True)
    s = m.SQLiteStore(OUT)
    s.set_api_key_hashes(["h1", "h2"])
    shape = m.ShapeRow(
        id="shp_a",
        request={"observations": {"sdf": [[1.0, -1.0]]}},
        record={"gp": {"s2": 0.5}},
        created_at=1700000000.0,
    )
    s.put_shape(shape, "alice")
    s.add_shape_owner("shp_a", "bob")
    for i, st in enumerate(["done", "running", "queued", "failed"]):
        row = m.JobRow(
            id=f"job_{i}",
            owner="alice",
            status=st,
            request={"i": i, "budget": {"samples": 100}},
            settings={"policy": "uniform"},
            shape_id="shp_a",
            plans=[[[0, 0], [1, 1]]],
            snapshot={"samples": 10 * i},
            checkpoint={"pulls": [i, i]} if st == "running" else None,
            result={"best": 0} if st == "done" else None,
            error="boom" if st == "failed" else None,
            created_at=1700000000.0 + i,
            updated_at=1700000001.0 + i,
        )
        s.create_job(row, (f"key{i}", f"hash{i}") if i < 2 else None)
    s.close()
    c = sqlite3.connect(OUT)  # one self-contained file: the WAL folded in
    c.execute("PRAGMA wal_checkpoint(TRUNCATE)")
    c.execute("PRAGMA journal_mode=DELETE")
    c.close()


if __name__ == "__main__":
    main()
