"""Reward tables for the best-arm benchmark (paper Fig. 8): one per bundled object.

Run from the repository root (about a minute per object on one core)::

    nice .venv/bin/python bench/make_reward_tables.py [--objects a,b] [--plans 1000] \
        [--samples 5000] [--out bench/data]

For each object: fit the GPIS to the object's simulated (noisy, occluded)
observations, draw ``--plans`` random two-finger grasp plans around its expected
centre of mass (:func:`graspbandit.api.grasps.random_grasps`, radius
= torque scale), and draw ``--samples`` independent Ferrari–Canny qualities of
every plan with :class:`graspbandit.workers.evaluator.GraspEvaluator`. Writes
``<out>/<object>.npz`` with

``samples``  float32 (G, S)
    the qualities; their row means are the ground truth E[Q] of the benchmark,
``plans``  float64 (G, 2, 2, 2)
    the grasp plans,
``reward_bound``  float64 ()
    ``sqrt(1 + mu²)``,
``meta``  str ()
    JSON: object, seeds, friction, line points, fitted GPIS, timings, versions.

Seeds are fixed per object (``SeedSequence([seed, crc32(name)])``), so a table is
reproducible from its metadata. ``--sample-seed`` reseeds the qualities alone
(``SeedSequence([sample_seed, crc32(name), 1])``): the same object, GPIS and plans
with independent samples, e.g. a ground-truth table for Fig. 8 (issue #16)::

    nice .venv/bin/python bench/make_reward_tables.py --objects measuring_cup \
        --samples 20000 --sample-seed 1 --suffix .truth

An object named ``gen<i>`` is not from the library but generated object ``i``
of the robot benchmark's families (:mod:`graspbandit.workers.objects.families`:
``family_of(i)``, object seed from ``SeedSequence([seed, i])``), e.g. 300 plans
of four generated objects for the fixed-confidence table (issue #16)::

    nice .venv/bin/python bench/make_reward_tables.py --objects gen0,gen1,gen2,gen3 --plans 300
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import json
import logging
import platform
import subprocess
import sys
import time
import zlib
from pathlib import Path

import numpy as np

from graspbandit.api.grasps import random_grasps
from graspbandit.workers.evaluator import GraspEvaluator, validate_plans
from graspbandit.workers.gpis import GPIS
from graspbandit.workers.mass import mass_properties
from graspbandit.workers.objects import make_object
from graspbandit.workers.objects.families import family_of, make_family_object
from graspbandit.workers.objects.library import BundledObject

DEFAULT_OBJECTS = ("measuring_cup", "water_bottle", "stapler", "tape_roll")
DATA = Path(__file__).resolve().parent / "data"
log = logging.getLogger("make_reward_tables")


def _commit() -> str:
    try:
        return subprocess.run(
            ["git", "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            check=True,
            cwd=Path(__file__).parent,
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def _make_object(name: str, grid: int, seed: int) -> BundledObject:
    """A bundled object, or ``gen<i>``: generated object ``i`` (module docstring)."""
    if name.startswith("gen") and name[3:].isdigit():
        i = int(name[3:])
        obj_seed = int(np.random.SeedSequence([seed, i]).generate_state(1)[0])
        return make_family_object(family_of(i), obj_seed, grid)
    return make_object(name, n=grid, seed=seed)


def make_table(
    name: str,
    *,
    plans: int,
    samples: int,
    seed: int,
    sample_seed: int | None = None,
    grid: int,
    friction: float,
    line_points: int,
    chunk: int,
) -> dict[str, np.ndarray]:
    """Draw the (plans, samples) reward table of one object; returns the npz fields."""
    ss = np.random.SeedSequence([seed, zlib.crc32(name.encode())])
    plan_ss, sample_ss, gp_ss = ss.spawn(3)
    t0 = time.perf_counter()
    obj = _make_object(name, grid, seed)
    gpis = GPIS(seed=int(gp_ss.generate_state(1)[0])).fit(obj.observations)
    mp = mass_properties(gpis)
    plan_arr = random_grasps(
        mp.center_of_mass, mp.torque_scale, plans, np.random.default_rng(plan_ss)
    )
    ev = GraspEvaluator(gpis, validate_plans(plan_arr), friction=friction, line_points=line_points)
    ev.prepare(np.arange(plans))
    t_setup = time.perf_counter() - t0
    if sample_seed is not None:  # same object and plans, independent qualities
        sample_ss = np.random.SeedSequence([sample_seed, zlib.crc32(name.encode()), 1])
    rng = np.random.default_rng(sample_ss)
    table = np.empty((plans, samples), dtype=np.float32)
    arms = np.arange(plans)
    done = 0
    t1 = time.perf_counter()
    while done < samples:
        step = min(chunk, samples - done)
        rewards = ev.pull(arms, np.full(plans, step), rng)
        table[:, done : done + step] = np.stack(rewards)
        done += step
        log.info("%s: %d/%d samples per plan", name, done, samples)
    t_sample = time.perf_counter() - t1
    means = table.mean(axis=1, dtype=np.float64)
    meta = {
        "object": name,
        "shape": obj.name,
        "plans": plans,
        "samples": samples,
        "seed": seed,
        "sample_seed": sample_seed,
        "grid": grid,
        "friction": friction,
        "line_points": line_points,
        "gp": gpis.params_.to_dict(),
        "center_of_mass": mp.center_of_mass.tolist(),
        "torque_scale": mp.torque_scale,
        "observed_fraction": float(obj.observations.observed.mean()),
        "setup_s": round(t_setup, 2),
        "sampling_s": round(t_sample, 2),
        "best_mean": float(means.max()),
        "zero_fraction": float((table == 0).mean()),
        "commit": _commit(),
        "python": platform.python_version(),
        "numpy": np.__version__,
    }
    return {
        "samples": table,
        "plans": plan_arr,
        "reward_bound": np.float64(ev.reward_bound),
        "meta": np.array(json.dumps(meta)),
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument(
        "--objects", default=",".join(DEFAULT_OBJECTS), help="comma-separated bundled object names"
    )
    p.add_argument("--plans", type=int, default=1000, help="grasp plans (arms) per object")
    p.add_argument("--samples", type=int, default=5000, help="qualities drawn per plan")
    p.add_argument("--seed", type=int, default=20150824, help="seeds the object, GPIS and plans")
    p.add_argument(
        "--sample-seed",
        type=int,
        default=None,
        help="seeds the qualities alone (default: from --seed); a truth table for an "
        "existing one: same --seed, another --sample-seed, e.g. --samples 20000 --suffix .truth",
    )
    p.add_argument("--suffix", default="", help="appended to the object name in the file name")
    p.add_argument("--grid", type=int, default=25, help="workspace grid size n (n×n)")
    p.add_argument("--friction", type=float, default=0.5)
    p.add_argument("--line-points", type=int, default=50)
    p.add_argument("--chunk", type=int, default=250, help="samples per plan per evaluator call")
    p.add_argument("--out", type=Path, default=DATA)
    p.add_argument("--force", action="store_true", help="overwrite existing tables")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s")
    args.out.mkdir(parents=True, exist_ok=True)
    for name in [s.strip() for s in args.objects.split(",") if s.strip()]:
        path = args.out / f"{name}{args.suffix}.npz"
        if path.exists() and not args.force:
            log.info("%s exists; skipping (use --force to redo)", path)
            continue
        fields = make_table(
            name,
            plans=args.plans,
            samples=args.samples,
            seed=args.seed,
            sample_seed=args.sample_seed,
            grid=args.grid,
            friction=args.friction,
            line_points=args.line_points,
            chunk=args.chunk,
        )
        tmp = path.with_suffix(".tmp.npz")
        np.savez(tmp, **fields)
        tmp.replace(path)
        meta = json.loads(str(fields["meta"]))
        log.info(
            "wrote %s: best E[Q] %.4f, zero fraction %.2f, %.0f s",
            path,
            meta["best_mean"],
            meta["zero_fraction"],
            meta["setup_s"] + meta["sampling_s"],
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
