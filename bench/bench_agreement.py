"""Expected quality from shape sampling vs grasp sampling (paper: RMS 0.004).

Run from the repository root::

    .venv/bin/python bench/bench_agreement.py            # full size
    .venv/bin/python bench/bench_agreement.py --quick    # a few seconds

For each bundled object (n×n grid, default 25×25) the GPIS is fitted once and
``--plans`` random two-finger grasp plans are drawn. ``E[Q]`` of each plan is
estimated twice with ``--samples`` draws each:

* **grasp route** — ``GraspEvaluator.pull`` (the exact line-of-action
  distribution p(g | Γ), SPEC §3);
* **shape route** — ``shape_route_quality`` (whole fields from the joint grid
  posterior, lines marched with bilinear interpolation, normals from central
  differences; SPEC §7). Each sampled field is shared by all plans.

Reported per object: the mean (grasp − shape), the RMS and the largest
absolute difference of the two estimates over plans, and the Monte-Carlo
standard error of each plan's difference,
``se_i = sqrt(var_grasp/S + var_shape/S)`` (the routes draw independently).
``RMS of se`` is the RMS the difference would have from MC noise alone;
``χ²/G = mean((d_i/se_i)²)`` is ≈ 1 when the two routes agree up to noise and
larger when a systematic difference (the shape route's grid discretisation)
shows through. Writes a markdown table to stdout and
``bench/results/agreement.md`` and a scatter plot to
``bench/results/agreement.png``.
"""

from __future__ import annotations

import os

# One BLAS thread, set before numpy loads: the machine's cores are shared.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import argparse
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np
from benchlib import RunInfo, command_line, load, write_results

from graspbandit.api.grasps import random_grasps
from graspbandit.workers.evaluator import GraspEvaluator
from graspbandit.workers.gpis import GPIS
from graspbandit.workers.mass import mass_properties
from graspbandit.workers.objects import make_object
from graspbandit.workers.shape_sampling import field_distribution, shape_route_quality

SEED = 20150824
PAPER_RMS = 0.004


# -------------------------------------------------------------- benchmark
@dataclass(frozen=True)
class Result:
    obj: str
    n: int
    samples: int
    grasp: np.ndarray  # (G,) E[Q] estimates, grasp route
    shape: np.ndarray  # (G,) E[Q] estimates, shape route
    se: np.ndarray  # (G,) MC standard error of grasp - shape
    grasp_s: float
    shape_s: float

    @property
    def diff(self) -> np.ndarray:
        return self.grasp - self.shape

    @property
    def rms(self) -> float:
        return float(np.sqrt(np.mean(self.diff**2)))

    @property
    def rms_se(self) -> float:
        return float(np.sqrt(np.mean(self.se**2)))

    @property
    def chi2(self) -> float:
        ok = self.se > 0
        return float(np.mean((self.diff[ok] / self.se[ok]) ** 2)) if ok.any() else float("nan")

    @property
    def excess_rms(self) -> float:
        """RMS left once the MC noise is taken out, ``sqrt(max(RMS² - RMS(se)², 0))``."""
        return float(np.sqrt(max(self.rms**2 - self.rms_se**2, 0.0)))


def grasp_route(
    ev: GraspEvaluator, samples: int, rng: np.random.Generator, chunk: int
) -> tuple[np.ndarray, np.ndarray]:
    """Mean and variance of each arm's reward over ``samples`` pulls."""
    arms = np.arange(ev.num_arms)
    total = np.zeros(arms.size)
    total_sq = np.zeros(arms.size)
    done = 0
    while done < samples:
        step = min(chunk, samples - done)
        q = np.stack(ev.pull(arms, np.full(arms.size, step), rng))  # (G, step)
        total += q.sum(axis=1)
        total_sq += (q**2).sum(axis=1)
        done += step
    mean = total / samples
    return mean, np.maximum(total_sq / samples - mean**2, 0.0) * samples / (samples - 1)


def bench(obj: str, n: int, plans_count: int, samples: int, seed: int) -> Result:
    gp = GPIS(seed=0).fit(make_object(obj, n).observations)
    mp = mass_properties(gp)
    grasp_rng, shape_rng, plan_rng = (
        np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(3)
    )
    plans = random_grasps(mp.center_of_mass, mp.torque_scale, plans_count, plan_rng)
    ev = GraspEvaluator(
        gp, list(plans), center_of_mass=mp.center_of_mass, torque_scale=mp.torque_scale
    )
    start = time.perf_counter()
    ev.prepare(np.arange(plans_count))
    g_mean, g_var = grasp_route(ev, samples, grasp_rng, chunk=500)
    grasp_s = time.perf_counter() - start
    start = time.perf_counter()
    q = shape_route_quality(
        gp,
        plans,
        samples,
        shape_rng,
        center_of_mass=mp.center_of_mass,
        torque_scale=mp.torque_scale,
        friction=ev.friction,
        field=field_distribution(gp),
    )  # (S, G)
    shape_s = time.perf_counter() - start
    se = np.sqrt(g_var / samples + q.var(axis=0, ddof=1) / samples)
    return Result(obj, n, samples, g_mean, q.mean(axis=0), se, grasp_s, shape_s)


