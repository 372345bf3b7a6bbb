"""Paper Fig. 9: time to draw 100 samples of each of 100 grasp plans, grasp vs shape route.

Run from the repository root::

    .venv/bin/python bench/bench_fig9.py            # full size (a few minutes)
    .venv/bin/python bench/bench_fig9.py --quick    # seconds

One bundled object; the GPIS hyperparameters are fitted once at 25×25 and
reused at every grid size n through ``GPIS.from_params`` (which only
conditions), so that only n changes. The grasp plans, the centre of mass and the
torque scale are also fixed (taken from the 25×25 fit; the workspace is the
same 0.3 m square at every n). Conditioning the GPIS (an N×N Cholesky) is
common to both routes and reported apart, not in either total.

Routes, each timed by component (one core):

* **grasp route** — line set-up (``GraspEvaluator.prepare``: the joint
  value/gradient posterior of each line of action, SPEC §3) and
  sampling + quality (``GraspEvaluator.pull``, 100 samples of each plan);
* **shape route, shared fields** (what ``shape_route_quality`` does) — grid
  posterior covariance (``GPIS.predict(..., return_cov=True)`` over the n² cells),
  its factorisation (``psd_factor``), field sampling (100 fields), and
  marching + quality (every plan in every field): each sampled shape serves all
  100 plans;
* **shape route, independent fields** — the paper's per-grasp comparison: each
  plan gets its own 100 fields (10,000 fields in all); covariance and factor are
  shared, as they depend only on the object.

Writes a markdown table to stdout and ``bench/results/fig9.md`` and the plot
``bench/results/fig9.png``.
"""

from __future__ import annotations

import os

# One BLAS thread, set before numpy loads: the figures are per core.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import argparse
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np
from benchlib import (
    RunInfo,
    add_clock_option,
    clock_label,
    command_line,
    load,
    now,
    use_clock,
    write_results,
)

from graspbandit.api.grasps import random_grasps
from graspbandit.workers.evaluator import GraspEvaluator
from graspbandit.workers.gpis import GPIS
from graspbandit.workers.linalg import psd_factor
from graspbandit.workers.mass import mass_properties
from graspbandit.workers.objects import make_object
from graspbandit.workers.quality import ferrari_canny
from graspbandit.workers.shape_sampling import FieldDistribution, march_lines

SEED = 20150824
FIT_N = 25
FRICTION = 0.5
LINE_POINTS = 50
PAPER_SPEEDUP_64 = 12.0


# -------------------------------------------------------------- benchmark
class Stopwatch:
    """Accumulates time (of the chosen clock) per named component."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = {}

    def time(self, name: str, fn: Callable[[], Any]) -> Any:
        start = now()
        out = fn()
        self.seconds[name] = self.seconds.get(name, 0.0) + now() - start
        return out


GRASP = ("line set-up", "sampling + quality")
SHAPE = ("grid covariance", "factorisation", "field sampling", "marching + quality")


@dataclass
class Row:
    n: int
    train: int
    rank: int  # of the grid covariance factor
    condition_s: float
    grasp: dict[str, float] = field(default_factory=dict)
    shared: dict[str, float] = field(default_factory=dict)
    independent: dict[str, float] = field(default_factory=dict)

    @property
    def grasp_total(self) -> float:
        return sum(self.grasp.values())

    @property
    def shared_total(self) -> float:
        return sum(self.shared.values())

    @property
    def independent_total(self) -> float:
        return sum(self.independent.values())


def grasp_route(
    gp: GPIS, plans: np.ndarray, com: np.ndarray, rho: float, samples: int, rng: np.random.Generator
) -> dict[str, float]:
    sw = Stopwatch()
    arms = np.arange(len(plans))
    ev = GraspEvaluator(
        gp,
        list(plans),
        center_of_mass=com,
        torque_scale=rho,
        friction=FRICTION,
        line_points=LINE_POINTS,
    )
    sw.time(GRASP[0], lambda: ev.prepare(arms))
    sw.time(GRASP[1], lambda: ev.pull(arms, np.full(arms.size, samples), rng))
    return sw.seconds


def quality_in_fields(
    fields: np.ndarray, gp: GPIS, plans: np.ndarray, com: np.ndarray, rho: float
) -> np.ndarray:
    """Qualities of every plan in every field, (S, G): ``shape_route_quality``'s inner step."""
    S = fields.shape[0]
    G, m = plans.shape[:2]
    c, n, v = march_lines(fields, gp, plans.reshape(G * m, 2, 2), line_points=LINE_POINTS)
    q = ferrari_canny(
        c.reshape(S * G, m, 2), n.reshape(S * G, m, 2), v.reshape(S * G, m), com, rho, FRICTION
    )
    return q.reshape(S, G)


