"""How the best grasp and its E[Q] move as object pose uncertainty grows (issue #19).

Run from the repository root::

    .venv/bin/python bench/bench_uncertainty.py            # two objects, 30 plans (minutes)
    .venv/bin/python bench/bench_uncertainty.py --quick    # one object, 8 plans

On each of two bundled objects (25×25 grid, L = 50, μ = 0.5) the GPIS is fitted
and ``--plans`` random two-finger plans are drawn once. For each level of pose
uncertainty, translation σ_t ∈ {0, 2, 5, 10} mm (no rotation) and rotation
σ_θ ∈ {0, 2, 5}° (no translation), every plan's E[Q] is estimated with
``--samples`` grasp samples over K = ``--draws`` perturbed copies (the
service's own route: ``GraspEvaluator`` with a ``Perturbation``, the same
copies seed for every level). The best plan is the arg-max of the estimates.

Writes ``bench/results/uncertainty.md`` (the table) and the figure
``docs/img/uncertainty_pose.png``: per object, E[Q] of the best plan at each
level, of the plan that is best without uncertainty, and the best plan's index.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse
import shutil
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np
from benchlib import RunInfo, command_line, now, write_results

from graspbandit.api.grasps import random_grasps
from graspbandit.workers.evaluator import GraspEvaluator
from graspbandit.workers.gpis import GPIS
from graspbandit.workers.mass import mass_properties
from graspbandit.workers.objects import make_object
from graspbandit.workers.uncertainty import Perturbation

SEED = 19
FRICTION = 0.5
TRANSLATIONS_MM = (0.0, 2.0, 5.0, 10.0)
ROTATIONS_DEG = (0.0, 2.0, 5.0)
FIGURE = Path(__file__).resolve().parents[1] / "docs" / "img" / "uncertainty_pose.png"


def levels() -> list[tuple[str, float, float]]:
    """(label, translation_std m, rotation_std rad), the no-uncertainty level first."""
    out = [("none", 0.0, 0.0)]
    out += [(f"σt {t:g} mm", t / 1e3, 0.0) for t in TRANSLATIONS_MM if t > 0]
    out += [(f"σθ {r:g}°", 0.0, np.radians(r)) for r in ROTATIONS_DEG if r > 0]
    return out


def sweep(obj: str, n: int, plans: int, samples: int, draws: int) -> list[dict]:
    gp = GPIS(seed=0).fit(make_object(obj, n).observations)
    mp = mass_properties(gp)
    grasps = list(
        random_grasps(mp.center_of_mass, mp.torque_scale, plans, np.random.default_rng(SEED))
    )
    rows = []
    for label, t_std, r_std in levels():
        perturbation = (
            None
            if t_std == 0 and r_std == 0
            else Perturbation(translation_std=t_std, rotation_std=r_std, draws=draws, seed=SEED)
        )
        ev = GraspEvaluator(
            gp,
            grasps,
            friction=FRICTION,
            center_of_mass=mp.center_of_mass,
            torque_scale=mp.torque_scale,
            perturbation=perturbation,
        )
        start = now()
        eq = ev.expected_quality(np.arange(plans), samples, np.random.default_rng(SEED + 1))
        rows.append(
            {
                "object": obj,
                "level": label,
                "t_mm": t_std * 1e3,
                "r_deg": float(np.degrees(r_std)),
                "eq": eq,
                "best": int(eq.argmax()),
                "seconds": now() - start,
            }
        )
        print(f"  {obj} {label}: best {rows[-1]['best']}", file=sys.stderr, flush=True)
    return rows


def table(rows: list[dict], samples: int) -> str:
    md = [
        "| object | pose uncertainty | best plan | its E[Q] | E[Q] of the plan best without | "
        "rank of that plan | CPU s |",
        "|---|---|---:|---:|---:|---:|---:|",
    ]
    for obj in dict.fromkeys(r["object"] for r in rows):
        mine = [r for r in rows if r["object"] == obj]
        base = mine[0]["best"]
        for r in mine:
            eq = r["eq"]
            rank = int((eq > eq[base]).sum()) + 1
            se = 0.3 / np.sqrt(samples)
            md.append(
                f"| {obj} | {r['level']} | {r['best']} | {eq[r['best']]:.4f} | "
                f"{eq[base]:.4f} | {rank} | {r['seconds']:.1f} |"
            )
    return "\n".join(md) + f"\n\n(Standard error of each E[Q] about {se:.4f} or less.)"


def plot(rows: list[dict], path: Path) -> None:
    objects = list(dict.fromkeys(r["object"] for r in rows))
    fig, axes = plt.subplots(1, len(objects), figsize=(6 * len(objects), 4.2), squeeze=False)
    for ax, obj in zip(axes[0], objects, strict=True):
        mine = [r for r in rows if r["object"] == obj]
        base = mine[0]["best"]
        x = np.arange(len(mine))
        ax.plot(x, [r["eq"][r["best"]] for r in mine], "o-", label="best plan at this level")
        ax.plot(x, [r["eq"][base] for r in mine], "s--", label=f"plan {base} (best without)")
        for xi, r in zip(x, mine, strict=True):
            ax.annotate(
                f"#{r['best']}",
                (xi, r["eq"][r["best"]]),
                textcoords="offset points",
                xytext=(0, 7),
                ha="center",
                fontsize=8,
            )
        ax.set_xticks(x, [r["level"] for r in mine], rotation=30, ha="right")
        ax.axvline(len(TRANSLATIONS_MM) - 0.5, color="0.8", lw=0.8)
        ax.set_ylabel("E[Q]")
        ax.set_title(f"{obj}: best grasp under pose uncertainty")
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--objects", default="tape_roll,measuring_cup")
    ap.add_argument("--n", type=int, default=25)
    ap.add_argument("--plans", type=int, default=30)
    ap.add_argument("--samples", type=int, default=4000, help="grasp samples per plan")
    ap.add_argument("--draws", type=int, default=16, help="K perturbed copies per plan")
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args(argv)
    if args.quick:
        args.objects, args.plans, args.samples = "tape_roll", 8, 1000
    run = RunInfo.start()
    rows = []
    for obj in args.objects.split(","):
        rows += sweep(obj, args.n, args.plans, args.samples, args.draws)
    report = (
        f"{run.header()}\n\nCommand: `{command_line(__file__, argv)}`; {args.n}×{args.n} grid, "
        f"L = 50, μ = {FRICTION}, {args.plans} random two-finger plans per object, "
        f"{args.samples} grasp samples per plan, K = {args.draws} pose copies per plan.\n\n"
        f"{table(rows, args.samples)}\n\nFigure: `docs/img/uncertainty_pose.png`.\n"
    )

    def draw(path: Path) -> None:
        plot(rows, path)
        FIGURE.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(path, FIGURE)

    write_results("uncertainty", report, draw)
    return 0


if __name__ == "__main__":
    sys.exit(main())
