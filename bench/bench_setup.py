"""Set-up cost per grasp plan, and the one-off GPIS fit and centre-of-mass times.

Run from the repository root::

    .venv/bin/python bench/bench_setup.py            # full size
    .venv/bin/python bench/bench_setup.py --quick    # a few seconds

Before an arm can be pulled, its two lines of action need their joint
value/gradient posterior factored (``GraspEvaluator.prepare`` →
``build_line_distributions``, SPEC §3). That is the per-plan set-up cost; it is
paid once per arm and excluded from the sampling throughput in
``bench_sampling.py``. Per workspace size n×n this script times, on each object:

* the GPIS fit with hyperparameters (``GPIS(seed=0).fit``: L-BFGS-B on at most
  800 points, then conditioning on every observed cell);
* conditioning alone (``GPIS.from_params(params).fit``: one N×N Cholesky);
* the centre of mass and torque scale (``mass_properties``, SPEC §4);
* ``prepare`` over ``--plans`` plans, reported per plan, with the share of it
  spent in triangular solves against the N training points (``whiten`` on the
  GPIS's training factor, timed through a thin proxy so that the figure does
  not depend on how ``workers/lines.py`` arranges its solves), the columns
  solved per line of action, and the solves' achieved GFLOP/s (N² flops per
  column).

Every figure is the best of ``--repeats`` runs (the least disturbed by the
other jobs on the machine). Writes a markdown table to stdout and
``bench/results/setup.md`` and a plot to ``bench/results/setup.png``.
"""

from __future__ import annotations

import os

# One BLAS thread, set before numpy loads: the figures are per core.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np
from benchlib import (
    RunInfo,
    add_clock_option,
    best_time,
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
from graspbandit.workers.mass import mass_properties
from graspbandit.workers.objects import make_object

SEED = 20150824


# -------------------------------------------------------------- benchmark
class TimedFactor:
    """Proxy of a GPIS training factor that times ``whiten`` and counts its columns."""

    def __init__(self, inner: Any) -> None:
        self.inner = inner
        self.seconds = 0.0
        self.columns = 0

    def whiten(self, B: np.ndarray) -> np.ndarray:
        start = now()
        out = self.inner.whiten(B)
        self.seconds += now() - start
        self.columns += B.shape[1] if B.ndim == 2 else 1
        return out

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)


@dataclass(frozen=True)
class Row:
    obj: str
    n: int
    train: int  # N, observed cells the GPIS conditions on
    fit_s: float
    condition_s: float
    mass_s: float
    plan_ms: float
    solve_ms: float  # per plan, in triangular solves against the training factor
    columns_per_line: float
    mean_rank: float

    @property
    def solve_gflops(self) -> float:
        """Achieved rate of the triangular solves (N² flops per column), GFLOP/s."""
        flops = self.train**2 * self.columns_per_line * 2  # two lines per plan
        return flops / (self.solve_ms * 1e-3) / 1e9


LINE_POINTS = 50


def bench(obj: str, n: int, plans_count: int, repeats: int) -> Row:
    obs = make_object(obj, n).observations
    fit_s = best_time(lambda: GPIS(seed=0).fit(obs), repeats)
    gp = GPIS(seed=0).fit(obs)
    condition_s = best_time(lambda: GPIS.from_params(gp.params_).fit(obs), repeats)
    mass_s = best_time(lambda: mass_properties(gp), repeats)
    mp = mass_properties(gp)
    plans = random_grasps(
        mp.center_of_mass, mp.torque_scale, plans_count, np.random.default_rng(SEED)
    )
    arms = np.arange(plans_count)
    runs = []
    for _ in range(repeats):
        # A fresh evaluator each time: prepare builds only lines not yet cached.
        ev = GraspEvaluator(
            gp,
            list(plans),
            center_of_mass=mp.center_of_mass,
            torque_scale=mp.torque_scale,
            line_points=LINE_POINTS,
        )
        inner = gp.factor_
        timed = gp.factor_ = TimedFactor(inner)
        try:
            start = now()
            ev.prepare(arms)
            runs.append(
                (now() - start, timed.seconds, timed.columns, float(np.mean(ev.cache.dist.rank)))
            )
        finally:
            gp.factor_ = inner
    prepare_s, solve_s, columns, rank = min(runs)
    return Row(
        obj,
        n,
        gp.X_train_.shape[0],
        fit_s,
        condition_s,
        mass_s,
        1e3 * prepare_s / plans_count,
        1e3 * solve_s / plans_count,
        columns / (2 * plans_count),
        rank,
    )


