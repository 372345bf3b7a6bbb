"""Capacity on two cores: a fleet of simulated robots ramped until the service saturates.

Run from the repository root (loopback only; every step stops by itself)::

    .venv/bin/python bench/load/robots.py                      # local sampler
    .venv/bin/python bench/load/robots.py --sampler ray        # the Ray pool
    .venv/bin/python bench/load/robots.py --steps 1,2 --step-s 5 --out /tmp/x   # smoke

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
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import asyncio
import datetime
import json
import platform
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

import loadlib
from loadlib import BOUND_S, RESULTS, Server, metering, run_fleet, wait_quiet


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
) -> dict[str, Any]:
    server = Server(
        workdir / f"load-{sampler}.db", workdir / f"load-{sampler}.log", sampler=sampler, env=env
    )
    out: dict[str, Any] = {"sampler": sampler, "steps": []}
    start_s = server.start()
    try:
        out["startup_s"] = start_s
        t = time.monotonic()
        shape_id = server.create_shapes()
        out["shape_fit_and_register_s"] = time.monotonic() - t
        # One warm-up plan so the evaluator cache holds the grasp set (a robot
        # re-planning the same candidates), then the ramp.
        asyncio.run(run_fleet(server.url, shape_id, 1, 0.1, grasp_seed=grasp_seed, max_plans=1))
        for n in steps:
            m0 = server.samples_total()
            with metering(server.pid, 1.0) as meter:
                res = asyncio.run(run_fleet(server.url, shape_id, n, step_s, grasp_seed=grasp_seed))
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
    out["capacity"] = capacity(out["steps"])
    return out


def fmt_procs(procs: dict[str, dict[str, float]]) -> str:
    parts = []
    for role in sorted(procs, key=lambda r: -procs[r]["cpu_mean"]):
        p = procs[role]
        n = f"×{p['procs']}" if p["procs"] > 1 else ""
        parts.append(f"{role}{n} {p['cpu_mean']:.0f}% / {p['rss_max_mb']:.0f} MiB")
    return "; ".join(parts)


def write_md(results: dict[str, Any], path: Path) -> None:
    lines = [
        f"# Load test on two cores — {results['date']}",
        "",
        f"Machine: {results['machine']}. Load average before: "
        f"{results['quiet']['loadavg'][0]:.2f} "
        f"({'quiet' if results['quiet']['quiet'] else 'NOT quiet: measured under load'}; "
        f"waited {results['quiet']['waited_s']:.0f} s). Step length {results['step_s']} s. "
        f"Deadline 0.5 s, bound {BOUND_S:.2f} s (a miss is a call slower than that). "
        "Each robot: `POST /v1/plan` (100 generated grasps, one grasp set for the fleet) "
        "then `GET /v1/jobs/{id}`; on 503 it sleeps `Retry-After`. "
        "`GRASPBANDIT_*` limits at their defaults.",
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
            + ".",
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
        lines.append("")
    path.write_text("\n".join(lines))


def plot(results: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4))
    for run in results["runs"]:
        n = [s["robots"] for s in run["steps"]]
        a.plot(n, [s["plans_per_s"] for s in run["steps"]], "o-", label=run["sampler"])
        b.plot(n, [s["p50_s"] for s in run["steps"]], "o-", label=f"{run['sampler']} p50")
        b.plot(n, [s["p99_s"] for s in run["steps"]], "s--", label=f"{run['sampler']} p99")
        if run["capacity"]:
            a.axvline(run["capacity"]["robots"], ls=":", color="grey")
    b.axhline(BOUND_S, color="red", lw=0.8, label="deadline bound")
    for ax in (a, b):
        ax.set_xscale("log", base=2)
        ax.set_xlabel("robots")
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
    a.set_ylabel("served plans / s")
    b.set_ylabel("POST /v1/plan latency (s)")
    b.set_yscale("log")
    fig.suptitle("graspbandit on 2 cores: 100 grasps, deadline 0.5 s")
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sampler", default="local", help="local, ray or local,ray")
    ap.add_argument("--steps", default="1,2,4,8,16,32,64,96")
    ap.add_argument("--step-s", type=float, default=30.0)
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
    steps = [int(s) for s in args.steps.split(",")]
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
                )
            )
            (out / "load.json").write_text(json.dumps(results, indent=1))
    results["loadavg_after"] = os.getloadavg()
    (out / "load.json").write_text(json.dumps(results, indent=1))
    write_md(results, out / "load.md")
    plot(results, out / "load.png")
    print((out / "load.md").read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
