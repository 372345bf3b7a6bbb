"""The robot benchmark's cases run in process: where a plan's answer quality comes from.

Run from the repository root::

    .venv/bin/python bench/robot_inprocess.py --backend ray --calls 10            # moonshot
    .venv/bin/python bench/robot_inprocess.py --backend local --fit cut            # fits cut short
    .venv/bin/python bench/robot_inprocess.py --stream d0.5 --grasps 100 --deadline 0.5

Each case of ``bench/bench_robot.py`` (same seed, stream and index: the same
object, plans and cached ground truth) is fitted in process, as the service fits
it (``--fit full``) or cut to the fit's fixed stages (``--fit cut``: what a
budget of 0 gives), and run by the service's own coordinator, policy and
backend (``LocalBackend`` or ``RayBackend`` with the default settings: batch
sizes, in-flight limit, the nominal set-up order, the set-up overlapping the
sampling) for ``--deadline`` seconds of sampling. Per case it prints the
samples, the arms built (available) and pulled by the deadline, the most pulls
on one arm, the recommendation's pulls and nominal rank, the nominal rank of
the first 5 %-good arm and the regret against the ground truth; then P(5 %-good).
No HTTP, no parse: it separates the fit and the sampler from the request path.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import asyncio
import json
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent / "load"))

from coldcalls import TruthCache, make_case

from graspbandit.service import admission
from graspbandit.service.backends import LocalBackend, RayBackend
from graspbandit.service.coordinator import Coordinator, JobConfig, make_job_policy
from graspbandit.service.policies import DEFAULT_POLICY
from graspbandit.service.settings import Settings
from graspbandit.service.shapes import FIT_SEED
from graspbandit.workers.evaluator import GraspEvaluator
from graspbandit.workers.gpis import GPIS
from graspbandit.workers.mass import mass_properties
from graspbandit.workers.nominal import nominal_order_of

RESULTS = Path(__file__).resolve().parent / "results"


async def run(args: argparse.Namespace) -> list[dict[str, Any]]:
    st = Settings(db=str(Path(tempfile.mkdtemp()) / "db.sqlite"), sampler=args.backend)
    backend = LocalBackend(st) if args.backend == "local" else RayBackend(st)
    await backend.start()
    cache = TruthCache(RESULTS, args.seed)
    rows = []
    try:
        for i in range(args.calls):
            case = make_case(args.seed, args.stream, i, args.grasps, args.grid)
            truth = cache.get(case)
            gpis = GPIS(seed=FIT_SEED).fit(
                case.observations, time_budget_s=0.0 if args.fit == "cut" else None
            )
            mp = mass_properties(gpis)
            ev = GraspEvaluator(
                gpis,
                [np.asarray(p) for p in case.plans],
                center_of_mass=mp.center_of_mass,
                torque_scale=mp.torque_scale,
            )
            order = tuple(nominal_order_of(ev).tolist())
            sampler = backend.sampler(ev, job_id=f"case{i}", deadline_s=args.deadline)
            local = args.backend == "local"
            config = JobConfig(
                seed=i,
                deadline_s=args.deadline,
                batch_size=st.batch_size if local else st.pool_batch_size,
                max_batch_size=admission.max_batch_size(st, args.backend, args.deadline),
                max_in_flight=st.max_in_flight,
                overlap_setup=True,
                setup_order=order,
            )
            policy = make_job_policy(DEFAULT_POLICY, sampler, config)
            coord = Coordinator(policy, sampler, config)
            final = await coord.run()
            backend.release(sampler)
            p = coord.policy
            built = coord.setup.available
            good = np.flatnonzero(truth.eq >= 0.95 * truth.best)
            arm = final.recommendation.arm
            row = {
                "case": case.key,
                "samples": final.samples,
                "available": int(p.pulls_.size if built is None else built.sum()),
                "pulled": int(np.count_nonzero(p.pulls_)),
                "max_pulls": int(p.pulls_.max()),
                "rec_pulls": final.recommendation.pulls,
                "rec_nominal_rank": order.index(arm),
                "first_good_nominal_rank": min(order.index(int(a)) for a in good),
                "cut_short": bool(gpis.fit_report_ and gpis.fit_report_.cut_short),
                "regret_rel": float(1 - truth.eq[arm] / truth.best),
                "good": bool(truth.eq[arm] >= 0.95 * truth.best),
            }
            print(json.dumps(row), flush=True)
            rows.append(row)
        cache.save()
    finally:
        await backend.close()
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--backend", choices=["local", "ray"], default="local")
    ap.add_argument("--stream", default="moon", help="bench_robot's stream: moon, d0.5, d1")
    ap.add_argument("--grasps", type=int, default=1000)
    ap.add_argument("--deadline", type=float, default=1.0, help="seconds of sampling")
    ap.add_argument("--calls", type=int, default=10)
    ap.add_argument("--fit", choices=["full", "cut"], default="full")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--grid", type=int, default=25)
    args = ap.parse_args(argv)
    rows = asyncio.run(run(args))

    def med(k: str) -> float:
        return float(np.median([r[k] for r in rows]))

    p = np.mean([r["good"] for r in rows])
    print(
        f"{args.backend} {args.stream} {args.grasps} grasps, fit {args.fit}: P(5%-good) {p:.2f}"
        f" over {len(rows)}; samples p50 {med('samples'):,.0f}, available p50"
        f" {med('available'):.0f}, recommendation's pulls p50 {med('rec_pulls'):.0f},"
        f" regret mean {100 * np.mean([r['regret_rel'] for r in rows]):.1f} %"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
