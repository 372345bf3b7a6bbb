"""Set-up cost per grasp plan, the GPIS fit, conditioning and centre of mass: both routes.

Run from the repository root::

    .venv/bin/python bench/bench_setup.py            # full size
    .venv/bin/python bench/bench_setup.py --quick    # a few seconds

Before an arm can be pulled, its lines of action need their distributions
built (``GraspEvaluator.prepare`` → ``build_line_distributions``, SPEC §3).
For each object and workspace size n×n this script times, in the same run,
the default ``lowrank`` route and the ``exact`` reference route (SPEC §3):

* the hyperparameter fit (``GPIS(seed=0)._optimise``, the likelihood
  optimisation alone) and the whole ``fit`` on the default route;
* conditioning alone (``GPIS.from_params(params, setup=route).fit``; the exact
  route's N×N Cholesky, the low-rank route's pivoted Cholesky and Nyström
  factor);
* the centre of mass and torque scale (``mass_properties``, SPEC §4);
* ``prepare`` over ``--plans`` plans, reported per plan;
* with ``--peak``, the peak memory traced (``tracemalloc``) over conditioning,
  the centre of mass and ``prepare`` on the default route, in a separate pass;

with the basis size M (N on the exact route) and the same-run ratio exact /
lowrank of each figure. Every figure is the best of ``--repeats`` runs (the
least disturbed by the other jobs on the machine). Writes a markdown table to
stdout and ``bench/results/setup.md`` and a plot to ``bench/results/setup.png``.
"""

from __future__ import annotations

import os

# One BLAS thread, set before numpy loads: the figures are per core.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import argparse
import sys
import tracemalloc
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
ROUTES = ("lowrank", "exact")


@dataclass(frozen=True)
class Row:
    obj: str
    n: int
    train: int  # N, observed cells the GPIS conditions on
    optimise_s: float  # the likelihood optimisation alone
    fit_s: float  # the whole default fit (optimisation + conditioning)
    basis: dict[str, int]  # M per route (N on the exact one)
    condition_s: dict[str, float]
    mass_s: dict[str, float]
    plan_ms: dict[str, float]
    peak_gib: float | None = None  # lowrank: conditioning + COM + prepare, traced


LINE_POINTS = 50


def _optimise_time(obs: Any, repeats: int) -> float:
    """CPU time of the hyperparameter optimisation alone (best of ``repeats``)."""
    times = []
    original = GPIS._optimise

    def timed(self: GPIS, *a: Any, **k: Any) -> Any:
        start = now()
        out = original(self, *a, **k)
        times.append(now() - start)
        return out

    GPIS._optimise = timed  # type: ignore[method-assign]
    try:
        for _ in range(repeats):
            GPIS(seed=0).fit(obs)
    finally:
        GPIS._optimise = original  # type: ignore[method-assign]
    return min(times)


def bench(
    obj: str, n: int, plans_count: int, repeats: int, routes: tuple[str, ...], peak: bool = False
) -> Row:
    obs = make_object(obj, n).observations
    optimise_s = _optimise_time(obs, repeats)
    fit_s = best_time(lambda: GPIS(seed=0).fit(obs), repeats)
    params = GPIS(seed=0).fit(obs).params_
    basis, condition_s, mass_s, plan_ms = {}, {}, {}, {}
    # The plans come from one route's centre of mass (the exact one's where it is
    # timed), the same plans for both routes.
    mp = mass_properties(GPIS.from_params(params, setup=routes[-1]).fit(obs))
    plans = random_grasps(
        mp.center_of_mass, mp.torque_scale, plans_count, np.random.default_rng(SEED)
    )
    arms = np.arange(plans_count)
    for route in routes:
        condition_s[route] = best_time(
            lambda route=route: GPIS.from_params(params, setup=route).fit(obs), repeats
        )
        gp = GPIS.from_params(params, setup=route).fit(obs)
        basis[route] = (gp.line_basis() if route == "lowrank" else gp.basis_).size
        mass_s[route] = best_time(lambda gp=gp: mass_properties(gp), repeats)

        def prepare(gp: GPIS = gp, route: str = route) -> None:
            # A fresh evaluator each time: prepare builds only lines not yet cached.
            ev = GraspEvaluator(
                gp,
                list(plans),
                center_of_mass=mp.center_of_mass,
                torque_scale=mp.torque_scale,
                line_points=LINE_POINTS,
                setup=route,
            )
            ev.prepare(arms)

        plan_ms[route] = 1e3 * best_time(prepare, repeats) / plans_count
    peak_gib = None
    if peak:  # a separate, untimed pass: tracing slows numpy's allocations down
        tracemalloc.start()
        try:
            gp = GPIS.from_params(params).fit(obs)
            mass_properties(gp)
            GraspEvaluator(
                gp,
                list(plans),
                center_of_mass=mp.center_of_mass,
                torque_scale=mp.torque_scale,
                line_points=LINE_POINTS,
            ).prepare(arms)
            peak_gib = tracemalloc.get_traced_memory()[1] / 1024**3
        finally:
            tracemalloc.stop()
    return Row(
        obj,
        n,
        obs.training_set()[0].shape[0],
        optimise_s,
        fit_s,
        basis,
        condition_s,
        mass_s,
        plan_ms,
        peak_gib,
    )


