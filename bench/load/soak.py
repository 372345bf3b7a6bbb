"""Soak: a fixed fleet for a fixed time, memory of every process sampled, every job checked.

Run from the repository root (stops by itself after ``--minutes``)::

    nohup .venv/bin/python bench/load/soak.py --robots 3 --minutes 30 > /tmp/soak.log 2>&1 &

Starts ``graspbandit serve --sampler <s>`` (fresh store, defaults), runs
``--robots`` robots (70 % of the capacity's robot count) looping
``POST /v1/plan`` + ``GET /v1/jobs/{id}`` in one-minute chunks until
``--minutes`` have passed, samples CPU and RSS of every process every
``--sample-s`` seconds, records every job id, and afterwards GETs every job:
each must be ``done`` with a ``best``. Memory growth is measured from the
first chunk's end (after warm-up: caches, arenas) to the end, per process and
for the sum. Writes ``soak.md``, ``soak.png``, ``soak.json`` under ``--out``;
exit status 1 if any error, lost job or growth above 10 %.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import asyncio
import datetime
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from loadlib import BOUND_S, RESULTS, ProcMeter, Server, check_jobs, run_fleet


def rss_by_role(snap: dict[str, Any]) -> dict[str, float]:
    out: dict[str, float] = {}
    for r in snap["procs"]:
        out[r["role"]] = out.get(r["role"], 0.0) + r["rss_mb"]
    return out


def server_rss(snap: dict[str, Any]) -> float:
    """RSS of the service: every process but the load generator, MiB."""
    return sum(v for k, v in rss_by_role(snap).items() if k != "loadgen")


def soak(
    robots: int,
    minutes: float,
    sampler: str,
    workdir: Path,
    sample_s: float = 30.0,
    chunk_s: float = 60.0,
    log: Any = print,
) -> dict[str, Any]:
    server = Server(workdir / "soak.db", workdir / "soak.log", sampler=sampler)
    server.start()
    t_start = time.time()
    job_keys: dict[str, str | None] = {}
    chunks: list[dict[str, Any]] = []
    meter = ProcMeter(server.pid, sample_s).start()
    meter.sample()  # the idle server
    try:
        shape_id = server.create_shapes()
        end = time.monotonic() + 60 * minutes
        while time.monotonic() < end - 1:
            dur = min(chunk_s, end - time.monotonic())
            res = asyncio.run(run_fleet(server.url, shape_id, robots, dur))
            job_keys.update(res.job_keys)
            s = res.summary()
            s["t"] = time.time() - t_start
            s["rss_service_mb"] = server_rss(meter.sample())
            chunks.append(s)
            log(
                f"t={s['t']:6.0f}s plans {s['plans']} p50 {s['p50_s']:.3f} p99 {s['p99_s']:.3f} "
                f"miss {s['deadline_misses']} err {s['errors']} 503 {s['rejected_503']} "
                f"rss {s['rss_service_mb']:.0f} MiB load {os.getloadavg()[0]:.2f}"
            )
        meter.stop()
        t = time.monotonic()
        check = check_jobs(server.url, job_keys)
        check["seconds"] = time.monotonic() - t
    finally:
        meter.stop()
        server.stop()
    samples = meter.samples
    return {
        "robots": robots,
        "minutes": minutes,
        "sampler": sampler,
        "chunks": chunks,
        "memory": samples,
        "check": check,
        "jobs": len(job_keys),
    }


def analyse(out: dict[str, Any]) -> dict[str, Any]:
    mem = out["memory"]
    chunks = out["chunks"]
    t0 = mem[0]["t"]
    # Baseline after the first chunk (warm caches), not the idle server.
    base_i = next((i for i, m in enumerate(mem) if m["t"] - t0 >= 60), 0)
    base, last = server_rss(mem[base_i]), server_rss(mem[-1])
    peak = max(server_rss(m) for m in mem[base_i:])
    roles = sorted({r for m in mem for r in rss_by_role(m)})
    per_role = {}
    for role in roles:
        series = [rss_by_role(m).get(role, 0.0) for m in mem[base_i:]]
        per_role[role] = {
            "start_mb": series[0],
            "end_mb": series[-1],
            "max_mb": max(series),
            "growth": (series[-1] - series[0]) / max(series[0], 1e-9),
        }
    lat = [c for c in chunks if c["plans"]]
    plans = sum(c["plans"] for c in chunks)
    misses = sum(c["deadline_misses"] for c in chunks)
    return {
        "rss_idle_mb": server_rss(mem[0]),
        "rss_start_mb": base,
        "rss_end_mb": last,
        "rss_peak_mb": peak,
        "growth_end": (last - base) / base,
        "growth_peak": (peak - base) / base,
        "per_role": per_role,
        "plans": plans,
        "plans_per_s": plans / sum(c["duration_s"] for c in chunks),
        "misses": misses,
        "miss_rate": misses / max(plans, 1),
        "errors": sum(c["errors"] for c in chunks),
        "timeouts": sum(c["timeouts"] for c in chunks),
        "rejected_503": sum(c["rejected_503"] for c in chunks),
        "p50_worst_chunk": max(c["p50_s"] for c in lat),
        "p99_worst_chunk": max(c["p99_s"] for c in lat),
    }


def write(out: dict[str, Any], dest: Path) -> None:
    a = out["analysis"]
    chk = out["check"]
    lines = [
        f"# Soak — {out['date']}",
        "",
        f"{out['robots']} robots for {out['minutes']} min, sampler {out['sampler']}, "
        f"defaults. Load average at start {out['loadavg_start']:.2f}, at end "
        f"{out['loadavg_end']:.2f} ({out['quiet_note']}).",
        "",
        "| figure | value |",
        "|---|---:|",
        f"| plans served | {a['plans']:,} ({a['plans_per_s']:.2f}/s) |",
        f"| errors / client timeouts / 503 | {a['errors']} / {a['timeouts']} / "
        f"{a['rejected_503']} |",
        f"| deadline misses (> {BOUND_S:.2f} s) | {a['misses']} ({100 * a['miss_rate']:.2f} %) |",
        f"| worst one-minute p50 / p99 (s) | {a['p50_worst_chunk']:.3f} / "
        f"{a['p99_worst_chunk']:.3f} |",
        f"| service RSS idle / after 1 min / end / peak (MiB) | {a['rss_idle_mb']:.0f} / "
        f"{a['rss_start_mb']:.0f} / {a['rss_end_mb']:.0f} / {a['rss_peak_mb']:.0f} |",
        f"| growth end vs 1 min / peak vs 1 min | {100 * a['growth_end']:+.1f} % / "
        f"{100 * a['growth_peak']:+.1f} % |",
        f"| jobs recorded / checked afterwards | {out['jobs']:,} / {chk['checked']:,} |",
        f"| jobs by status afterwards | {chk['by_status']} |",
        f"| check time (s) | {chk['seconds']:.1f} |",
        "",
        "| process role | RSS after 1 min (MiB) | end | max | growth |",
        "|---|---:|---:|---:|---:|",
    ]
    for role, r in a["per_role"].items():
        lines.append(
            f"| {role} | {r['start_mb']:.0f} | {r['end_mb']:.0f} | {r['max_mb']:.0f} | "
            f"{100 * r['growth']:+.1f} % |"
        )
    dest.write_text("\n".join(lines) + "\n")


def plot(out: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    mem = out["memory"]
    t0 = mem[0]["t"]
    t = np.array([(m["t"] - t0) / 60 for m in mem])
    roles = sorted({r for m in mem for r in rss_by_role(m)})
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4))
    for role in roles:
        a.plot(t, [rss_by_role(m).get(role, np.nan) for m in mem], label=role)
    a.plot(t, [server_rss(m) for m in mem], "k--", label="service total")
    a.set_xlabel("minutes")
    a.set_ylabel("RSS (MiB)")
    a.legend(fontsize=7)
    a.grid(alpha=0.3)
    c = out["chunks"]
    tc = [x["t"] / 60 for x in c]
    b.plot(tc, [x["p50_s"] for x in c], "o-", label="p50")
    b.plot(tc, [x["p99_s"] for x in c], "s--", label="p99")
    b.axhline(BOUND_S, color="red", lw=0.8, label="bound")
    b.set_xlabel("minutes")
    b.set_ylabel("plan latency per minute (s)")
    b.legend(fontsize=8)
    b.grid(alpha=0.3)
    fig.suptitle(f"soak: {out['robots']} robots, {out['minutes']} min, {out['sampler']}")
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", type=int, required=True)
    ap.add_argument("--minutes", type=float, default=30.0)
    ap.add_argument("--sampler", default="local")
    ap.add_argument("--sample-s", type=float, default=30.0)
    ap.add_argument("--out", default=str(RESULTS))
    args = ap.parse_args()
    dest = Path(args.out)
    dest.mkdir(parents=True, exist_ok=True)
    load0 = os.getloadavg()[0]
    with tempfile.TemporaryDirectory(prefix="gbsoak-") as tmp:
        out = soak(
            args.robots,
            args.minutes,
            args.sampler,
            Path(tmp),
            args.sample_s,
            chunk_s=min(60.0, 60 * args.minutes),
        )
    out["date"] = datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC")
    out["loadavg_start"], out["loadavg_end"] = load0, os.getloadavg()[0]
    out["quiet_note"] = "quiet" if load0 < 1.0 else "started under load from other jobs"
    out["analysis"] = analyse(out)
    (dest / "soak.json").write_text(json.dumps(out, indent=1))
    write(out, dest / "soak.md")
    plot(out, dest / "soak.png")
    print((dest / "soak.md").read_text())
    a, chk = out["analysis"], out["check"]
    bad = (
        a["errors"]
        or a["timeouts"]
        or a["growth_end"] > 0.10
        or chk["by_status"].get("done", 0) != chk["checked"]
    )
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
