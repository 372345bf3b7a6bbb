"""HTTP API benchmark: ``POST /v1/plan`` latency and answer quality against ground truth.

Run from the repository root::

    .venv/bin/python bench/bench_api.py            # full: 40 calls per setting
    .venv/bin/python bench/bench_api.py --quick    # 10 calls, smaller ground truth

Starts the real server (``run_server``, uvicorn on a free loopback port, the
local sampler unless ``--sampler ray``) in a subprocess, fits the bundled
``measuring_cup`` (25×25, simulated partial noisy depth camera) through
``POST /v1/shapes``, and measures from the client:

1. **Deadline**: ``POST /v1/plan`` with 100 random two-finger grasps and
   ``budget.deadline_s = 0.5`` (default policy), ``--calls`` times with
   different job seeds. Client wall time per call (p50/p99) against the bound
   ``0.5 · 1.1 + 0.05 s``, samples drawn and the answer's simple regret. Run
   twice: *warm* (the server's evaluator cache holds the grasps' line
   distributions after the first call, as when a robot re-plans the same
   candidates) and *cold* (``GRASPBANDIT_EVALUATOR_CACHE_SIZE=0``: every call
   builds them inside its deadline).
2. **Confidence**: 1000 grasps with ``confidence = {epsilon, delta}`` (the
   server picks its confidence policy) — time to answer, samples, stop reason
   and simple regret (is the certified arm really ε-good?).

Ground truth is ``GraspEvaluator.expected_quality`` with many samples per arm
on the same posterior (``GPIS.from_params`` of the fitted ``gp``), computed
while the server is idle. Writes ``bench/results/api.md``, ``api.png`` and
``api.json``.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import datetime
import json
import platform
import tempfile
import time
from pathlib import Path
from typing import Any

import httpx
import matplotlib
from benchlib import api_server

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np

from graspbandit.api.grasps import random_grasps
from graspbandit.workers.evaluator import GraspEvaluator
from graspbandit.workers.gpis import GPIS
from graspbandit.workers.objects import make_object

RESULTS = Path(__file__).resolve().parent / "results"
REPO = Path(__file__).resolve().parents[1]
OBJECT, N = "measuring_cup", 25
DEADLINE_S = 0.5
BOUND_S = DEADLINE_S * 1.10 + 0.05


def ground_truth(
    gpis: GPIS, plans: np.ndarray, com: np.ndarray, rho: float, samples: int, seed: int
) -> np.ndarray:
    """E[Q] of every plan from ``samples`` independent draws each, shape (G,)."""
    ev = GraspEvaluator(gpis, list(plans), center_of_mass=com, torque_scale=rho)
    return ev.expected_quality(
        np.arange(len(plans)), samples, np.random.default_rng(np.random.SeedSequence(seed))
    )


def plans_body(plans: np.ndarray) -> list[dict[str, Any]]:
    return [{"lines": p.tolist()} for p in plans]


def deadline_runs(
    url: str, shape_id: str, plans: np.ndarray, truth: np.ndarray, calls: int
) -> list[dict[str, Any]]:
    out = []
    with httpx.Client(base_url=url, timeout=60) as c:
        for i in range(calls):
            body = {
                "shape": {"id": shape_id},
                "grasps": plans_body(plans),
                "budget": {"deadline_s": DEADLINE_S},
                "seed": i,
            }
            sent = time.time()
            t0 = time.perf_counter()
            r = c.post("/v1/plan", json=body)
            wall = time.perf_counter() - t0
            got = time.time()
            r.raise_for_status()
            job = r.json()
            rec = job["best"]["index"]
            # Phases from the server's timestamps (same machine, same clock).
            out.append(
                {
                    "wall_s": wall,
                    "elapsed_s": job["elapsed_s"],
                    "accept_s": job["created_at"] - sent,
                    "setup_s": job["finished_at"] - job["started_at"] - job["elapsed_s"],
                    "answer_s": got - job["finished_at"],
                    "samples": job["samples"],
                    "stop_reason": job["stop_reason"],
                    "recommended": rec,
                    "regret": float(truth.max() - truth[rec]),
                    "policy": job["settings"]["policy"],
                }
            )
    return out


def confidence_runs(
    url: str,
    shape_id: str,
    plans: np.ndarray,
    truth: np.ndarray,
    epsilon: float,
    delta: float,
    cap_s: float,
    runs: int,
) -> list[dict[str, Any]]:
    out = []
    with httpx.Client(base_url=url, timeout=cap_s + 120) as c:
        for i in range(runs):
            body = {
                "shape": {"id": shape_id},
                "grasps": plans_body(plans),
                "seed": i,
                "confidence": {"epsilon": epsilon, "delta": delta},
                "budget": {"deadline_s": cap_s},
            }
            t0 = time.perf_counter()
            r = c.post("/v1/plan", json=body)
            wall = time.perf_counter() - t0
            r.raise_for_status()
            job = r.json()
            rec = job["best"]["index"]
            out.append(
                {
                    "wall_s": wall,
                    "elapsed_s": job["elapsed_s"],
                    "samples": job["samples"],
                    "stop_reason": job["stop_reason"],
                    "recommended": rec,
                    "regret": float(truth.max() - truth[rec]),
                    "active": job["active"],
                    "policy": job["settings"]["policy"],
                }
            )
    return out


def pct(values: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(values), q))


def summarise(runs: list[dict[str, Any]]) -> dict[str, Any]:
    wall = [r["wall_s"] for r in runs]
    return {
        "calls": len(runs),
        "p50_s": pct(wall, 50),
        "p99_s": pct(wall, 99),
        "max_s": max(wall),
        "within_bound": sum(w <= BOUND_S for w in wall),
        "samples_p50": pct([r["samples"] for r in runs], 50),
        "accept_p50": pct([r["accept_s"] for r in runs], 50),
        "accept_max": max(r["accept_s"] for r in runs),
        "setup_max": max(r["setup_s"] for r in runs),
        "elapsed_max": max(r["elapsed_s"] for r in runs),
        "answer_max": max(r["answer_s"] for r in runs),
        "regret_mean": float(np.mean([r["regret"] for r in runs])),
        "regret_p50": pct([r["regret"] for r in runs], 50),
        "regret_max": max(r["regret"] for r in runs),
        "zero_regret": sum(r["regret"] == 0.0 for r in runs),
        "stop_reasons": sorted({r["stop_reason"] for r in runs}),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="10 calls, smaller ground truth")
    ap.add_argument("--calls", type=int, default=None, help="plan calls per setting")
    ap.add_argument("--sampler", default="local", choices=["local", "ray"])
    ap.add_argument("--epsilon", type=float, default=0.02)
    ap.add_argument("--delta", type=float, default=0.05)
    ap.add_argument("--confidence-runs", type=int, default=None)
    ap.add_argument("--cap-s", type=float, default=300.0, help="deadline of confidence jobs")
    args = ap.parse_args()
    calls = args.calls or (10 if args.quick else 40)
    conf_runs = (
        args.confidence_runs if args.confidence_runs is not None else (1 if args.quick else 3)
    )
    truth_100, truth_1000 = (5000, 1000) if args.quick else (20000, 4000)
    RESULTS.mkdir(exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix="bench_api_"))
    log = tmp / "server.log"
    obj = make_object(OBJECT, N, seed=0)
    shape_body = {"observations": obj.observations.to_dict()}
    load_before = os.getloadavg()
    base_env = {"GRASPBANDIT_SAMPLER": args.sampler}
    result: dict[str, Any] = {}

    with api_server({**base_env, "GRASPBANDIT_DB": str(tmp / "warm.db")}, log) as url:
        t0 = time.perf_counter()
        r = httpx.post(f"{url}/v1/shapes", json=shape_body, timeout=300)
        r.raise_for_status()
        shape = r.json()
        result["fit_s"] = time.perf_counter() - t0
        gpis = GPIS.from_params(shape["gp"]).fit(obj.observations)
        com, rho = np.asarray(shape["center_of_mass"]), float(shape["torque_scale"])
        plans100 = random_grasps(com, rho, 100, np.random.default_rng(np.random.SeedSequence(1)))
        plans1000 = random_grasps(com, rho, 1000, np.random.default_rng(np.random.SeedSequence(2)))
        t0 = time.perf_counter()
        eq100 = ground_truth(gpis, plans100, com, rho, truth_100, 101)
        eq1000 = (
            ground_truth(gpis, plans1000, com, rho, truth_1000, 102)
            if conf_runs
            else np.zeros(len(plans1000))
        )
        result["truth_s"] = time.perf_counter() - t0
        print(
            f"fit {result['fit_s']:.2f} s; ground truth {result['truth_s']:.1f} s; "
            f"best E[Q] {eq100.max():.4f} (100), {eq1000.max():.4f} (1000)",
            flush=True,
        )
        warm = deadline_runs(url, shape["id"], plans100, eq100, calls)
        print("warm", summarise(warm), flush=True)
        conf = confidence_runs(
            url, shape["id"], plans1000, eq1000, args.epsilon, args.delta, args.cap_s, conf_runs
        )
        print("confidence", conf, flush=True)
    with api_server(
        {
            **base_env,
            "GRASPBANDIT_DB": str(tmp / "cold.db"),
            "GRASPBANDIT_EVALUATOR_CACHE_SIZE": "0",
        },
        log,
    ) as url:
        shape2 = httpx.post(f"{url}/v1/shapes", json=shape_body, timeout=300).json()
        assert shape2["gp"] == shape["gp"], "the fit is deterministic"
        cold = deadline_runs(url, shape2["id"], plans100, eq100, calls)
        print("cold", summarise(cold), flush=True)

    result.update(
        {
            "object": OBJECT,
            "n": N,
            "sampler": args.sampler,
            "deadline_s": DEADLINE_S,
            "bound_s": BOUND_S,
            "truth_samples": {"100": truth_100, "1000": truth_1000},
            "best_eq": {"100": float(eq100.max()), "1000": float(eq1000.max())},
            "warm": {"summary": summarise(warm), "runs": warm},
            "cold": {"summary": summarise(cold), "runs": cold},
            "confidence": {"epsilon": args.epsilon, "delta": args.delta, "runs": conf},
            "machine": {
                "cpus": os.cpu_count(),
                "python": platform.python_version(),
                "load_before": load_before,
                "load_after": os.getloadavg(),
            },
            "date": datetime.date.today().isoformat(),
        }
    )
    name = "api" + ("_ray" if args.sampler == "ray" else "") + ("_quick" if args.quick else "")
    (RESULTS / f"{name}.json").write_text(json.dumps(result, indent=1))
    (RESULTS / f"{name}.md").write_text(report(result))
    figure(result, RESULTS / f"{name}.png")
    print(report(result))
    return 0


def report(res: dict[str, Any]) -> str:
    lines = [
        f"# POST /v1/plan — {res['object']} {res['n']}×{res['n']}, "
        f"{res['sampler']} sampler, {res['date']}",
        "",
        f"GPIS fit through POST /v1/shapes: {res['fit_s']:.2f} s. Ground truth: "
        f"{res['truth_samples']['100']:,} (100 grasps) and "
        + (
            f"{res['truth_samples']['1000']:,} (1000 grasps) samples per arm; best E[Q] "
            f"{res['best_eq']['100']:.4f} and {res['best_eq']['1000']:.4f}. "
            if res["confidence"]["runs"]
            else f"(no 1000-grasp runs) samples per arm; best E[Q] {res['best_eq']['100']:.4f}. "
        )
        + "Load average "
        f"before/after: {res['machine']['load_before'][0]:.2f} / "
        f"{res['machine']['load_after'][0]:.2f} on {res['machine']['cpus']} CPUs.",
        "",
        f"## 100 grasps, deadline_s {res['deadline_s']} (bound {res['bound_s']:.3f} s)",
        "",
        "| setting | calls | p50 (s) | p99 (s) | max (s) | within bound | samples p50 "
        "| regret mean | regret p50 | regret max | regret 0 | stop |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|",
    ]
    for key in ("warm", "cold"):
        s = res[key]["summary"]
        lines.append(
            f"| {key} | {s['calls']} | {s['p50_s']:.3f} | {s['p99_s']:.3f} | "
            f"{s['max_s']:.3f} | {s['within_bound']}/{s['calls']} | "
            f"{s['samples_p50']:,.0f} | {s['regret_mean']:.4f} | "
            f"{s['regret_p50']:.4f} | {s['regret_max']:.4f} | "
            f"{s['zero_regret']}/{s['calls']} | {', '.join(s['stop_reasons'])} |"
        )
    lines += [
        "",
        "Where the time goes (server timestamps): *accept* = request sent → job "
        "stored (parse, validation), *setup* = job start → coordinator start and its "
        "stop → job end (shape, arms, writes), *sampling* = the coordinator's "
        "`elapsed_s`, *answer* = job end → response received.",
        "",
        "| setting | accept p50 (s) | accept max | setup max | sampling max | answer max |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for key in ("warm", "cold"):
        s = res[key]["summary"]
        lines.append(
            f"| {key} | {s['accept_p50']:.3f} | {s['accept_max']:.3f} | "
            f"{s['setup_max']:.3f} | {s['elapsed_max']:.3f} | {s['answer_max']:.3f} |"
        )
    c = res["confidence"]
    lines += [
        "",
        f"## 1000 grasps, confidence epsilon {c['epsilon']}, delta {c['delta']}",
        "",
        "| run | policy | time to answer (s) | samples | stop | active left | regret | ε-good |",
        "|---:|---|---:|---:|---|---:|---:|---|",
    ]
    for i, r in enumerate(c["runs"]):
        lines.append(
            f"| {i} | {r['policy']} | {r['wall_s']:.2f} | {r['samples']:,} | "
            f"{r['stop_reason']} | {r['active']} | {r['regret']:.4f} | "
            f"{'yes' if r['regret'] <= c['epsilon'] else 'no'} |"
        )
    return "\n".join(lines) + "\n"


def figure(res: dict[str, Any], path: Path) -> None:
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8))
    ax = axes[0]
    for key, color in (("warm", "tab:blue"), ("cold", "tab:orange")):
        wall = [r["wall_s"] for r in res[key]["runs"]]
        ax.hist(wall, bins=20, alpha=0.6, color=color, label=key)
    ax.axvline(res["deadline_s"], color="k", ls=":", label="deadline")
    ax.axvline(res["bound_s"], color="r", ls="--", label="deadline·1.1 + 50 ms")
    ax.set_xlabel("POST /v1/plan wall time (s)")
    ax.set_ylabel("calls")
    ax.legend(fontsize=8)
    ax.set_title("100 grasps, deadline 0.5 s", fontsize=9)
    ax = axes[1]
    data = [[r["regret"] for r in res[k]["runs"]] for k in ("warm", "cold")]
    ax.boxplot(data, tick_labels=["warm", "cold"])
    ax.set_ylabel("simple regret (E[Q] units)")
    ax.set_title(f"best E[Q] = {res['best_eq']['100']:.3f}", fontsize=9)
    ax = axes[2]
    runs = res["confidence"]["runs"]
    ax.bar(range(len(runs)), [r["wall_s"] for r in runs], color="tab:green")
    for i, r in enumerate(runs):
        ax.text(
            i,
            r["wall_s"],
            f"{r['stop_reason']}\nregret {r['regret']:.3f}",
            ha="center",
            va="bottom",
            fontsize=7,
        )
    ax.set_xlabel("run (job seed)")
    ax.set_ylabel("time to answer (s)")
    ax.set_title(
        f"1000 grasps, ε = {res['confidence']['epsilon']}, δ = {res['confidence']['delta']}",
        fontsize=9,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    raise SystemExit(main())
