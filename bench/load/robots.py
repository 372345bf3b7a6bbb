"""Capacity on two cores: a fleet of simulated robots ramped until the service saturates.

Run from the repository root (loopback only; every step stops by itself)::

    .venv/bin/python bench/load/robots.py                      # local sampler
    .venv/bin/python bench/load/robots.py --sampler ray        # the Ray pool
    .venv/bin/python bench/load/robots.py --steps 1,2 --step-s 5 --out /tmp/x   # smoke
    .venv/bin/python bench/load/robots.py --cold --sampler ray  # a new object every call

Starts ``graspbandit serve --sampler <s>`` on a free 127.0.0.1 port with a fresh
SQLite store and every ``GRASPBANDIT_*`` limit at its default (32 API keys so
that robots are separate callers: the per-key limit of 8 live jobs is not what
is measured). Each key sends the bundled ``measuring_cup`` 25×25 to
``POST /v1/shapes`` (one fit, cached). Then for each robot count N of
``--steps`` (one step of ``--step-s`` seconds each): N robots loop
``POST /v1/plan`` (``generate: {count: 100}``, ``budget.deadline_s = 0.5``) +
``GET /v1/jobs/{id}``. Per step: plans/s, p50/p99 latency, deadline misses
(latency > 0.5·1.1 + 0.05 s), errors by status, 503s (each must carry
``Retry-After``), client timeouts, samples/s, CPU and RSS of every process.

Capacity is the largest N with 0 errors, 0 rejections and < 1 % misses.
Writes ``load.md``, ``load.png`` and ``load.json`` under ``--out``.

``--cold``: the robot's real call. Every call is a new object from the
generated families (observations inline, ``bench/load/coldcalls.py``) with
100 new grasps and ``deadline_s`` 0.5; no shape is registered first and no
warm-up plan fills the caches (one cold warm-up call per server). The bodies of
each step are made before it starts (``robots × (step_s / 0.5 + 1)`` of them,
each used once; a 503 resends the same body). After the ramp, the answers to
the first ``--truth-per-step`` cases of every step (its first calls) are graded
against the exact-route ground truth (cached in
``bench/results/robot_truth_seed<seed>.json``): samples per plan, simple
regret (mean, p90, % of the best E[Q]) and P(5 %-good) per step. Writes
``load_cold.*``.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import asyncio
import datetime
import json
import math
import platform
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

import coldcalls
import loadlib
import numpy as np
from loadlib import (
    BOUND_S,
    DEADLINE_S,
    RESULTS,
    ColdSource,
    Server,
    metering,
    run_fleet,
    wait_quiet,
)

WARM_CAPACITY = 7.6  # plans/s, warm caches, docs/benchmarks.md (the figure cold calls stand beside)


def capacity(steps: list[dict[str, Any]]) -> dict[str, Any] | None:
    ok = [
        s
        for s in steps
        if s["errors"] == 0
        and s["rejected_503"] == 0
        and s["rejected_429"] == 0
        and s["miss_rate"] < 0.01
    ]
    return max(ok, key=lambda s: s["plans_per_s"]) if ok else None


def run_ramp(
    sampler: str,
    steps: list[int],
    step_s: float,
    workdir: Path,
    env: dict[str, str] | None = None,
    grasp_seed: int | None = 0,
    log: Any = print,
    cold: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """``cold``: ``{"seed", "truth_per_step", "truth_samples", "truth_dir"}`` for cold calls."""
    server = Server(
        workdir / f"load-{sampler}.db", workdir / f"load-{sampler}.log", sampler=sampler, env=env
    )
    out: dict[str, Any] = {"sampler": sampler, "steps": [], "cold": cold is not None}
    answers: list[list[dict[str, Any]]] = []
    start_s = server.start(timeout_s=600.0)  # a local Ray on a loaded host starts slowly
    try:
        out["startup_s"] = start_s
        t = time.monotonic()
        if cold is None:
            shape_id = server.create_shapes()
            out["shape_fit_and_register_s"] = time.monotonic() - t
            # One warm-up plan so the evaluator cache holds the grasp set (a robot
            # re-planning the same candidates), then the ramp.
            asyncio.run(run_fleet(server.url, shape_id, 1, 0.1, grasp_seed=grasp_seed, max_plans=1))
        else:
            shape_id = ""
            warm = coldcalls.make_case(cold["seed"], "warm", 1)
            src = ColdSource([(warm.key, coldcalls.plan_body(warm, DEADLINE_S))])
            asyncio.run(run_fleet(server.url, "", 1, 60.0, max_plans=1, cold=src))
            out["warmup_s"] = time.monotonic() - t
        next_case = 0
        for n in steps:
            src = None
            if cold is not None:
                count = n * (math.ceil(step_s / DEADLINE_S) + 1)
                t = time.process_time()
                bodies = []
                for idx in range(next_case, next_case + count):
                    case = coldcalls.make_case(cold["seed"], "load", idx)
                    bodies.append((case.key, coldcalls.plan_body(case, DEADLINE_S, idx)))
                next_case += count
                src = ColdSource(bodies)
                log(
                    f"[{sampler}] N={n}: {count} cold bodies in {time.process_time() - t:.0f} s CPU"
                )
            m0 = server.samples_total()
            with metering(server.pid, 1.0) as meter:
                res = asyncio.run(
                    run_fleet(server.url, shape_id, n, step_s, grasp_seed=grasp_seed, cold=src)
                )
            answers.append(res.answers)
            m1 = server.samples_total()
            s = res.summary()
            s["server_samples_per_s"] = (m1 - m0) / res.duration_s
            s["procs"] = loadlib.ProcMeter.summary(meter.samples)
            s["loadavg_end"] = os.getloadavg()[0]
            out["steps"].append(s)
            log(
                f"[{sampler}] N={n:3d} plans/s {s['plans_per_s']:6.2f} p50 {s['p50_s']:.3f} "
                f"p99 {s['p99_s']:.3f} miss {s['deadline_misses']}/{s['plans']} "
                f"503 {s['rejected_503']} 429 {s['rejected_429']} err {s['errors']} "
                f"timeouts {s['timeouts']} samples/s {s['samples_per_s']:,.0f} "
                f"load {s['loadavg_end']:.2f}"
            )
            if s["errors"]:
                log(f"  errors: {s['error_examples']}; stopping the ramp")
                break
            if s["rejected_503"] > 5 * max(s["plans"], 1):
                break
    finally:
        server.stop()
    if cold is not None:
        grade_steps(out["steps"], answers, cold, log)
    out["capacity"] = capacity(out["steps"])
    return out


def grade_steps(
    steps: list[dict[str, Any]],
    answers: list[list[dict[str, Any]]],
    cold: dict[str, Any],
    log: Any = print,
) -> None:
    """Grade up to ``truth_per_step`` answers of each step against the ground truth."""
    cache = coldcalls.TruthCache(cold["truth_dir"], cold["seed"], cold["truth_samples"])
    for s, got in zip(steps, answers, strict=False):
        # The answers to the step's first cases (bodies are handed out in order, so
        # these are its first calls): the same cases on every rerun, truths cached.
        index = {int(a["case"].split("/")[1]): a for a in got}
        grades = []
        for idx in sorted(index)[: cold["truth_per_step"]]:
            case = coldcalls.make_case(cold["seed"], "load", idx)
            assert case.key == index[idx]["case"], (case.key, index[idx]["case"])
            grades.append(coldcalls.grade(cache.get(case), index[idx]["best_index"]))
        cache.save()
        s["quality"] = coldcalls.quality_summary(grades)
        samples = np.array([a["samples"] for a in got]) if got else np.zeros(1)
        s["quality"]["samples_per_plan_mean"] = float(samples.mean())
        s["quality"]["zero_sample_share"] = float(np.mean(samples == 0))
        q = s["quality"]
        log(
            f"  N={s['robots']}: graded {q['graded']}, regret mean "
            f"{100 * (q['regret_mean'] or 0):.1f} %, P(5 %-good) {q['p_good']}"
        )
    log(f"ground truth: {cache.hits} cached, {cache.misses} computed in {cache.compute_s:.0f} s")


def fmt_procs(procs: dict[str, dict[str, float]]) -> str:
    parts = []
    for role in sorted(procs, key=lambda r: -procs[r]["cpu_mean"]):
        p = procs[role]
        n = f"×{p['procs']}" if p["procs"] > 1 else ""
        parts.append(f"{role}{n} {p['cpu_mean']:.0f}% / {p['rss_max_mb']:.0f} MiB")
    return "; ".join(parts)


def _cold_md(run: dict[str, Any]) -> list[str]:
    """The answers' quality per step of a cold ramp."""
    lines = [
        "",
        "Quality of the answers (each step's first plans graded against the exact-route "
        "ground truth; regret as % of the best E[Q]):",
        "",
        "| robots | plans | plans/s | misses | samples/plan p50 | samples/plan mean | "
        "0-sample plans | graded | regret mean | regret p90 | P(5 %-good) |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for s in run["steps"]:
        q = s.get("quality") or {}
        rm, rp = q.get("regret_mean"), q.get("regret_p90")
        pg = q.get("p_good")
        lines.append(
            f"| {s['robots']} | {s['plans']} | {s['plans_per_s']:.2f} | "
            f"{s['deadline_misses']} ({100 * s['miss_rate']:.0f} %) | "
            f"{s['samples_per_plan_p50']:,.0f} | {q.get('samples_per_plan_mean', 0):,.0f} | "
            f"{100 * q.get('zero_sample_share', 0):.0f} % | {q.get('graded', 0)} | "
            + ("—" if rm is None else f"{100 * rm:.1f} %")
            + " | "
            + ("—" if rp is None else f"{100 * rp:.1f} %")
            + " | "
            + ("—" if pg is None else f"{pg:.2f} ± {q['p_good_se']:.2f}")
            + " |"
        )
    return lines


def write_md(results: dict[str, Any], path: Path) -> None:
    cold = results.get("cold")
    calls = (
        "Each robot: `POST /v1/plan` with a new generated object inline and 100 new grasps "
        "on every call (cold: nothing cached), then `GET /v1/jobs/{id}`; on 503 it sleeps "
        "`Retry-After` and resends. "
        if cold
        else "Each robot: `POST /v1/plan` (100 generated grasps, one grasp set for the fleet) "
        "then `GET /v1/jobs/{id}`; on 503 it sleeps `Retry-After`. "
    )
    lines = [
        f"# Load test on two cores{' — cold calls' if cold else ''} — {results['date']}",
        "",
        f"Machine: {results['machine']}. Load average before: "
        f"{results['quiet']['loadavg'][0]:.2f} "
        f"({'quiet' if results['quiet']['quiet'] else 'NOT quiet: measured under load'}; "
        f"waited {results['quiet']['waited_s']:.0f} s). Step length {results['step_s']} s. "
        f"Deadline 0.5 s, bound {BOUND_S:.2f} s (a miss is a call slower than that). "
        + calls
        + "`GRASPBANDIT_*` limits at their defaults."
        + (
            f" Commit {results.get('commit')}; seed {cold['seed']}; ground truth "
            f"{cold['truth_samples']:,} exact-route pulls per arm."
            if cold
            else ""
        ),
        "",
    ]
    for run in results["runs"]:
        cap = run["capacity"]
        lines += [
            f"## sampler = {run['sampler']}",
            "",
            f"Start-up to `/readyz` 200: {run['startup_s']:.1f} s. Capacity: "
            + (
                f"**{cap['robots']} robots, {cap['plans_per_s']:.2f} plans/s** "
                f"(p50 {cap['p50_s']:.3f} s, p99 {cap['p99_s']:.3f} s, "
                f"{cap['deadline_misses']}/{cap['plans']} misses, 0 errors)"
                if cap
                else "none of the steps met the criteria"
            )
            + (f" (warm caches: {WARM_CAPACITY} plans/s)." if cold else "."),
            "",
            "| robots | plans | plans/s | p50 (s) | p99 (s) | max (s) | misses | 503 "
            "(all with Retry-After) | 429 | errors | timeouts | samples/s | "
            "load avg | CPU % of one core / max RSS per process role |",
            "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|",
        ]
        for s in run["steps"]:
            ra = "yes" if s["retry_after_missing"] == 0 else f"{s['retry_after_missing']} without"
            lines.append(
                f"| {s['robots']} | {s['plans']} | {s['plans_per_s']:.2f} | {s['p50_s']:.3f} | "
                f"{s['p99_s']:.3f} | {s['max_s']:.3f} | {s['deadline_misses']} "
                f"({100 * s['miss_rate']:.1f} %) | {s['rejected_503']} ({ra}) | "
                f"{s['rejected_429']} | {s['errors']} | {s['timeouts']} | "
                f"{s['samples_per_s']:,.0f} | {s['loadavg_end']:.2f} | "
                f"{fmt_procs(s['procs'])} |"
            )
        if run.get("cold"):
            lines += _cold_md(run)
        lines.append("")
    path.write_text("\n".join(lines))


def plot(results: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cold = bool(results.get("cold"))
    fig, axes = plt.subplots(1, 3 if cold else 2, figsize=(16 if cold else 11, 4))
    a, b = axes[0], axes[1]
    for run in results["runs"]:
        n = [s["robots"] for s in run["steps"]]
        a.plot(n, [s["plans_per_s"] for s in run["steps"]], "o-", label=run["sampler"])
        b.plot(n, [s["p50_s"] for s in run["steps"]], "o-", label=f"{run['sampler']} p50")
        b.plot(n, [s["p99_s"] for s in run["steps"]], "s--", label=f"{run['sampler']} p99")
        if run["capacity"]:
            a.axvline(run["capacity"]["robots"], ls=":", color="grey")
    b.axhline(BOUND_S, color="red", lw=0.8, label="deadline bound")
    if cold:
        c = axes[2]
        for run in results["runs"]:
            steps = [s for s in run["steps"] if (s.get("quality") or {}).get("graded")]
            n = [s["robots"] for s in steps]
            c.plot(
                n,
                [100 * s["quality"]["regret_mean"] for s in steps],
                "o-",
                label=f"{run['sampler']} mean regret (%)",
            )
            c.plot(
                n,
                [100 * s["quality"]["p_good"] for s in steps],
                "s--",
                label=f"{run['sampler']} P(5 %-good) (%)",
            )
        c.set_ylabel("answer quality (%)")
        a.axhline(WARM_CAPACITY, color="grey", lw=0.8, ls="--", label="warm capacity")
    for ax in axes:
        ax.set_xscale("log", base=2)
        ax.set_xlabel("robots")
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
    a.set_ylabel("served plans / s")
    b.set_ylabel("POST /v1/plan latency (s)")
    b.set_yscale("log")
    fig.suptitle(
        "graspbandit on 2 cores: 100 grasps, deadline 0.5 s"
        + (", a new object on every call" if cold else "")
    )
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def _commit() -> str:
    import subprocess

    try:
        return subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=True
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sampler", default="local", help="local, ray or local,ray")
    ap.add_argument("--steps", default=None, help="robot counts (1,...,96; cold 1,2,4,8)")
    ap.add_argument("--step-s", type=float, default=None, help="seconds per step (30; cold 20)")
    ap.add_argument("--cold", action="store_true", help="a new object on every call")
    ap.add_argument("--seed", type=int, default=0, help="cold: seed of the objects")
    ap.add_argument("--truth-per-step", type=int, default=10, help="cold: answers graded")
    ap.add_argument("--truth-samples", type=int, default=coldcalls.TRUTH_SAMPLES)
    ap.add_argument("--out", default=str(RESULTS))
    ap.add_argument("--no-wait", action="store_true", help="do not wait for a quiet machine")
    ap.add_argument(
        "--max-wait-s",
        type=float,
        default=1200.0,
        help="longest wait for a quiet machine (load average < 1)",
    )
    ap.add_argument(
        "--grasp-set-per-robot",
        action="store_true",
        help="each robot its own grasp set (evaluator cache misses)",
    )
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if args.steps is None:
        args.steps = "1,2,4,8" if args.cold else "1,2,4,8,16,32,64,96"
    if args.step_s is None:
        args.step_s = 20.0 if args.cold else 30.0
    steps = [int(s) for s in args.steps.split(",")]
    stem = "load_cold" if args.cold else "load"
    cold = (
        {
            "seed": args.seed,
            "truth_per_step": args.truth_per_step,
            "truth_samples": args.truth_samples,
            "truth_dir": str(out),
        }
        if args.cold
        else None
    )
    quiet = (
        {"quiet": False, "loadavg": os.getloadavg(), "waited_s": 0.0}
        if args.no_wait
        else wait_quiet(max_s=args.max_wait_s)
    )
    results: dict[str, Any] = {
        "date": datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC"),
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
        f"Python {platform.python_version()}",
        "quiet": quiet,
        "step_s": args.step_s,
        "cold": cold,
        "commit": _commit(),
        "runs": [],
    }
    with tempfile.TemporaryDirectory(prefix="gbload-") as tmp:
        for sampler in args.sampler.split(","):
            results["runs"].append(
                run_ramp(
                    sampler,
                    steps,
                    args.step_s,
                    Path(tmp),
                    grasp_seed=None if args.grasp_set_per_robot else 0,
                    cold=cold,
                )
            )
            (out / f"{stem}.json").write_text(json.dumps(results, indent=1))
    results["loadavg_after"] = os.getloadavg()
    (out / f"{stem}.json").write_text(json.dumps(results, indent=1))
    write_md(results, out / f"{stem}.md")
    plot(results, out / f"{stem}.png")
    print((out / f"{stem}.md").read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
