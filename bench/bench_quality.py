"""Ferrari–Canny throughput: vectorised quality vs a per-grasp qhull loop.

Run from the repository root::

    .venv/bin/python bench/bench_quality.py

Times :func:`graspbandit.workers.quality.ferrari_canny` (closed form and
general path, from contacts to quality) on ``N_VECTORISED`` random grasps and a
loop of ``scipy.spatial.ConvexHull`` over the first ``N_QHULL`` of the same
grasps, in the same process. The qhull loop is given its wrenches precomputed,
so the speed-up is, if anything, understated. Writes a markdown table to stdout
and ``bench/results/quality.md`` and a log-scale bar plot to
``bench/results/quality.png``; exits with status 1 if the closed form is less
than ``TARGET_SPEEDUP`` times faster than qhull.
"""

from __future__ import annotations

import os

# One BLAS thread, set before numpy loads: the machine's cores are shared and
# the vectorised path is elementwise, so extra threads would only add noise.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import datetime
import platform
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np
import scipy
from scipy.spatial import ConvexHull, QhullError

from graspbandit.workers.quality import contact_wrenches, ferrari_canny

N_VECTORISED = 100_000
N_QHULL = 2_000
REPEATS = 5
TARGET_SPEEDUP = 100.0
SEED = 20150824
RESULTS = Path(__file__).resolve().parent / "results"


@dataclass(frozen=True)
class Grasps:
    """A batch of random grasps: (B, m, 2) contacts and normals, (B, 2) z, (B,) mu."""

    contacts: np.ndarray
    normals: np.ndarray
    center_of_mass: np.ndarray
    friction: np.ndarray
    torque_scale: float = 1.5


@dataclass(frozen=True)
class Row:
    m: int
    method: str
    grasps: int
    seconds: float
    max_error: float | None = None

    @property
    def per_grasp_us(self) -> float:
        return 1e6 * self.seconds / self.grasps


def random_grasps(rng: np.random.Generator, batch: int, m: int) -> Grasps:
    """Contacts spread round a ring with roughly inward normals, so that a good
    share of grasps is in force closure and both branches of the hull test run."""
    angle = rng.uniform(0.0, 2.0 * np.pi, (batch, 1)) + 2.0 * np.pi * np.arange(m) / m
    angle = angle + rng.normal(0.0, 0.3, (batch, m))
    radius = rng.uniform(0.5, 1.5, (batch, m, 1))
    contacts = radius * np.stack([np.cos(angle), np.sin(angle)], axis=-1)
    inward = angle + np.pi + rng.normal(0.0, 0.4, (batch, m))
    normals = np.stack([np.cos(inward), np.sin(inward)], axis=-1)
    return Grasps(contacts, normals, rng.normal(0.0, 0.1, (batch, 2)), rng.uniform(0.1, 1.0, batch))


def best_time(fn: Callable[[], object], repeats: int) -> float:
    """Best wall time of ``repeats`` calls: the least disturbed by other load."""
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)


def qhull_quality(wrenches: np.ndarray) -> np.ndarray:
    """The reference: one ``ConvexHull`` per grasp, (B, K, 3) → (B,)."""
    quality = np.zeros(len(wrenches))
    for b, w in enumerate(wrenches):
        try:
            offsets = ConvexHull(w).equations[:, 3]
        except QhullError:
            continue
        if np.all(offsets < 0):
            quality[b] = -offsets.max()
    return quality


def bench(rng: np.random.Generator, m: int, methods: tuple[str, ...]) -> list[Row]:
    g = random_grasps(rng, N_VECTORISED, m)
    valid = np.ones(g.contacts.shape[:2], dtype=bool)

    def vectorised(method: str, n: int = N_VECTORISED) -> np.ndarray:
        return ferrari_canny(
            g.contacts[:n],
            g.normals[:n],
            valid[:n],
            g.center_of_mass[:n],
            g.torque_scale,
            g.friction[:n],
            method=method,
        )

    wrenches = contact_wrenches(
        g.contacts[:N_QHULL],
        g.normals[:N_QHULL],
        g.center_of_mass[:N_QHULL],
        g.torque_scale,
        g.friction[:N_QHULL],
    )
    reference = qhull_quality(wrenches)
    rows = [Row(m, "qhull loop", N_QHULL, best_time(lambda: qhull_quality(wrenches), 3))]
    for method in methods:
        error = float(np.abs(vectorised(method, N_QHULL) - reference).max())
        seconds = best_time(lambda method=method: vectorised(method), REPEATS)
        rows.append(Row(m, method, N_VECTORISED, seconds, error))
    return rows


def speedups(rows: list[Row]) -> list[float]:
    """Per-grasp speed-up of each row over the qhull loop with the same m."""
    qhull = {r.m: r.per_grasp_us for r in rows if r.method == "qhull loop"}
    return [qhull[r.m] / r.per_grasp_us for r in rows]


def markdown(rows: list[Row]) -> str:
    lines = [
        "| m | method | grasps | total (ms) | per grasp (µs) | speed-up vs qhull "
        "| max abs diff vs qhull |",
        "|---|---|---:|---:|---:|---:|---:|",
    ]
    for r, speedup in zip(rows, speedups(rows), strict=True):
        error = "—" if r.max_error is None else f"{r.max_error:.1e}"
        lines.append(
            f"| {r.m} | {r.method} | {r.grasps:,} | {1e3 * r.seconds:.1f} "
            f"| {r.per_grasp_us:.3f} | {speedup:.0f}× | {error} |"
        )
    return "\n".join(lines)


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def plot(rows: list[Row], path: Path) -> None:
    fig, ax = plt.subplots(figsize=(7, 3.5))
    labels = [f"m={r.m}\n{r.method}" for r in rows]
    colours = ["tab:gray" if r.method == "qhull loop" else "tab:blue" for r in rows]
    bars = ax.bar(labels, [r.per_grasp_us for r in rows], color=colours)
    ax.bar_label(
        bars,
        labels=[
            "" if r.method == "qhull loop" else f"{s:.0f}×"
            for r, s in zip(rows, speedups(rows), strict=True)
        ],
        fontsize=8,
    )
    ax.set_yscale("log")
    ax.set_ylabel("time per grasp (µs, log scale)")
    ax.set_title("Ferrari–Canny L1 quality: vectorised numpy vs per-grasp qhull")
    ax.tick_params(axis="x", labelsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main() -> int:
    rng = np.random.default_rng(SEED)
    rows = bench(rng, 2, ("closed_form", "general"))
    rows += bench(rng, 3, ("general",)) + bench(rng, 4, ("general",))

    speedup = next(
        s for r, s in zip(rows, speedups(rows), strict=True) if r.method == "closed_form"
    )
    met = speedup >= TARGET_SPEEDUP
    header = (
        f"Machine: {cpu_model()}, {os.cpu_count()} cores, OPENBLAS_NUM_THREADS="
        f"{os.environ['OPENBLAS_NUM_THREADS']}; Python {platform.python_version()}, "
        f"numpy {np.__version__}, scipy {scipy.__version__}; "
        f"{datetime.date.today().isoformat()}."
    )
    report = (
        f"{header}\n\n{markdown(rows)}\n\n"
        f"m = 2 closed form vs qhull: {speedup:.0f}× faster "
        f"(target ≥ {TARGET_SPEEDUP:.0f}×: {'met' if met else 'NOT met'}).\n"
    )
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "quality.md").write_text(report)
    plot(rows, RESULTS / "quality.png")
    sys.stdout.write(report)
    return 0 if met else 1


if __name__ == "__main__":
    sys.exit(main())
