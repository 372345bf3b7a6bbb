"""The low-rank set-up route's error table against the exact route (SPEC §3 contract).

Run from the repository root::

    .venv/bin/python bench/bench_setup_errors.py            # 25×25 and 64×64
    .venv/bin/python bench/bench_setup_errors.py --sizes 25 # quicker

For each bundled object and grid: the GPIS is fitted once, conditioned on
both routes, and the lines of random two-finger plans about the centre of
mass are compared through ``line_joint_posterior(..., setup=...)``: the
largest ``|Δμ_k| / σ_k`` over values and gradients, and the largest relative
Frobenius error of the value, gradient and value–gradient blocks, over all
lines, with the basis size M and the anchor counts used. The contract's
bounds are 0.01 and 1 %. Writes ``bench/results/setup_errors.md``.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import argparse
import sys

import numpy as np
from benchlib import RunInfo, command_line, write_results

from graspbandit.api.grasps import random_grasps
from graspbandit.workers.anchors import anchor_count
from graspbandit.workers.gpis import GPIS
from graspbandit.workers.lines import discretise_lines, line_joint_posterior
from graspbandit.workers.mass import mass_properties
from graspbandit.workers.objects import OBJECT_NAMES, make_object

L = 50


def row(name: str, n: int, plans: int) -> str:
    obs = make_object(name, n).observations
    params = GPIS(seed=0).fit(obs).params_
    exact = GPIS.from_params(params, setup="exact").fit(obs)
    fast = GPIS.from_params(params).fit(obs)
    mp = mass_properties(exact)
    lines = np.concatenate(
        random_grasps(mp.center_of_mass, mp.torque_scale, plans, np.random.default_rng(7))
    )
    pts = discretise_lines(lines, L)
    me, ce = line_joint_posterior(exact, pts)
    mf, cf = line_joint_posterior(fast, pts, setup="lowrank")
    sd = np.sqrt(np.maximum(np.einsum("nii->ni", ce), 1e-300))
    dmu = np.abs(mf - me) / sd
    out = [f"{dmu[:, :L].max():.1e}", f"{dmu[:, L:].max():.1e}"]
    for r, k in (
        (slice(0, L), slice(0, L)),
        (slice(L, None), slice(L, None)),
        (slice(L, None), slice(0, L)),
    ):
        ref = ce[:, r, k]
        err = np.linalg.norm(cf[:, r, k] - ref, axis=(1, 2)) / np.linalg.norm(ref, axis=(1, 2))
        out.append(f"{err.max():.1e}")
    lengths = np.linalg.norm(lines[:, 1] - lines[:, 0], axis=1) / params.lengthscale
    m = [anchor_count(x, L) for x in lengths]
    return (
        f"| {name} | {n}×{n} | {exact.X_train_.shape[0]:,} | {fast.line_basis().route} "
        f"| {fast.line_basis().size:,} | {min(m)}–{max(m)} | " + " | ".join(out) + " |"
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", default="25,64")
    ap.add_argument("--out", default="setup_errors")
    args = ap.parse_args(argv)
    run = RunInfo.start()
    lines = [
        "| object | n×n | N | basis route | M | anchors m | max Δμ/σ values "
        "| max Δμ/σ gradients | Frobenius values | Frobenius gradients "
        "| Frobenius value–gradient |",
        "|---|---|---:|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for n in [int(s) for s in args.sizes.split(",")]:
        for name in OBJECT_NAMES:
            lines.append(row(name, n, 20 if n <= 32 else 8))
            print(f"  {name} {n} done", file=sys.stderr, flush=True)
    report = (
        f"{run.header()}\n\nCommand: `{command_line(__file__, argv)}`; lines of 20 random "
        f"plans (8 at n > 32), L = {L}. Bounds of the contract: 1e-2 and 1e-2.\n\n"
        + "\n".join(lines)
        + "\n"
    )
    write_results(args.out, report, None)
    return 0


if __name__ == "__main__":
    sys.exit(main())