def shape_routes(
    gp: GPIS,
    plans: np.ndarray,
    com: np.ndarray,
    rho: float,
    samples: int,
    rng: np.random.Generator,
    independent: bool,
    chunk: int = 250,
) -> tuple[dict[str, float], dict[str, float], int]:
    """Component times of the shared-field route and (optionally) the independent one."""
    sw = Stopwatch()
    mean, cov = sw.time(SHAPE[0], lambda: gp.predict(gp.workspace_.cell_centers(), return_cov=True))
    factor = sw.time(SHAPE[1], lambda: psd_factor(cov))
    dist = FieldDistribution(mean=mean, factor=factor, size=gp.workspace_.size)
    for start in range(0, samples, chunk):  # chunked as shape_route_quality does
        size = min(chunk, samples - start)
        fields = sw.time(SHAPE[2], lambda size=size: dist.sample(size, rng))
        sw.time(SHAPE[3], lambda fields=fields: quality_in_fields(fields, gp, plans, com, rho))
    shared = dict(sw.seconds)
    indep: dict[str, float] = {}
    if independent:
        iw = Stopwatch()
        iw.seconds = {SHAPE[0]: shared[SHAPE[0]], SHAPE[1]: shared[SHAPE[1]]}
        for g in range(len(plans)):
            fields = iw.time(SHAPE[2], lambda: dist.sample(samples, rng))
            iw.time(
                SHAPE[3],
                lambda fields=fields, g=g: quality_in_fields(
                    fields, gp, plans[g : g + 1], com, rho
                ),
            )
        indep = iw.seconds
    return shared, indep, factor.rank


def best_of(runs: list[dict[str, float]]) -> dict[str, float]:
    """The run with the smallest total: the least disturbed by other jobs."""
    return min(runs, key=lambda d: sum(d.values()))


def bench(
    obj: str, sizes: list[int], plans_count: int, samples: int, repeats: int, independent_max_n: int
) -> tuple[list[Row], dict[str, Any]]:
    base = GPIS(seed=0).fit(make_object(obj, FIT_N).observations)
    params = base.params_.to_dict()
    mp = mass_properties(base)
    com, rho = mp.center_of_mass, mp.torque_scale
    plans = random_grasps(com, rho, plans_count, np.random.default_rng(SEED))
    rows = []
    for n in sizes:
        obs = make_object(obj, n).observations
        start = now()
        gp = GPIS.from_params(params).fit(obs)
        row = Row(n=n, train=gp.X_train_.shape[0], rank=0, condition_s=now() - start)
        rng = np.random.default_rng([SEED, n])
        grasp, shared, indep = [], [], []
        for rep in range(repeats):  # interleaved, so both routes see the same load
            grasp.append(grasp_route(gp, plans, com, rho, samples, rng))
            s, i, row.rank = shape_routes(
                gp, plans, com, rho, samples, rng, independent=n <= independent_max_n and rep == 0
            )
            shared.append(s)
            indep += [i] if i else []
        row.grasp = best_of(grasp)
        row.shared = best_of(shared)
        row.independent = indep[0] if indep else {}
        rows.append(row)
        print(
            f"  n={n}: grasp {row.grasp_total:.2f}s, shape shared {row.shared_total:.2f}s, "
            f"independent {row.independent_total:.2f}s (load {load()})",
            file=sys.stderr,
            flush=True,
        )
    return rows, params