def markdown(results: list[Result]) -> str:
    lines = [
        "| object | grid | plans | samples / route | mean E[Q] | mean diff | RMS diff "
        "| max abs diff | RMS of MC se | χ²/G | RMS beyond MC noise | max abs(d)/se "
        "| grasp route (s) | shape route (s) |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in results:
        ok = r.se > 0
        zmax = float(np.max(np.abs(r.diff[ok]) / r.se[ok])) if ok.any() else float("nan")
        lines.append(
            f"| {r.obj} | {r.n}×{r.n} | {r.grasp.size} | {r.samples:,} "
            f"| {r.grasp.mean():.4f} | {r.diff.mean():+.4f} | {r.rms:.4f} "
            f"| {np.abs(r.diff).max():.4f} "
            f"| {r.rms_se:.4f} | {r.chi2:.2f} | {r.excess_rms:.4f} | {zmax:.1f} "
            f"| {r.grasp_s:.1f} | {r.shape_s:.1f} |"
        )
    return "\n".join(lines)


def plot(results: list[Result], path: Path) -> None:
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.2))
    ax = axes[0]
    hi = max(max(r.grasp.max(), r.shape.max()) for r in results) * 1.05 + 1e-3
    for r in results:
        ax.errorbar(
            r.grasp,
            r.shape,
            xerr=r.se / np.sqrt(2),
            yerr=r.se / np.sqrt(2),
            fmt="o",
            ms=3,
            elinewidth=0.6,
            alpha=0.8,
            label=f"{r.obj} (RMS {r.rms:.4f})",
        )
    ax.plot([0, hi], [0, hi], "k-", lw=0.7)
    ax.set_xlim(0, hi)
    ax.set_ylim(0, hi)
    ax.set_aspect("equal")
    ax.set_xlabel("E[Q], grasp route")
    ax.set_ylabel("E[Q], shape route")
    ax.set_title("Per-plan expected quality")
    ax.legend(fontsize=7)
    ax = axes[1]
    edges = np.linspace(-6.0, 6.0, 25)
    width = edges[1] - edges[0]
    for r in results:
        ok = r.se > 0
        z = np.clip(r.diff[ok] / r.se[ok], edges[0] + 1e-9, edges[-1] - 1e-9)
        ax.hist(z, bins=edges, histtype="step", lw=1.2, label=f"{r.obj} (χ²/G {r.chi2:.2f})")
    x = np.linspace(edges[0], edges[-1], 300)
    per_object = np.mean([int((r.se > 0).sum()) for r in results])
    ax.plot(
        x,
        per_object * width * np.exp(-(x**2) / 2) / np.sqrt(2 * np.pi),
        "k--",
        lw=0.8,
        label="N(0, 1): MC noise only",
    )
    ax.set_xlabel("(grasp − shape) / MC standard error (beyond ±6: in the end bins)")
    ax.set_ylabel("plans")
    ax.set_title("Differences in units of MC noise")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--objects", default="tape_roll,loofa,measuring_cup,stapler")
    ap.add_argument("--n", type=int, default=25, help="grid size n (n×n)")
    ap.add_argument("--plans", type=int, default=60)
    ap.add_argument("--samples", type=int, default=5000, help="samples per plan and route")
    ap.add_argument("--seed", type=int, default=SEED)
    ap.add_argument("--quick", action="store_true", help="2 objects, 20 plans, 500 samples")
    ap.add_argument("--out", default="agreement", help="results name (bench/results/<out>.md)")
    args = ap.parse_args(argv)
    if args.quick:
        args.objects, args.plans, args.samples = "tape_roll,loofa", 20, 500
    run = RunInfo.start()
    results = []
    for obj in args.objects.split(","):
        results.append(bench(obj, args.n, args.plans, args.samples, args.seed))
        print(f"  {obj} done (load {load()})", file=sys.stderr, flush=True)
    all_d = np.concatenate([r.diff for r in results])
    all_se = np.concatenate([r.se for r in results])
    summary = (
        f"All {all_d.size} plans: RMS diff {np.sqrt(np.mean(all_d**2)):.4f}, "
        f"max abs diff {np.abs(all_d).max():.4f}, RMS of MC se "
        f"{np.sqrt(np.mean(all_se**2)):.4f} (paper: RMS {PAPER_RMS})."
    )
    report = (
        f"{run.header(timings=False)}\n\nCommand: `{command_line(__file__, argv)}`; "
        f"seed {args.seed}; friction 0.5, L = 50; each sampled field shared by all plans.\n\n"
        f"{markdown(results)}\n\n{summary}\n"
    )
    write_results(args.out, report, lambda path: plot(results, path))
    return 0


if __name__ == "__main__":
    sys.exit(main())
