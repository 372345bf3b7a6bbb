"""What the cluster-wide cap costs a job's creation: ``create_job`` with and without ``max_total``.

Run from the repository root::

    .venv/bin/python bench/load/bench_admission.py            # about two minutes
    .venv/bin/python bench/load/bench_admission.py --jobs 500 # quicker

Four store instances on one real PostgreSQL (``pgserver.py``), as four API
replicas hold them, and ``--threads`` threads creating jobs through them at
once (two per store). Under the cap every creation takes one advisory lock
held to its commit, so creations of the whole cluster are serialised; without
it only one key's are (each thread creates under a key of its own). The store
holds ``--history`` finished jobs and ``active`` queued ones; each thread
marks the job it created done at once, so the active count stays put (a
service at a steady load). The request is an 8-kB body (100 explicit
two-finger plans). The cap is set far above the active count: every creation
is admitted, and the figure is the lock's and the count's cost alone. SQLite
(one file, the same four instances) for comparison.

Wall time (the cost is waiting for the lock, which process CPU time does not
see); each configuration is run ``--repeats`` times, interleaved with the
others, and the median run is reported, so a neighbour's load on the shared
host falls on both sides of a ratio alike. Writes
``bench/results/admission_cap.md`` and ``.png``.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import statistics
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

from benchlib import RunInfo, write_results  # noqa: E402
from pgserver import PgServer, pg_missing  # noqa: E402

from graspbandit.service.store import JobRow, Store  # noqa: E402
from graspbandit.service.store_postgres import PostgresStore  # noqa: E402
from graspbandit.service.store_sqlite import SQLiteStore  # noqa: E402

STORES = 4
_REQUEST = {
    "shape": {"id": "shape_" + "0" * 16},
    "grasps": [
        {"lines": [[[0.1 + i * 1e-4, 0.02], [0.15, 0.15]], [[0.2, 0.28], [0.15, 0.15]]]}
        for i in range(100)
    ],
    "budget": {"deadline_s": 0.5},
}


def _row(i: str, owner: str, status: str = "queued") -> JobRow:
    return JobRow(id=f"job_{i}", owner=owner, status=status, request=_REQUEST, settings={})


def _fill(store: Store, history: int, active: int) -> None:
    for i in range(history):
        store.create_job(_row(f"h{i}", f"old{i % 50}", "done"))
    for i in range(active):
        store.create_job(_row(f"a{i}", f"busy{i % 50}"))


def _run(
    stores: list[Store], threads: int, jobs: int, max_total: int | None, tag: str
) -> tuple[float, np.ndarray]:
    """Creations per second and each creation's latency (s) of one run."""
    per = jobs // threads
    gate = threading.Barrier(threads + 1)
    lat: list[list[float]] = [[] for _ in range(threads)]

    def work(k: int) -> None:
        store = stores[k % len(stores)]
        gate.wait()
        for j in range(per):
            t0 = time.perf_counter()
            row = store.create_job(_row(f"{tag}_{k}_{j}", f"key{k}"), max_total=max_total)
            lat[k].append(time.perf_counter() - t0)
            store.update_job(row.id, status="done")

    ts = [threading.Thread(target=work, args=(k,)) for k in range(threads)]
    for t in ts:
        t.start()
    gate.wait()
    t0 = time.perf_counter()
    for t in ts:
        t.join()
    wall = time.perf_counter() - t0
    return per * threads / wall, np.concatenate([np.asarray(x) for x in lat])


def measure(
    name: str,
    open_store: Callable[[], Store],
    args: argparse.Namespace,
    active: int,
) -> list[list[str]]:
    stores = [open_store() for _ in range(STORES)]
    try:
        _fill(stores[0], args.history, active)
        runs: dict[str, list[tuple[float, np.ndarray]]] = {"no cap": [], "cap": []}
        for r in range(args.repeats):  # interleaved: the host's load falls on both
            for mode, cap in (("no cap", None), ("cap", 10**9)):  # the cap admits every one
                runs[mode].append(_run(stores, args.threads, args.jobs, cap, f"{mode[0]}{r}"))
    finally:
        for s in stores:
            s.close()
    rows = []
    base = statistics.median(x[0] for x in runs["no cap"])
    for mode, got in runs.items():
        rate = statistics.median(x[0] for x in got)
        lat = np.concatenate([x[1] for x in got]) * 1e3
        rows.append(
            [
                name,
                str(active),
                "none" if mode == "no cap" else "10⁹ (never reached)",
                f"{rate:,.0f}",
                f"{rate / base:.2f}",
                f"{np.percentile(lat, 50):.2f}",
                f"{np.percentile(lat, 95):.2f}",
                f"{np.percentile(lat, 99):.2f}",
            ]
        )
    return rows


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--threads", type=int, default=8)
    ap.add_argument("--jobs", type=int, default=2000, help="creations per run")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--history", type=int, default=5000, help="finished jobs in the store")
    ap.add_argument("--active", type=int, nargs="+", default=[20, 500])
    ap.add_argument("--out", default="admission_cap")
    args = ap.parse_args(argv)
    why = pg_missing()
    if why:
        sys.exit(why)
    info = RunInfo.start()
    rows: list[list[str]] = []
    with PgServer() as server, tempfile.TemporaryDirectory() as tmp:
        for n, active in enumerate(args.active):
            url = server.create_database(f"bench{n}")
            rows += measure("PostgreSQL", lambda url=url: PostgresStore(url), args, active)
            path = Path(tmp) / f"bench{n}.db"
            rows += measure("SQLite", lambda path=path: SQLiteStore(path), args, active)
    given = " ".join(sys.argv[1:] if argv is None else argv)
    command = f".venv/bin/python bench/load/bench_admission.py {given}".strip()
    head = ["store", "active jobs", "max_total", "per s", "× no cap", "p50 ms", "p95 ms", "p99 ms"]
    table = "\n".join(
        ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        + ["| " + " | ".join(r) + " |" for r in rows]
    )
    report = (
        "# What the cluster-wide cap costs a job's creation\n\n"
        f"`{command}`: {STORES} store instances, {args.threads} threads "
        f"creating {args.jobs} jobs per run (8-kB requests), {args.history} finished jobs in "
        f"the store, median of {args.repeats} interleaved runs; wall time.\n\n"
        f"{table}\n\n{info.header(timings=False)} Wall time.\n"
    )

    def draw(path: Path) -> None:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(7, 3.5))
        labels = [f"{r[0]}\n{r[1]} active" for r in rows[::2]]
        x = np.arange(len(labels))
        for k, mode in enumerate(("no cap", "cap")):
            vals = [float(r[3].replace(",", "")) for r in rows[k::2]]
            ax.bar(x + (k - 0.5) * 0.38, vals, 0.38, label=mode)
        ax.set_xticks(x, labels)
        ax.set_ylabel("job creations per second")
        ax.set_title("create_job with and without the cluster-wide cap")
        ax.legend()
        fig.tight_layout()
        fig.savefig(path, dpi=120)
        plt.close(fig)

    write_results(args.out, report, draw)


if __name__ == "__main__":
    main()
