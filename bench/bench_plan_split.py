"""Where a cold ``POST /v1/plan`` spends its deadline: fit, set-up, sampling (#15 items 2, 3).

Run from the repository root::

    .venv/bin/python bench/bench_plan_split.py                 # the Ray backend (serve's default)
    .venv/bin/python bench/bench_plan_split.py --sampler local
    .venv/bin/python bench/bench_plan_split.py --server-python /work/main/.venv/bin/python \\
        --server-repo /work/main --out plan_split_main      # another checkout's server

Starts the real server (``run_server`` in a subprocess) and sends, as a robot
does, calls with the observations inline and new grasps (``generate`` with a
fresh seed) on every call:

``fit 100 @0.5``     a new camera view (new observations: a new fit), 100 grasps, 0.5 s;
``known 100 @0.5``   the observations of an earlier call (the cached fit), 100 new grasps;
``known 1000 @1``    the same, 1,000 new grasps, 1 s;
``fit 100 @3``       a new view, 100 grasps, 3 s.

It reports, per case, the client's latency (p50, max), samples drawn, the
recommended arm's pulls (0: the answer is arm 0 by default), and the job's
``timings`` (fit, set-up, sampling) where the server reports them. Objects
are the bundled ones seen through the simulated camera with new noise seeds.
Writes ``bench/results/<out>.md``, ``.json`` and ``.png``.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import json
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
from benchlib import RunInfo, api_server, command_line, write_results

from graspbandit.workers.objects import make_object

REPO = Path(__file__).resolve().parents[1]
OBJECTS = ("measuring_cup", "squirt_bottle", "stapler", "tape_roll")
N = 25
CASES = (  # name, new observations?, grasps, deadline
    ("fit 100 @0.5", True, 100, 0.5),
    ("known 100 @0.5", False, 100, 0.5),
    ("known 1000 @1", False, 1000, 1.0),
    ("fit 100 @3", True, 100, 3.0),
)


def observations(i: int) -> dict[str, Any]:
    """View ``i``: a bundled object under camera noise seed ``i`` (a new view, a new fit)."""
    return make_object(OBJECTS[i % len(OBJECTS)], N, seed=1000 + i).observations.to_dict()


def call(c: httpx.Client, obs: dict[str, Any], grasps: int, deadline: float, seed: int) -> dict:
    body = {
        "shape": {"observations": obs},
        "generate": {"count": grasps, "seed": seed},
        "budget": {"deadline_s": deadline},
        "seed": seed,
    }
    t0 = time.perf_counter()
    r = c.post("/v1/plan", json=body)
    wall = time.perf_counter() - t0
    r.raise_for_status()
    job = r.json()
    t = job.get("timings") or {}
    return {
        "wall_s": wall,
        "elapsed_s": job["elapsed_s"],
        "samples": job["samples"],
        "best": job["best"]["index"],
        "best_pulls": job["best"]["pulls"],
        "stop_reason": job["stop_reason"],
        "fit_s": t.get("fit_s"),
        "setup_s": t.get("setup_s"),
        "sampling_s": t.get("sampling_s"),
        "queued_s": t.get("queued_s"),
    }


def run(url: str, calls: int) -> dict[str, list[dict[str, Any]]]:
    out: dict[str, list[dict[str, Any]]] = {name: [] for name, *_ in CASES}
    view = 0
    with httpx.Client(base_url=url, timeout=120) as c:
        call(c, observations(999), 100, 0.5, 999)  # warm-up: imports, first Ray calls
        for k in range(calls):
            known = observations(view)  # fitted by the first case of this round
            for j, (name, new_view, grasps, deadline) in enumerate(CASES):
                if new_view:
                    obs = observations(view)
                    view += 1
                else:
                    obs = known
                seed = 100 * k + j
                out[name].append(call(c, obs, grasps, deadline, seed))
                print(name, out[name][-1], flush=True)
    return out


def _p(values: list[float | None], q: float) -> float | None:
    v = [x for x in values if x is not None]
    return float(np.percentile(v, q)) if v else None


def summarise(runs: list[dict[str, Any]]) -> dict[str, Any]:
    def col(k: str) -> list[Any]:
        return [r[k] for r in runs]

    return {
        "calls": len(runs),
        "wall_p50": _p(col("wall_s"), 50),
        "wall_max": _p(col("wall_s"), 100),
        "samples_p50": _p(col("samples"), 50),
        "samples_min": _p(col("samples"), 0),
        "best_pulls_p50": _p(col("best_pulls"), 50),
        "unsampled_best": sum(1 for r in runs if r["best_pulls"] == 0),
        "fit_p50": _p(col("fit_s"), 50),
        "setup_p50": _p(col("setup_s"), 50),
        "sampling_p50": _p(col("sampling_s"), 50),
    }


def fmt(x: float | None, spec: str = ".3f") -> str:
    return "—" if x is None else format(x, spec)


def report(res: dict[str, Any], info: RunInfo, command: str) -> str:
    lines = [
        f"# Cold `POST /v1/plan`: fit, set-up, sampling ({res['sampler']} backend)",
        "",
        f"Command: `{command}`; server: `{res['server_repo']}`. {info.header(timings=False)} "
        "Wall-clock latency from the client on a host shared with other jobs (2 cores).",
        "",
        "| case | calls | latency p50 / max (s) | samples p50 (min) | best's pulls p50 "
        "| best unsampled | fit p50 (s) | set-up p50 (s) | sampling p50 (s) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for name, *_ in CASES:
        s = res["summary"][name]
        lines.append(
            f"| {name} | {s['calls']} | {fmt(s['wall_p50'])} / {fmt(s['wall_max'])} "
            f"| {fmt(s['samples_p50'], '.0f')} ({fmt(s['samples_min'], '.0f')}) "
            f"| {fmt(s['best_pulls_p50'], '.0f')} | {s['unsampled_best']} "
            f"| {fmt(s['fit_p50'])} | {fmt(s['setup_p50'])} | {fmt(s['sampling_p50'])} |"
        )
    lines += [
        "",
        "Set-up runs beside the sampling (arms become pullable as their line "
        "distributions are built), so fit + sampling ≈ the deadline and set-up overlaps "
        "sampling; '—': the server reports no timings.",
        "",
    ]
    return "\n".join(lines)


def figure(res: dict[str, Any], path: Path) -> None:
    fig, ax = plt.subplots(figsize=(8, 3.5))
    names = [name for name, *_ in CASES]
    for j, key in enumerate(("fit_p50", "sampling_p50", "wall_p50")):
        vals = [res["summary"][n][key] or 0.0 for n in names]
        ax.bar(np.arange(len(names)) + 0.27 * (j - 1), vals, 0.27, label=key.split("_")[0])
    for i, (_, _, _, d) in enumerate(CASES):
        ax.hlines(d, i - 0.45, i + 0.45, colors="k", linestyles="dashed")
    ax.set_xticks(np.arange(len(names)), names)
    ax.set_ylabel("seconds (p50); dashed: deadline")
    ax.set_title(f"cold POST /v1/plan, {res['sampler']} backend")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sampler", default="ray", choices=["local", "ray"])
    ap.add_argument("--calls", type=int, default=5, help="calls per case")
    ap.add_argument("--server-python", default=sys.executable)
    ap.add_argument("--server-repo", type=Path, default=REPO)
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    info = RunInfo.start()
    tmp = Path(tempfile.mkdtemp(prefix="bench_split_"))
    env = {"GRASPBANDIT_SAMPLER": args.sampler, "GRASPBANDIT_DB": str(tmp / "db.sqlite")}
    with api_server(
        env, tmp / "server.log", python=args.server_python, repo=args.server_repo
    ) as url:
        runs = run(url, args.calls)
    res = {
        "sampler": args.sampler,
        "server_repo": str(args.server_repo),
        "summary": {n: summarise(r) for n, r in runs.items()},
        "runs": runs,
    }
    out = args.out or f"plan_split_{args.sampler}"
    (REPO / "bench" / "results").mkdir(exist_ok=True)
    (REPO / "bench" / "results" / f"{out}.json").write_text(json.dumps(res, indent=1))
    write_results(out, report(res, info, command_line(__file__, argv)), lambda p: figure(res, p))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
