"""The robot benchmark: a new object and new grasps on every call, through a real server.

Run from the repository root::

    .venv/bin/python bench/bench_robot.py            # full run, ~10 min on 2 quiet cores
    .venv/bin/python bench/bench_robot.py --quick    # smoke: 3 calls per cell

For each backend it starts ``graspbandit serve`` as a subprocess on a free
127.0.0.1 port with a fresh SQLite store and every setting at its default:
``ray`` is ``serve`` with no ``--sampler`` (its default, the Ray backend),
``local`` adds ``--sampler local``. One robot (one API key) then makes
sequential ``POST /v1/plan`` calls; every call is a new object from the
generated families (``graspbandit.workers.objects.families``: superellipses,
star polygons, unions of discs, seen through the simulated camera), its
observations inline, plus new grasp plans:

- ``--calls`` calls with 100 grasps at ``deadline_s`` 0.5, and as many other
  objects at 1.0;
- the moonshot: ``--moon-calls`` calls with 1,000 grasps at 1.0.

Both backends get the same objects (each new to that server). One warm-up call
per server (an object of its own, not counted) comes first, as a service that
has been up a while. Latency is the client's, from sending the request to
reading the answer (bodies are encoded beforehand).

Ground truth: ``E[Q]`` of every arm from an independent in-process run of the
exact route with ``--truth-samples`` (5,000) pulls per arm
(``bench/load/coldcalls.py``), cached in
``bench/results/robot_truth_seed<seed>.json`` so reruns are cheap. Reported
per cell: p50/p99/max latency, samples drawn, simple regret of the
recommendation (mean and p90, % of the best ``E[Q]``) and P(5 %-good).
Targets at 0.5 s: p99 ≤ 0.6 s, mean regret ≤ 5 %, P(5 %-good) ≥ 0.8;
moonshot: P(5 %-good) ≥ 0.8. Writes ``robot.md``, ``robot.json`` and
``robot.png`` (``robot_quick.*`` with ``--quick``) under ``--out``.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import datetime
import json
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import psutil

sys.path.insert(0, str(Path(__file__).resolve().parent / "load"))

from coldcalls import (
    EPS_GOOD,
    TRUTH_SAMPLES,
    Case,
    TruthCache,
    grade,
    make_case,
    plan_body,
    quality_summary,
)
from loadlib import KEYS, RESULTS, Server, auth

TARGET_P99_S = 0.6
TARGET_REGRET = 0.05
TARGET_P_GOOD = 0.8
# The service's default (lowrank) set-up route gives the centre of mass to about
# 1e-5 of the exact route's; a larger gap means it fitted another model.
COM_ATOL = 1e-4
BACKENDS = {"ray": None, "local": "local"}  # name -> the --sampler flag (None: serve's default)


def log(msg: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", flush=True)


def cells(args: argparse.Namespace) -> list[dict[str, Any]]:
    """The (stream, grasps, deadline, calls) cells of the run, in order."""
    out = []
    if args.calls > 0:  # --calls 0: the moonshot alone
        out += [
            {"stream": "d0.5", "grasps": 100, "deadline_s": 0.5, "calls": args.calls},
            {"stream": "d1", "grasps": 100, "deadline_s": 1.0, "calls": args.calls},
        ]
    if args.moon_calls > 0:
        out.append({"stream": "moon", "grasps": 1000, "deadline_s": 1.0, "calls": args.moon_calls})
    return out


def tree_cpu_s(pid: int) -> float:
    """CPU seconds (user + system) of process ``pid`` and its descendants so far
    (the server and, on the Ray backend, the local Ray it started)."""
    total = 0.0
    try:
        root = psutil.Process(pid)
        procs = [root, *root.children(recursive=True)]
    except psutil.Error:
        return float("nan")
    for p in procs:
        try:
            t = p.cpu_times()
            total += t.user + t.system
        except psutil.Error:
            pass
    return total


def call(client: httpx.Client, body: bytes, key: str) -> tuple[float, int, dict[str, Any] | str]:
    """One ``POST /v1/plan``: (latency s, status, JobOut or error text)."""
    headers = {**auth(key), "Content-Type": "application/json"}
    t0 = time.perf_counter()
    try:
        r = client.post("/v1/plan", content=body, headers=headers)
    except httpx.HTTPError as exc:
        return time.perf_counter() - t0, 0, f"{type(exc).__name__}: {exc}"
    lat = time.perf_counter() - t0
    if r.status_code != 200:
        return lat, r.status_code, r.text[:300]
    return lat, 200, r.json()


def answer_row(case: Case, cell: dict[str, Any], lat: float, status: int, out: Any) -> dict:
    row: dict[str, Any] = {
        "case": case.key,
        "object": case.name,
        "stream": cell["stream"],
        "grasps": cell["grasps"],
        "deadline_s": cell["deadline_s"],
        "latency_s": lat,
        "status": status,
    }
    if status != 200:
        row["error"] = out
        return row
    best = out.get("best") or {}
    settings = out.get("settings") or {}
    row.update(
        samples=int(out.get("samples", 0)),
        job_status=out.get("status"),
        stop_reason=out.get("stop_reason"),
        elapsed_s=out.get("elapsed_s"),
        best_index=best.get("index"),
        best_pulls=best.get("pulls"),
        best_mean=best.get("mean"),
        center_of_mass=settings.get("center_of_mass"),
        torque_scale=settings.get("torque_scale"),
        batch_size=settings.get("batch_size"),
    )
    if out.get("status") != "done":
        row["error"] = f"job {out.get('status')}: {out.get('error')}"
    return row


def run_backend(
    name: str, plan: list[tuple[dict[str, Any], list[tuple[Case, bytes]]]], workdir: Path, warm
) -> dict[str, Any]:
    server = Server(workdir / f"robot-{name}.db", workdir / f"robot-{name}.log", BACKENDS[name])
    key = KEYS[0]
    res: dict[str, Any] = {"backend": name, "rows": []}
    res["startup_s"] = server.start(timeout_s=600.0)
    try:
        res["ready"] = httpx.get(f"{server.url}/readyz", timeout=5).json()
        timeout = httpx.Timeout(120.0, connect=10.0)
        with httpx.Client(base_url=server.url, timeout=timeout) as client:
            lat, status, _ = call(client, warm, key)
            res["warmup"] = {"latency_s": lat, "status": status}
            log(f"[{name}] up in {res['startup_s']:.1f} s, warm-up call {lat:.2f} s ({status})")
            for cell, bodies in plan:
                for case, body in bodies:
                    cpu0, load = tree_cpu_s(server.pid), os.getloadavg()[0]
                    lat, status, out = call(client, body, key)
                    row = answer_row(case, cell, lat, status, out)
                    row["server_cpu_s"] = tree_cpu_s(server.pid) - cpu0
                    row["loadavg"] = load
                    res["rows"].append(row)
                lats = [r["latency_s"] for r in res["rows"] if r["stream"] == cell["stream"]]
                log(
                    f"[{name}] {cell['stream']}: {len(lats)} calls, "
                    f"p50 {np.median(lats):.3f} s, max {max(lats):.3f} s"
                )
    finally:
        server.stop()
    return res


def summarise(run: dict[str, Any], cell: dict[str, Any], truths: dict[str, Any]) -> dict:
    rows = [r for r in run["rows"] if r["stream"] == cell["stream"]]
    ok = [r for r in rows if "error" not in r]
    lat = np.array([r["latency_s"] for r in rows])
    samples = np.array([r["samples"] for r in ok]) if ok else np.zeros(1)
    grades, mismatched = [], 0
    for r in ok:
        truth = truths[r["case"]]
        if r["center_of_mass"] is not None and not np.allclose(
            r["center_of_mass"], truth.center_of_mass, rtol=0.0, atol=COM_ATOL
        ):
            mismatched += 1  # the service fitted another model than the reference
        g = grade(truth, r["best_index"])
        r.update(g, best_eq=truth.best, rec_eq=float(truth.eq[r["best_index"]]))
        grades.append(g)
    q = quality_summary(grades)
    s = {
        "backend": run["backend"],
        "stream": cell["stream"],
        "grasps": cell["grasps"],
        "deadline_s": cell["deadline_s"],
        "calls": len(rows),
        "errors": len(rows) - len(ok),
        "p50_s": float(np.percentile(lat, 50)),
        "p99_s": float(np.percentile(lat, 99)),
        "max_s": float(lat.max()),
        "samples_p50": float(np.median(samples)),
        "samples_mean": float(samples.mean()),
        "zero_sample_calls": int(np.sum(samples == 0)) if ok else 0,
        "server_cpu_s_p50": float(np.median([r["server_cpu_s"] for r in rows])),
        "loadavg_mean": float(np.mean([r["loadavg"] for r in rows])),
        "rec_pulls_p50": float(np.median([r["best_pulls"] or 0 for r in ok])) if ok else 0.0,
        "model_mismatches": mismatched,
        **q,
    }
    if cell["stream"] == "d0.5":
        s["targets_met"] = bool(
            s["errors"] == 0
            and s["p99_s"] <= TARGET_P99_S
            and q["regret_mean"] is not None
            and q["regret_mean"] <= TARGET_REGRET
            and q["p_good"] >= TARGET_P_GOOD
        )
    elif cell["stream"] == "moon":
        s["targets_met"] = bool(q["p_good"] is not None and q["p_good"] >= TARGET_P_GOOD)
    return s


def git_commit() -> str:
    try:
        return subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=True
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def pct(x: float | None) -> str:
    return "—" if x is None else f"{100 * x:.1f} %"


def write_md(results: dict[str, Any], path: Path) -> None:
    a = results["args"]
    lines = [
        f"# Robot benchmark — {results['date']}",
        "",
        f"Commit {results['commit']}. Machine: {results['machine']}; load average "
        f"{results['loadavg_before'][0]:.1f} before, {results['loadavg_after'][0]:.1f} after "
        "(the host is shared with other work: latencies include its contention). "
        f"Seed {a['seed']}, grid {a['grid']}×{a['grid']}, ground truth {a['truth_samples']:,} "
        f"exact-route pulls per arm. One robot, sequential `POST /v1/plan` calls, each a new "
        "generated object (observations inline) and new grasps; ε-good: within "
        f"{100 * EPS_GOOD:.0f} % of the best E[Q]. p99 of n calls is about the max for n < 100.",
        "",
        "| backend | grasps | deadline (s) | calls | errors | p50 (s) | p99 (s) | max (s) | "
        "server CPU s p50 | load avg | samples p50 | samples mean | 0-sample calls | "
        "rec. pulls p50 | regret mean | regret p90 | P(5 %-good) | targets |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|",
    ]
    for s in results["summary"]:
        met = {True: "met", False: "**missed**"}.get(s.get("targets_met"), "")
        pg = "—" if s["p_good"] is None else f"{s['p_good']:.2f} ± {s['p_good_se']:.2f}"
        lines.append(
            f"| {s['backend']} | {s['grasps']:,} | {s['deadline_s']} | {s['calls']} | "
            f"{s['errors']} | {s['p50_s']:.3f} | {s['p99_s']:.3f} | {s['max_s']:.3f} | "
            f"{s['server_cpu_s_p50']:.2f} | {s['loadavg_mean']:.1f} | "
            f"{s['samples_p50']:,.0f} | {s['samples_mean']:,.0f} | {s['zero_sample_calls']} | "
            f"{s['rec_pulls_p50']:,.0f} | {pct(s['regret_mean'])} | {pct(s['regret_p90'])} | "
            f"{pg} | {met} |"
        )
    lines += [
        "",
        "Targets: at 0.5 s p99 ≤ 0.6 s, mean regret ≤ 5 %, P(5 %-good) ≥ 0.8; moonshot "
        "(1,000 grasps, 1 s) P(5 %-good) ≥ 0.8. Regret is E[Q] of the best arm minus that "
        "of the recommendation, as a share of the best; 'rec. pulls' are the recommended "
        "arm's pulls; 'server CPU s' is the CPU time of the server's process tree (its Ray "
        "included) during the call, which the host's contention does not change much; "
        "'load avg' is the host's 1-min load average at the calls.",
        "",
    ]
    for run in results["runs"]:
        w = run["warmup"]
        lines.append(
            f"- {run['backend']}: start-up {run['startup_s']:.1f} s, /readyz "
            f"{json.dumps(run['ready'])}, warm-up call {w['latency_s']:.2f} s."
        )
    mism = sum(s["model_mismatches"] for s in results["summary"])
    lines += [
        f"- Answers whose centre of mass differs from the reference fit: {mism}.",
        f"- Ground truth: {results['truth']['hits']} cached, {results['truth']['misses']} "
        f"computed ({results['truth']['compute_s']:.0f} s CPU).",
        "",
    ]
    path.write_text("\n".join(lines))


def plot(results: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(12, 4.5))
    labels, lat, regret = [], [], []
    for s in results["summary"]:
        rows = [
            r
            for run in results["runs"]
            if run["backend"] == s["backend"]
            for r in run["rows"]
            if r["stream"] == s["stream"]
        ]
        labels.append(f"{s['backend']}\n{s['grasps']} g, {s['deadline_s']} s")
        lat.append([r["latency_s"] for r in rows])
        regret.append([100 * r["regret_rel"] for r in rows if "regret_rel" in r] or [np.nan])
    a.boxplot(lat, whis=(0, 100))
    a.set_xticks(range(1, len(labels) + 1), labels, fontsize=8)
    for d, c in ((0.5, "tab:red"), (1.0, "tab:orange")):
        a.axhline(d, color=c, lw=0.8, ls=":")
    a.axhline(TARGET_P99_S, color="tab:red", lw=0.8, label="0.6 s (p99 target at 0.5 s)")
    a.set_ylabel("POST /v1/plan latency, client side (s)")
    a.legend(fontsize=8)
    b.boxplot(regret, whis=(0, 100))
    b.set_xticks(range(1, len(labels) + 1), labels, fontsize=8)
    b.axhline(100 * TARGET_REGRET, color="tab:red", lw=0.8, label="5 %")
    for i, s in enumerate(results["summary"], start=1):
        if s["p_good"] is not None:
            b.annotate(f"P={s['p_good']:.2f}", (i, 0), fontsize=7, ha="center", va="bottom")
    b.set_ylabel("simple regret (% of best E[Q])")
    b.legend(fontsize=8)
    for ax in (a, b):
        ax.grid(alpha=0.3)
    fig.suptitle("Robot benchmark: a new object and new grasps on every call")
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="smoke run: 3 calls per cell")
    ap.add_argument("--backends", default="ray,local", help="ray (serve's default), local")
    ap.add_argument("--calls", type=int, default=None, help="calls per 100-grasp cell (40)")
    ap.add_argument("--moon-calls", type=int, default=None, help="1,000-grasp calls (10)")
    ap.add_argument("--truth-samples", type=int, default=TRUTH_SAMPLES)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--grid", type=int, default=25)
    ap.add_argument("--out", default=str(RESULTS))
    ap.add_argument("--name", default=None, help="file stem (default robot, robot_quick)")
    args = ap.parse_args(argv)
    if args.calls is None:
        args.calls = 3 if args.quick else 40
    if args.moon_calls is None:
        args.moon_calls = 1 if args.quick else 10
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    stem = args.name or ("robot_quick" if args.quick else "robot")
    results: dict[str, Any] = {
        "date": datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC"),
        "commit": git_commit(),
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
        f"Python {platform.python_version()}",
        "loadavg_before": os.getloadavg(),
        "args": vars(args),
        "runs": [],
    }
    t0 = time.process_time()
    plan = []
    for cell in cells(args):
        cases = [
            make_case(args.seed, cell["stream"], i, cell["grasps"], args.grid)
            for i in range(cell["calls"])
        ]
        plan.append(
            (cell, [(c, plan_body(c, cell["deadline_s"], job_seed=i)) for i, c in enumerate(cases)])
        )
    warm = plan_body(make_case(args.seed, "warm", 0, 100, args.grid), 0.5)
    log(f"{sum(len(b) for _, b in plan)} cases generated in {time.process_time() - t0:.1f} s CPU")
    with tempfile.TemporaryDirectory(prefix="gbrobot-") as tmp:
        for name in args.backends.split(","):
            results["runs"].append(run_backend(name, plan, Path(tmp), warm))
            # every call so far, in case a later backend fails
            (out / f"{stem}.partial.json").write_text(json.dumps(results, default=str))
    cache = TruthCache(out, args.seed, args.truth_samples)
    truths = {}
    for _, bodies in plan:
        for case, _ in bodies:
            truths[case.key] = cache.get(case)
        cache.save()
    log(f"ground truth: {cache.hits} cached, {cache.misses} computed in {cache.compute_s:.0f} s")
    results["truth"] = {"hits": cache.hits, "misses": cache.misses, "compute_s": cache.compute_s}
    results["summary"] = [
        summarise(run, cell, truths) for run in results["runs"] for cell, _ in plan
    ]
    results["loadavg_after"] = os.getloadavg()
    (out / f"{stem}.json").write_text(json.dumps(results, indent=1, default=str))
    (out / f"{stem}.partial.json").unlink(missing_ok=True)
    write_md(results, out / f"{stem}.md")
    plot(results, out / f"{stem}.png")
    print((out / f"{stem}.md").read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