def markdown(rows: list[Row]) -> str:
    lines = [
        "| n×n | N observed | grasp: line set-up | grasp: sampling + quality "
        "| **grasp total** | shape: grid cov | shape: factor | shape: field sampling "
        "| shape: march + quality | **shape total (shared)** | shape/grasp (shared) "
        "| shape, independent: sampling | independent: march + quality "
        "| **shape total (independent)** | shape/grasp (independent) |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        ind = r.independent
        ind_cells = (
            "| — | — | — | — |"
            if not ind
            else f"| {ind[SHAPE[2]]:.2f} | {ind[SHAPE[3]]:.2f} "
            f"| **{r.independent_total:.2f}** "
            f"| {r.independent_total / r.grasp_total:.1f}× |"
        )
        lines.append(
            f"| {r.n}×{r.n} | {r.train:,} | {r.grasp[GRASP[0]]:.3f} "
            f"| {r.grasp[GRASP[1]]:.3f} | **{r.grasp_total:.3f}** "
            f"| {r.shared[SHAPE[0]]:.3f} | {r.shared[SHAPE[1]]:.3f} "
            f"| {r.shared[SHAPE[2]]:.3f} | {r.shared[SHAPE[3]]:.3f} "
            f"| **{r.shared_total:.3f}** | {r.shared_total / r.grasp_total:.2f}× " + ind_cells
        )
    return "\n".join(lines)


def plot(rows: list[Row], obj: str, plans: int, samples: int, path: Path) -> None:
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.3), gridspec_kw={"width_ratios": [1, 1.2]})
    ns = [r.n for r in rows]
    ax = axes[0]
    ax.plot(ns, [r.grasp_total for r in rows], "o-", color="tab:blue", label="grasp route")
    ax.plot(
        ns,
        [r.shared_total for r in rows],
        "s-",
        color="tab:red",
        label="shape route, fields shared by all plans",
    )
    ax.plot(
        ns,
        [r.grasp[GRASP[1]] for r in rows],
        "o:",
        color="tab:blue",
        alpha=0.6,
        label="grasp route, sampling + quality only (set-up excluded)",
    )
    ind = [r for r in rows if r.independent]
    if ind:
        ax.plot(
            [r.n for r in ind],
            [r.independent_total for r in ind],
            "^--",
            color="tab:purple",
            label="shape route, independent fields per plan",
        )
    ax.set_yscale("log")
    ax.set_xticks(ns, [str(n) for n in ns])
    ax.set_xlabel("workspace grid n (n×n)")
    ax.set_ylabel(f"{clock_label()} (s, log scale)")
    ax.set_title(f"{plans} plans × {samples} samples ({obj}, one core)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    ax = axes[1]
    x = np.arange(len(rows))
    width = 0.38
    colours = {
        GRASP[0]: "#9ecae1",
        GRASP[1]: "#3182bd",
        SHAPE[0]: "#fcbba1",
        SHAPE[1]: "#fb6a4a",
        SHAPE[2]: "#cb181d",
        SHAPE[3]: "#67000d",
    }
    for offset, parts, route in ((-width / 2, GRASP, "grasp"), (width / 2, SHAPE, "shared")):
        totals = np.array([sum(getattr(r, route).values()) for r in rows])
        bottom = np.zeros(len(rows))
        for name in parts:
            share = 100 * np.array([getattr(r, route)[name] for r in rows]) / totals
            ax.bar(
                x + offset,
                share,
                width,
                bottom=bottom,
                color=colours[name],
                label=f"{'grasp' if route == 'grasp' else 'shape'}: {name}",
            )
            bottom += share
        for xi, total in zip(x + offset, totals, strict=True):
            ax.text(xi, 101, f"{total:.2g}", ha="center", va="bottom", fontsize=6.5)
    ax.set_xticks(x, [f"{n}×{n}" for n in ns])
    ax.set_ylim(0, 135)
    ax.set_yticks(range(0, 101, 20))
    ax.set_ylabel("share of the route's time (%); total in s above each bar")
    ax.set_title("Where the time goes (left: grasp route; right: shape route, shared)", fontsize=10)
    ax.legend(fontsize=7, loc="upper center", ncol=3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--object", default="tape_roll")
    ap.add_argument("--sizes", default="16,24,32,48,64", help="grid sizes n, comma-separated")
    ap.add_argument("--plans", type=int, default=100)
    ap.add_argument("--samples", type=int, default=100, help="samples per plan")
    ap.add_argument("--repeats", type=int, default=2, help="best of this many runs")
    ap.add_argument(
        "--independent-max-n",
        type=int,
        default=64,
        help="largest n for the independent-fields shape route (it is slow)",
    )
    ap.add_argument("--quick", action="store_true", help="sizes 16,24; 20 plans; 1 repeat")
    ap.add_argument("--out", default="fig9", help="results name (bench/results/<out>.md)")
    add_clock_option(ap)
    args = ap.parse_args(argv)
    use_clock(args.clock)
    if args.quick:
        args.sizes, args.plans, args.repeats = "16,24", 20, 1
    sizes = [int(s) for s in args.sizes.split(",")]
    run = RunInfo.start()
    rows, params = bench(
        args.object, sizes, args.plans, args.samples, args.repeats, args.independent_max_n
    )
    cond = ", ".join(f"{r.n}: {r.condition_s:.3f}" for r in rows)
    ranks = ", ".join(f"{r.n}: {r.rank}" for r in rows)
    report = (
        f"{run.header()}\n\nCommand: `{command_line(__file__, argv)}`; object "
        f"`{args.object}`, {args.plans} plans × {args.samples} samples, L = "
        f"{LINE_POINTS}, friction {FRICTION}; hyperparameters fitted at {FIT_N}×{FIT_N}: "
        f"s2 = {params['variance']:.3g}, l = {params['lengthscale']:.3g} m, "
        f"noise floor {params['noise_floor']:.3g}; best of {args.repeats} "
        f"(independent-fields route: one run). Times in seconds.\n\n"
        f"{markdown(rows)}\n\nConditioning the GPIS (common to both routes, excluded), "
        f"s by n: {cond}. Rank of the grid covariance factor by n: {ranks}.\n"
    )
    write_results(
        args.out, report, lambda path: plot(rows, args.object, args.plans, args.samples, path)
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
