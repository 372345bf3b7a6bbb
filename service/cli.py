"""The ``graspbandit`` command.

``graspbandit demo`` evaluates a bundled object end to end on embedded
defaults: it fits the GPIS to the simulated observations, generates candidate
grasp plans, ranks them by expected Ferrari–Canny quality and writes a picture.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from pathlib import Path

import numpy as np

__all__ = ["main"]

log = logging.getLogger("graspbandit")


def _progress(done: int, total: int, width: int = 30) -> None:
    filled = int(width * done / max(total, 1))
    sys.stderr.write(f"\r  sampling [{'#' * filled}{'.' * (width - filled)}] {done}/{total}")
    sys.stderr.flush()
    if done >= total:
        sys.stderr.write("\n")


def demo(args: argparse.Namespace) -> int:
    """Fit, sample, rank and draw one bundled object; prints a JSON result."""
    from graspbandit.workers.candidates import random_grasp_plans
    from graspbandit.workers.evaluator import GraspEvaluator
    from graspbandit.workers.gpis import GPIS
    from graspbandit.workers.mass import mass_properties
    from graspbandit.workers.objects import make_object
    from graspbandit.workers.render import render_png

    rng = np.random.default_rng(np.random.SeedSequence(args.seed))
    obj = make_object(args.object, args.n, seed=args.seed)
    t0 = time.perf_counter()
    gpis = GPIS(seed=args.seed).fit(obj.observations)
    mp = mass_properties(gpis)
    t_fit = time.perf_counter() - t0
    print(f"object {obj.name} ({args.n}x{args.n}, {int(obj.observations.observed.sum())} "
          f"observed cells): GPIS fitted in {t_fit:.2f} s")
    plans = random_grasp_plans(mp.center_of_mass, mp.torque_scale, args.grasps, rng)
    ev = GraspEvaluator(gpis, list(plans), center_of_mass=mp.center_of_mass,
                        torque_scale=mp.torque_scale, friction=args.friction)
    arms = np.arange(args.grasps)
    sums = np.zeros(args.grasps)
    sq = np.zeros(args.grasps)
    step = max(1, args.samples // 20)
    done = 0
    t1 = time.perf_counter()
    while done < args.samples:
        k = min(step, args.samples - done)
        q = np.stack(ev.pull(arms, np.full(args.grasps, k), rng))
        sums += q.sum(1)
        sq += (q**2).sum(1)
        done += k
        _progress(done, args.samples)
    t_sample = time.perf_counter() - t1
    mean = sums / done
    se = np.sqrt(np.maximum(sq / done - mean**2, 0) / done)
    order = np.argsort(-mean)
    best = int(order[0])
    result = {
        "object": obj.name,
        "gp": gpis.params_.to_dict(),
        "center_of_mass": mp.center_of_mass.tolist(),
        "torque_scale": mp.torque_scale,
        "samples": int(done * args.grasps),
        "samples_per_s": round(done * args.grasps / t_sample),
        "best": {"index": best, "lines": plans[best].tolist(), "mean": float(mean[best]),
                 "ci": [float(mean[best] - 1.96 * se[best]), float(mean[best] + 1.96 * se[best])]},
        "top": [{"index": int(i), "mean": float(mean[i])} for i in order[:5]],
    }
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    png = out / f"{obj.name}.png"
    png.write_bytes(render_png(gpis, center_of_mass=mp.center_of_mass,
                               grasps=[plans[i] for i in order[:5]],
                               labels=[f"#{i}" for i in order[:5]],
                               observed=obj.observations.observed))
    (out / f"{obj.name}.json").write_text(json.dumps(result, indent=2))
    b = result["best"]
    print(f"{result['samples']:,} grasp samples over {args.grasps} plans in {t_sample:.2f} s "
          f"({result['samples_per_s']:,} /s, line set-up included)")
    print(f"best grasp #{b['index']}: E[Q] = {b['mean']:.4f}  95% CI [{b['ci'][0]:.4f}, "
          f"{b['ci'][1]:.4f}]")
    for j, (a, e) in enumerate(plans[best]):
        print(f"  line {j}: ({a[0]:.4f}, {a[1]:.4f}) -> ({e[0]:.4f}, {e[1]:.4f})")
    print("top 5: " + ", ".join(f"#{t['index']} {t['mean']:.4f}" for t in result["top"]))
    print(f"picture: {png}\nresult:  {out / (obj.name + '.json')}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="graspbandit", description=__doc__.splitlines()[0])
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command", required=True)
    d = sub.add_parser("demo", help="evaluate a bundled object end to end and draw it")
    d.add_argument("--object", default="measuring_cup", help="bundled object or glyph:<char>")
    d.add_argument("--n", type=int, default=25, help="workspace grid size n (n x n cells)")
    d.add_argument("--grasps", type=int, default=100, help="number of candidate grasp plans")
    d.add_argument("--samples", type=int, default=500, help="samples per grasp plan")
    d.add_argument("--friction", type=float, default=0.5)
    d.add_argument("--seed", type=int, default=0)
    d.add_argument("--out", default="out", help="folder for the picture and the JSON result")
    d.set_defaults(func=demo)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    from graspbandit.workers.errors import GraspBanditError

    try:
        return int(args.func(args))
    except GraspBanditError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