def markdown(rows: list[Row]) -> str:
    lines = [
        "| object | n×n | N observed | GPIS fit (s) | condition only (s) | COM + ρ (ms) "
        "| set-up per plan (ms) | of which triangular solves (ms) | solve columns per line "
        "| solve GFLOP/s | mean rank r |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        lines.append(
            f"| {r.obj} | {r.n}×{r.n} | {r.train:,} | {r.fit_s:.2f} "
            f"| {r.condition_s:.3f} | {1e3 * r.mass_s:.1f} | {r.plan_ms:.1f} "
            f"| {r.solve_ms:.1f} | {r.columns_per_line:.0f} | {r.solve_gflops:.1f} "
            f"| {r.mean_rank:.1f} |"
        )
    return "\n".join(lines)


def plot(rows: list[Row], path: Path) -> None:
    fig, ax = plt.subplots(figsize=(7, 4))
    objects = list(dict.fromkeys(r.obj for r in rows))
    styles = ["-", "--", ":", "-."]
    for j, obj in enumerate(objects):
        rs = [r for r in rows if r.obj == obj]
        ns = [r.n for r in rs]
        ls = styles[j % len(styles)]
        ax.plot(
            ns,
            [r.plan_ms for r in rs],
            ls,
            marker="o",
            color="tab:blue",
            label=f"set-up per plan ({obj})",
        )
        ax.plot(
            ns,
            [1e3 * r.fit_s for r in rs],
            ls,
            marker="s",
            color="tab:red",
            label=f"GPIS fit, once ({obj})",
        )
        ax.plot(
            ns,
            [1e3 * r.condition_s for r in rs],
            ls,
            marker="^",
            color="tab:orange",
            label=f"condition only, once ({obj})",
        )
        ax.plot(
            ns,
            [1e3 * r.mass_s for r in rs],
            ls,
            marker="v",
            color="tab:green",
            label=f"COM + ρ, once ({obj})",
        )
    ax.set_xscale("log")
    ax.set_yscale("log")
    ns = sorted({r.n for r in rows})
    ax.set_xticks(ns, [f"{n}×{n}" for n in ns])
    ax.minorticks_off()
    ax.set_xlabel("workspace grid")
    ax.set_ylabel(f"{clock_label()} (ms, log scale)")
    ax.set_title(f"Set-up costs vs grid size (L = {LINE_POINTS}, one core)")
    ax.grid(True, which="major", alpha=0.3)
    ax.legend(fontsize=7, ncol=1 if len(objects) == 1 else 2)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", default="16,25,32,48,64", help="grid sizes n, comma-separated")
    ap.add_argument("--objects", default="tape_roll,loofa", help="bundled objects")
    ap.add_argument("--plans", type=int, default=50, help="grasp plans prepared per size")
    ap.add_argument("--repeats", type=int, default=3, help="best of this many runs")
    ap.add_argument("--quick", action="store_true", help="sizes 16,25; 10 plans; 1 repeat")
    ap.add_argument("--out", default="setup", help="results name (bench/results/<out>.md)")
    add_clock_option(ap)
    args = ap.parse_args(argv)
    use_clock(args.clock)
    if args.quick:
        args.sizes, args.plans, args.repeats = "16,25", 10, 1
    sizes = [int(s) for s in args.sizes.split(",")]
    objects = args.objects.split(",")
    run = RunInfo.start()
    rows = []
    for obj in objects:
        for n in sizes:
            rows.append(bench(obj, n, args.plans, args.repeats))
            print(f"  {obj} {n}×{n} done (load {load()})", file=sys.stderr, flush=True)
    report = (
        f"{run.header()}\n\nCommand: `{command_line(__file__, argv)}`; "
        f"{args.plans} plans of 2 lines, L = {LINE_POINTS}, best of {args.repeats}.\n\n"
        f"{markdown(rows)}\n"
    )
    write_results(args.out, report, lambda path: plot(rows, path))
    return 0


if __name__ == "__main__":
    sys.exit(main())
