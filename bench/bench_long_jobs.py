"""Long jobs on the service's Ray backend: batch sizing, alone and beside a planning robot.

Run from the repository root::

    .venv/bin/python bench/bench_long_jobs.py          # about 3 minutes on 2 cores

For each ``POOL_MAX_BATCH_SIZE`` (0: fixed 1,024-pull batches, as before long
jobs followed the pool's batch size; 65,536, the default; 262,144) and
``POOL_BATCH_GROWTH`` (0: the first batches are the pool's size already, as
before #15; 0.25, the default: they grow from 1,024 with the samples
completed) starts the
real server with ``GRASPBANDIT_SAMPLER=ray`` (2 actors on this machine), fits
the bundled ``measuring_cup`` (25×25) through ``POST /v1/shapes`` and measures
over HTTP:

1. **Alone**: ``POST /v1/plan`` of one ``uniform`` job on 100 random grasps
   with ``LONG_SAMPLES`` samples and the default (60-s) deadline: samples/s
   (the job's samples over its sampling time) and batches.
2. **Beside a planning robot**: the same long job submitted with
   ``POST /v1/jobs`` (budget large enough to outlast the step), then
   ``PLANS`` sequential 0.5-s plans of another 100 grasps (default policy),
   0.1 s apart: plan wall time, deadline misses and samples per plan, and the
   long job's samples/s over the step. Before it, ``PLANS_ALONE`` plans on an
   idle pool give the plans' own baseline.

Writes ``bench/results/long_jobs.md`` and ``long_jobs.png``.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import httpx
import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np
from bench_api import plans_body
from benchlib import RunInfo, api_server, command_line, write_results

from graspbandit.api.grasps import random_grasps
from graspbandit.workers.objects import make_object

MODES = ((0, 0.0), (65_536, 0.0), (65_536, 0.25), (262_144, 0.25))
"""(POOL_MAX_BATCH_SIZE, POOL_BATCH_GROWTH) of each server."""
LONG_SAMPLES = 1_000_000
PLANS = 16
PLANS_ALONE = 8
DEADLINE_S = 0.5
LATE_S = DEADLINE_S * 1.10 + 0.05


def _plans(c: httpx.Client, body: dict[str, Any], n: int, gap_s: float) -> list[dict[str, float]]:
    out = []
    for i in range(n):
        t0 = time.perf_counter()
        r = c.post("/v1/plan", json=dict(body, seed=i)).json()
        out.append({"wall": time.perf_counter() - t0, "samples": r["samples"]})
        time.sleep(gap_s)
    return out


def _one_mode(mode: tuple[int, float], shape_body: dict[str, Any], tmp: Path) -> dict[str, Any]:
    env = {
        "GRASPBANDIT_SAMPLER": "ray",
        "GRASPBANDIT_POOL_MAX_BATCH_SIZE": str(mode[0]),
        "GRASPBANDIT_POOL_BATCH_GROWTH": str(mode[1]),
        "GRASPBANDIT_DB": str(tmp / f"{mode[0]}_{mode[1]:g}.db"),
    }
    with api_server(env, tmp / "server.log") as url, httpx.Client(base_url=url, timeout=600) as c:
        shape = c.post("/v1/shapes", json=shape_body).json()
        com, rho = np.asarray(shape["center_of_mass"]), float(shape["torque_scale"])
        long_grasps = plans_body(random_grasps(com, rho, 100, np.random.default_rng(1)))
        plan_grasps = plans_body(random_grasps(com, rho, 100, np.random.default_rng(2)))
        long = {"shape": {"id": shape["id"]}, "grasps": long_grasps, "policy": "uniform"}
        plan = {
            "shape": {"id": shape["id"]},
            "grasps": plan_grasps,
            "budget": {"deadline_s": DEADLINE_S},
        }
        c.post("/v1/plan", json=dict(long, budget={"samples": 20_000}))  # arms built, costs known
        _plans(c, plan, 2, 0.0)
        alone = c.post("/v1/plan", json=dict(long, budget={"samples": LONG_SAMPLES})).json()
        plans_alone = _plans(c, plan, PLANS_ALONE, 0.1)
        job = c.post(
            "/v1/jobs", json=dict(long, budget={"samples": 50_000_000, "deadline_s": 120})
        ).json()
        while c.get(f"/v1/jobs/{job['id']}").json()["samples"] == 0:
            time.sleep(0.05)
        before = c.get(f"/v1/jobs/{job['id']}").json()
        beside = _plans(c, plan, PLANS, 0.1)
        after = c.get(f"/v1/jobs/{job['id']}").json()
        c.post(f"/v1/jobs/{job['id']}/cancel")
    return {
        "mode": mode,
        "settings": (alone["settings"]["max_batch_size"], alone["settings"]["batch_growth"]),
        "alone_rate": alone["samples"] / alone["elapsed_s"],
        "alone_batches": alone["batches"],
        "plans_alone": plans_alone,
        "plans_beside": beside,
        "beside_rate": (
            (after["samples"] - before["samples"]) / (after["elapsed_s"] - before["elapsed_s"])
        ),
    }


def _summary(plans: list[dict[str, float]]) -> tuple[float, float, int, float]:
    wall = np.array([p["wall"] for p in plans])
    samples = np.array([p["samples"] for p in plans])
    return (
        float(np.median(wall)),
        float(wall.max()),
        int((wall > LATE_S).sum()),
        float(np.median(samples)),
    )


def main(argv: list[str] | None = None) -> int:
    info = RunInfo.start()
    obj = make_object("measuring_cup", 25, seed=0)
    shape_body = {"observations": obj.observations.to_dict()}
    tmp = Path(tempfile.mkdtemp(prefix="bench_long_"))
    rows = []
    for mode in MODES:
        rows.append(_one_mode(mode, shape_body, tmp))
        print(f"{mode}: alone {rows[-1]['alone_rate']:,.0f}/s", flush=True)
    lines = [
        "# Long jobs on the Ray backend",
        "",
        f"`{command_line(__file__, argv)}`",
        "",
        info.header(timings=False),
        "",
        f"Server with `GRASPBANDIT_SAMPLER=ray` (one actor per core), measuring_cup 25×25. "
        f"*Alone*: one `uniform` job of 100 grasps, {LONG_SAMPLES:,} samples, default "
        f"deadline (60 s). *Beside*: the same job running while a robot makes {PLANS} "
        f"sequential {DEADLINE_S}-s plans of 100 other grasps (default policy, 0.1 s "
        f"apart); *plans alone*: {PLANS_ALONE} such plans on an idle pool. Late: wall time "
        f"over {LATE_S:.2f} s.",
        "",
        "| POOL_MAX_BATCH_SIZE | POOL_BATCH_GROWTH | long job alone (samples/s) | batches | "
        "plans alone: samples (median) | plans beside: samples (median) | plans beside: "
        "wall p50 / max (s) | late | long job beside plans (samples/s) |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        _, _, _, s_alone = _summary(r["plans_alone"])
        p50, pmax, late, s_beside = _summary(r["plans_beside"])
        label = "0 (fixed 1,024)" if r["mode"][0] == 0 else f"{r['mode'][0]:,}"
        lines.append(
            f"| {label} | {r['mode'][1]:g} | {r['alone_rate']:,.0f} | {r['alone_batches']} | "
            f"{s_alone:,.0f} | {s_beside:,.0f} | {p50:.3f} / {pmax:.3f} | "
            f"{late}/{len(r['plans_beside'])} | {r['beside_rate']:,.0f} |"
        )
    base = rows[0]["alone_rate"]
    ramp = rows[2]["alone_rate"] / rows[1]["alone_rate"]
    lines += [
        "",
        "Long job alone against fixed batches: "
        + ", ".join(
            f"{r['mode'][0]:,} (growth {r['mode'][1]:g}): {r['alone_rate'] / base:.1f}×"
            for r in rows[1:]
        )
        + f". Growth 0.25 against none at 65,536: {ramp:.2f}×.",
    ]
    report = "\n".join(lines) + "\n"

    def draw(path: Path) -> None:
        fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(9, 3.6))
        labels = [
            "fixed\n1,024" if r["mode"][0] == 0 else f"{r['mode'][0]:,}\ng {r['mode'][1]:g}"
            for r in rows
        ]
        x = np.arange(len(rows))
        ax1.bar(x - 0.2, [r["alone_rate"] / 1e3 for r in rows], 0.4, label="alone")
        ax1.bar(x + 0.2, [r["beside_rate"] / 1e3 for r in rows], 0.4, label="beside plans")
        ax1.set_xticks(x, labels)
        ax1.set_ylabel("long job, thousand samples / s")
        ax1.set_xlabel("POOL_MAX_BATCH_SIZE")
        ax1.legend(fontsize=8)
        ax2.bar(
            x - 0.2, [_summary(r["plans_alone"])[3] / 1e3 for r in rows], 0.4, label="plans alone"
        )
        ax2.bar(
            x + 0.2,
            [_summary(r["plans_beside"])[3] / 1e3 for r in rows],
            0.4,
            label="plans beside the long job",
        )
        ax2.set_xticks(x, labels)
        ax2.set_ylabel(f"samples per {DEADLINE_S}-s plan, thousands (median)")
        ax2.set_xlabel("POOL_MAX_BATCH_SIZE")
        ax2.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(path, dpi=120)

    write_results("long_jobs", report, draw)
    return 0


if __name__ == "__main__":
    sys.exit(main())