def _ratio(d: dict[str, float]) -> str:
    if "exact" in d and "lowrank" in d and d["lowrank"] > 0:
        return f"{d['exact'] / d['lowrank']:.1f}×"
    return "–"


def _pair(d: dict[str, float], scale: float, fmt: str) -> str:
    return " / ".join(format(scale * d[r], fmt) if r in d else "–" for r in ROUTES)


def markdown(rows: list[Row]) -> str:
    peak = any(r.peak_gib is not None for r in rows)
    lines = [
        "| object | n×n | N observed | M (lowrank) | likelihood fit (ms) | whole fit (ms) "
        "| conditioning (ms) lowrank / exact | × | COM + ρ (ms) lowrank / exact | × "
        "| set-up per plan (ms) lowrank / exact | × |" + (" peak, lowrank (GiB) |" if peak else ""),
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|" + ("---:|" if peak else ""),
    ]
    for r in rows:
        lines.append(
            f"| {r.obj} | {r.n}×{r.n} | {r.train:,} | {r.basis.get('lowrank', 0):,} "
            f"| {1e3 * r.optimise_s:.0f} | {1e3 * r.fit_s:.0f} "
            f"| {_pair(r.condition_s, 1e3, '.0f')} | {_ratio(r.condition_s)} "
            f"| {_pair(r.mass_s, 1e3, '.0f')} | {_ratio(r.mass_s)} "
            f"| {_pair(r.plan_ms, 1.0, '.2f')} | {_ratio(r.plan_ms)} |"
            + (
                f" {r.peak_gib:.2f} |"
                if peak and r.peak_gib is not None
                else " – |"
                if peak
                else ""
            )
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
        for route, marker in (("lowrank", "o"), ("exact", "x")):
            timed = [r for r in rs if route in r.plan_ms]
            if not timed:
                continue
            ax.plot(
                [r.n for r in timed],
                [r.plan_ms[route] for r in timed],
                ls,
                marker=marker,
                color="tab:blue" if route == "lowrank" else "tab:gray",
                label=f"set-up per plan, {route} ({obj})",
            )
        ax.plot(
            ns,
            [1e3 * r.optimise_s for r in rs],
            ls,
            marker="s",
            color="tab:red",
            label=f"likelihood fit, once ({obj})",
        )
        ax.plot(
            ns,
            [1e3 * r.condition_s.get("lowrank", np.nan) for r in rs],
            ls,
            marker="^",
            color="tab:orange",
            label=f"conditioning lowrank, once ({obj})",
        )
        ax.plot(
            ns,
            [1e3 * r.mass_s.get("lowrank", np.nan) for r in rs],
            ls,
            marker="v",
            color="tab:green",
            label=f"COM + ρ lowrank, once ({obj})",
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
    ax.legend(fontsize=6, ncol=1 if len(objects) == 1 else 2)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", default="16,25,32,48,64", help="grid sizes n, comma-separated")
    ap.add_argument(
        "--routes",
        default="lowrank,exact",
        help="set-up routes timed (exact is skipped above --exact-max n)",
    )
    ap.add_argument("--exact-max", type=int, default=64, help="largest n timed on the exact route")
    ap.add_argument("--objects", default="tape_roll,loofa", help="bundled objects")
    ap.add_argument("--plans", type=int, default=50, help="grasp plans prepared per size")
    ap.add_argument("--repeats", type=int, default=3, help="best of this many runs")
    ap.add_argument("--quick", action="store_true", help="sizes 16,25; 10 plans; 1 repeat")
    ap.add_argument(
        "--peak",
        action="store_true",
        help="also trace the peak memory of conditioning + COM + prepare (lowrank)",
    )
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
            routes = tuple(r for r in args.routes.split(",") if r != "exact" or n <= args.exact_max)
            rows.append(bench(obj, n, args.plans, args.repeats, routes, args.peak))
            print(markdown(rows[-1:]).splitlines()[-1], file=sys.stderr, flush=True)
            print(f"  {obj} {n}×{n} done (load {load()})", file=sys.stderr, flush=True)
    report = (
        f"{run.header()}\n\nCommand: `{command_line(__file__, argv)}`; "
        f"{args.plans} plans of 2 lines, L = {LINE_POINTS}, best of {args.repeats}; "
        f"× = exact / lowrank in the same run.\n\n"
        f"{markdown(rows)}\n"
    )
    write_results(args.out, report, lambda path: plot(rows, path))
    return 0


if __name__ == "__main__":
    sys.exit(main())
