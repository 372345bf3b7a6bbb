"""Certify sooner (issue #16): interval widths, fixed confidence and fixed budget.

Run from the repository root (CPU time is measured; the host may be shared)::

    nice .venv/bin/python bench/bench_certify.py [--runs 1000] [--lucb-runs 20] [--quick]

Instances are generated zero-inflated arms (:class:`ZeroInflatedArms`), drawn
from a seeded family nothing was tuned on: K arms, success probability
U(0.15, 0.42) (58–85 % zero rewards, as on the Fig. 8 objects), quality of a
success U(0.1, 0.8), Beta concentration 6; E[Q] is exact, so wrong answers are
judged against the truth, not an estimate.

Writes ``bench/results/certify.md`` and ``bench/results/certify.png``:

* **Widths.** Mean interval width (upper − lower) at n = 10, 100, 1000 pulls of
  one arm, K = 1000, δ = 0.05: today's anytime empirical Bernstein vs the
  betting CS; and the CPU cost of one refresh (a batch of 64 rewards).
* **Fixed confidence.** ε = 10 % relative, δ = 0.05, synchronous batches of
  64 pulls (and 4 batches of 16 in flight, returned in random order):
  samples to the certified stop, wrong answers, runs, Clopper–Pearson 95 %
  upper bound on the error rate.
* **Fixed budget.** P(ε-good) at budgets of 2 and 10 pulls per arm, without a target.

``--fc-only`` runs just the replayed fixed-confidence table over many runs
(issue #16 item 3: wrong answers ≤ δ over ≥ 1,000 runs), on the Fig. 8 tables,
on generated objects outside the library (``gen<i>`` tables of
``bench/make_reward_tables.py``) and on ``tight`` (:func:`tight_instance`)::

    nice .venv/bin/python bench/bench_certify.py --fc-only --jobs 2 \
        --fc-objects water_bottle,measuring_cup,stapler,tape_roll,gen0,gen1,gen2,gen3 \
        --fc-runs lucb_betting=1000,eb_tc=1000,lucb=1

Chunks of ``--fc-chunk`` runs are scheduled round robin over the cells (so an
interrupted run has every cell partly done), appended to
``bench/results/certify_fc.jsonl`` as they finish and skipped when rerun (it
resumes); ``bench/results/certify_fc.md`` is rewritten after each chunk:
per cell runs, median samples (and the ratio to ``lucb``'s), stopped, wrong
answers and the Clopper–Pearson 95 % upper bound; and per policy, pooled
over the cells.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import json
import math
import platform
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Any

import numpy as np
from scipy.stats import beta as beta_dist

from graspbandit.service.policies import make_policy
from graspbandit.service.policies.betting import BettingCS
from graspbandit.service.policies.bounds import EmpiricalBernstein
from graspbandit.service.policies.zero_inflated import ZeroInflatedCS
from graspbandit.service.rewards import RewardTable, ZeroInflatedArms

RESULTS = Path(__file__).resolve().parent / "results"
DATA = Path(__file__).resolve().parent / "data"
B = float(np.sqrt(1.25))
EPS, DELTA = 0.10, 0.05


def instance(K: int, seed: int) -> ZeroInflatedArms:
    """A generated object: K zero-inflated arms (module docstring)."""
    rng = np.random.default_rng([seed, K])
    return ZeroInflatedArms(rng.uniform(0.15, 0.42, K), rng.uniform(0.1, 0.8, K), B, 6.0)


def tight_instance() -> ZeroInflatedArms:
    """10 arms for the error rate: arm 0 best (E[Q] = 0.160), arms 1–2 acceptable (0.95×,
    0.92×), arms 3–6 just outside ε = 10 % (0.88×: a certificate for them is wrong)."""
    success = np.array([0.40, 0.38, 0.368, 0.352, 0.352, 0.352, 0.352, 0.30, 0.25, 0.20])
    quality = np.full(10, 0.40)
    return ZeroInflatedArms(success, quality, B, 6.0)


def make_arms(spec: tuple) -> Any:
    """``("gen", K, seed)``, ``("tight",)`` or ``("table", object)`` (bench/data replay)."""
    if spec[0] == "gen":
        return instance(spec[1], spec[2])
    if spec[0] == "tight":
        return tight_instance()
    return RewardTable.load(DATA / f"{spec[1]}.npz")


def clopper_pearson_upper(k: int, n: int, level: float = 0.95) -> float:
    """One-sided upper confidence bound on a binomial rate."""
    return 1.0 if k == n else float(beta_dist.ppf(level, k + 1, n - k))


LUCB_FIG8 = {"measuring_cup": 528_640.0, "water_bottle": 294_048.0, "stapler": 382_336.0}
"""``lucb``'s fixed-confidence medians on the Fig. 8 tables (100 runs each, same ε, δ and
batches of 64: ``bench_policies.py``, docs/benchmarks.md), where a run has none of its own."""
WIDTH_VARIANTS = {
    "betting (plug-in, both sides K-union)": {"bets": "plugin", "union": "both"},
    "betting (aGRAPA, both sides K-union)": {"bets": "grapa", "union": "both"},
    "betting (aGRAPA, K-union on lower only)": {"bets": "grapa", "union": "lower"},
    "betting (hybrid, K-union on lower only: the default)": {"bets": "hybrid", "union": "lower"},
}


FC_JSONL = RESULTS / "certify_fc.jsonl"
VARIANTS = {"lucb_betting_zi": ("lucb_betting", {"zero_inflated": True})}
"""Policy variants by bench name: (policy, parameters)."""


def zero_inflated_widths(reps: int = 100) -> list[dict[str, float]]:
    """Item 6: mean width of the plain betting CS and of :class:`ZeroInflatedCS` (same δ,
    K = 1000, refreshed every 16 pulls) at n = 10, 100, 1000, on three zero-inflated arms."""
    rows = []
    for p_succ, q in ((0.3, 0.4), (0.15, 0.4), (0.42, 0.8)):
        arms = ZeroInflatedArms(np.array([p_succ]), np.array([q]), B, 6.0)
        rng = np.random.default_rng(2)
        for n in (10, 100, 1000):
            w: dict[str, list[float]] = {"plain": [], "zi": [], "plain_lo": [], "zi_lo": []}
            for _ in range(reps):
                x = arms.pull(np.array([0]), np.array([n]), rng)[0]
                a, z = BettingCS(1000, B, DELTA), ZeroInflatedCS(1000, B, DELTA)
                for chunk in np.array_split(x, max(1, n // 16)):
                    a.add(0, chunk)
                    z.add(0, chunk)
                w["plain"].append(a.upper_[0] - a.lower_[0])
                w["zi"].append(z.upper_[0] - z.lower_[0])
                w["plain_lo"].append(x.mean() - a.lower_[0])
                w["zi_lo"].append(x.mean() - z.lower_[0])
            m = {k: float(np.mean(v)) for k, v in w.items()}
            rows.append({"success": p_succ, "quality": q, "mean": p_succ * q, "n": n, **m})
            print("zi widths", rows[-1], flush=True)
    return rows


def zi_report(rows: list[dict[str, float]]) -> list[str]:
    lines = [
        "| arm: P(Q > 0), E[Q | Q > 0], E[Q] | n | betting CS width | zero-inflated width "
        "| ratio | mean − lower: betting | zero-inflated |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        lines.append(
            f"| {r['success']:g}, {r['quality']:g}, {r['mean']:.3f} | {r['n']:,} | "
            f"{r['plain']:.4f} | {r['zi']:.4f} | {r['zi'] / r['plain']:.2f}× | "
            f"{r['plain_lo']:.4f} | {r['zi_lo']:.4f} |"
        )
    return lines


def read_fc(path: Path = FC_JSONL) -> list[dict[str, Any]]:
    """The chunks saved so far (one JSON object per line; a torn last line is skipped)."""
    if not path.exists():
        return []
    out = []
    for line in path.read_text().splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return out


def fc_cells(chunks: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Merge the chunks of each (instance, policy, in_flight) cell, in first-seen order."""
    cells: dict[tuple, dict[str, Any]] = {}
    for c in chunks:
        key = (c["instance"], c["policy"], c.get("in_flight", 0))
        cell = cells.setdefault(
            key,
            {
                "instance": c["instance"],
                "policy": c["policy"],
                "arms": c["arms"],
                "in_flight": key[2],
                "samples": [],
                "wrong": [],
                "stopped": [],
                "cpu_s": 0.0,
            },
        )
        for k in ("samples", "wrong", "stopped"):
            cell[k] += c[k]
        cell["cpu_s"] += c["cpu_s"]
    return list(cells.values())


def fc_table(cells: list[dict[str, Any]], lucb_ref: dict[str, float] | None = None) -> list[str]:
    """Markdown rows: per cell, then per policy pooled over the instances.

    ``lucb_ref`` gives ``lucb``'s median samples per instance where this run has no
    ``lucb`` cell of its own (e.g. an earlier run's).
    """
    ref = dict(lucb_ref or {})
    ref.update(
        {c["instance"]: float(np.median(c["samples"])) for c in cells if c["policy"] == "lucb"}
    )
    lines = [
        "| instance | K | policy | runs | median samples | vs lucb | stopped | wrong "
        "| CP 95 % upper | CPU s / run |",
        "|---|---:|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    pooled: dict[str, list[int]] = {}
    for c in cells:
        n, k = len(c["samples"]), int(sum(c["wrong"]))
        med = float(np.median(c["samples"]))
        base = ref.get(c["instance"])
        ratio = f"{base / med:.1f}×" if base and c["policy"] != "lucb" else "–"
        pol = f"`{c['policy']}`" + (" (4×16 in flight)" if c.get("in_flight") else "")
        lines.append(
            f"| {c['instance']} | {c.get('arms', '')} | {pol} | {n} | {med:,.0f} | {ratio} | "
            f"{sum(c['stopped'])}/{n} | {k} | {clopper_pearson_upper(k, n):.4f} | "
            f"{c.get('cpu_s', math.nan) / n:.1f} |"
        )
        agg = pooled.setdefault(c["policy"], [0, 0])
        agg[0] += n
        agg[1] += k
    for pol, (n, k) in pooled.items():
        lines.append(
            f"| **all instances** | | `{pol}` | {n} | | | | {k} | "
            f"{clopper_pearson_upper(k, n):.4f} | |"
        )
    return lines


def fc_only(a: argparse.Namespace) -> int:
    """The many-run replayed fixed-confidence table (module docstring)."""
    RESULTS.mkdir(exist_ok=True)
    objects = [o for o in a.fc_objects.split(",") if o]
    missing = [o for o in objects if o != "tight" and not (DATA / f"{o}.npz").exists()]
    if missing:
        raise SystemExit(f"missing tables {missing}: run bench/make_reward_tables.py first")
    want = {}
    for item in a.fc_runs.split(","):
        pol, _, n = item.partition("=")
        want[pol] = int(n)
    done = {(c["instance"], c["policy"], c["first"]) for c in read_fc()}
    specs = {o: ("tight",) if o == "tight" else ("table", o) for o in objects}
    arms = {o: make_arms(specs[o]).num_arms for o in objects}
    # Round robin: chunk i of every cell before chunk i + 1 of any.
    todo = []
    for first in range(0, max(want.values()), a.fc_chunk):
        for pol, runs in want.items():
            if first >= runs:
                continue
            size = min(a.fc_chunk, runs - first)
            for o in objects:
                if (o, pol, first) not in done:
                    todo.append((pol, specs[o], first, size, 0, a.cap_per_arm))
    print(f"{len(todo)} chunks to run", flush=True)
    md = RESULTS / "certify_fc.md"
    with ProcessPoolExecutor(a.jobs) as ex:
        futs = {ex.submit(fixed_confidence, t): t for t in todo}
        for fut in as_completed(futs):
            pol, spec, first, size = futs[fut][:4]
            o = spec[1] if spec[0] == "table" else "tight"
            row = {"instance": o, "policy": pol, "arms": arms[o], "first": first}
            with FC_JSONL.open("a") as f:
                f.write(json.dumps({**row, **fut.result()}) + "\n")
            md.write_text(fc_report(a))
    print(fc_report(a))
    return 0


def fc_report(a: argparse.Namespace) -> str:
    cells = fc_cells(read_fc())
    return (
        "\n".join(
            [
                "# Fixed confidence over many runs (issue #16 item 3)",
                "",
                f"ε = {EPS:g} relative, δ = {DELTA:g}, synchronous batches of 64 pulls, replayed "
                "tables (truth = the table's row means). Wrong: a certified or single-arm answer "
                "below (1 − ε)·max E[Q]; CP: one-sided 95 % Clopper–Pearson upper bound on the "
                f"wrong-answer rate. {platform.node()} {platform.machine()}, {os.cpu_count()} "
                "cores shared with other jobs (CPU s / run is process time).",
                "",
                *fc_table(cells, LUCB_FIG8),
            ]
        )
        + "\n"
    )


def widths(reps: int = 200) -> dict[str, Any]:
    arms = ZeroInflatedArms(np.array([0.3]), np.array([0.4]), B, 6.0)  # E[Q] = 0.12, 70 % zeros
    rng = np.random.default_rng(1)
    eb = EmpiricalBernstein(1000, B, DELTA)
    rows = []
    for n in (10, 100, 1000, 10000):
        w = {"eb": [], **{k: [] for k in WIDTH_VARIANTS}}
        for _ in range(reps if n < 10000 else max(reps // 10, 5)):
            x = arms.pull(np.array([0]), np.array([n]), rng)[0]
            m2 = float(((x - x.mean()) ** 2).sum())
            lo, hi = eb.intervals([n], [x.mean()], [m2])
            w["eb"].append(hi[0] - lo[0])
            for name, kw in WIDTH_VARIANTS.items():
                cs = BettingCS(1000, B, DELTA, **kw)
                for chunk in np.array_split(x, max(1, n // 16)):  # refreshed every batch
                    cs.add(0, chunk)
                w[name].append(cs.upper_[0] - cs.lower_[0])
        rows.append({"n": n, **{k: float(np.mean(v)) for k, v in w.items()}})
    cs = BettingCS(1000, B, DELTA)
    x = arms.pull(np.array([0]), np.array([64 * 200]), rng)[0].reshape(200, 64)
    t0 = time.process_time()
    for i in range(200):
        cs.add(i % 64, x[i])
    per_batch_one_arm = (time.process_time() - t0) / 200
    p = make_policy("eb_tc", 1000, B, seed=0, delta=DELTA)
    acts = np.arange(64)
    t0 = time.process_time()
    for i in range(100):
        p.update_many(acts, list(x[i].reshape(64, 1)))
    per_batch_64_arms = (time.process_time() - t0) / 100
    return {
        "rows": rows,
        "mean": 0.12,
        "cpu_ms_64_rewards_one_arm": 1e3 * per_batch_one_arm,
        "cpu_ms_64_rewards_64_arms": 1e3 * per_batch_64_arms,
    }


def fixed_confidence(args: tuple[str, tuple, int, int, int, int]) -> dict[str, Any]:
    """One chunk of runs: samples to the certified stop and whether the answer is ε-good."""
    policy, spec, first, runs, in_flight, cap_per_arm = args
    arms = make_arms(spec)
    K = arms.num_arms
    mu = arms.means
    best = float(mu.max())
    samples, wrong, stopped = [], [], []
    cap = max(cap_per_arm * K, 200_000)
    cpu0 = time.process_time()
    for r in range(first, first + runs):
        rng = np.random.default_rng([r, 99])
        name, params = VARIANTS.get(policy, (policy, {}))
        p = make_policy(name, K, B, seed=r, delta=DELTA, epsilon_rel=EPS, **params)
        t = 0
        pending: list[tuple[np.ndarray, list[np.ndarray]]] = []
        while t < cap and not p.confidence_reached() and p.num_active > 1:
            if in_flight:  # 4 batches of 16 out; one returns, in random order, then refill
                while len(pending) < 4:
                    acts = p.actions(16)
                    if acts.size == 0:
                        break
                    res = arms.pull(acts[:, 0], acts[:, 1], rng)
                    pending.append((acts[:, 0], res))
                    t += int(acts[:, 1].sum())
                if not pending:
                    break
                a, res = pending.pop(int(rng.integers(len(pending))))
                p.update_many(a, res)
            else:
                acts = p.actions(64)
                res = arms.pull(acts[:, 0], acts[:, 1], rng)
                p.update_many(acts[:, 0], res)
                t += int(acts[:, 1].sum())
        done = p.confidence_reached() or p.num_active == 1
        stopped.append(done)
        samples.append(t)
        wrong.append(bool(done and mu[p.recommendation()] < (1 - EPS) * best))
    return {
        "samples": samples,
        "wrong": wrong,
        "stopped": stopped,
        "cpu_s": time.process_time() - cpu0,
    }


def fixed_budget(args: tuple[str, tuple, int, int]) -> dict[str, Any]:
    policy, spec, runs, budget = args
    arms = make_arms(spec)
    K = arms.num_arms
    mu = arms.means
    best = float(mu.max())
    good = {0.01: 0, 0.05: 0, 0.10: 0}
    for r in range(runs):
        rng = np.random.default_rng([r, 7])
        p = make_policy(policy, K, B, seed=r, delta=DELTA)
        t = 0
        while t < budget and p.num_active > 1:
            acts = p.actions(min(64, budget - t))
            if acts.size == 0:
                break
            p.update_many(acts[:, 0], arms.pull(acts[:, 0], acts[:, 1], rng))
            t += int(acts[:, 1].sum())
        rec = p.recommendation()
        for e in good:
            good[e] += bool(mu[rec] >= (1 - e) * best)
    return {f"{e:g}": good[e] / runs for e in good}


def _chunks(policy: str, spec: tuple, runs: int, in_flight: int, size: int, cap: int) -> list:
    return [(policy, spec, s, min(size, runs - s), in_flight, cap) for s in range(0, runs, size)]


def _merge(parts: list[dict[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {k: [] for k in ("samples", "wrong", "stopped")}
    for p in parts:
        for k in out:
            out[k] += p[k]
    out["cpu_s"] = sum(p["cpu_s"] for p in parts)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", type=int, default=10, help="runs per new policy, main instance")
    ap.add_argument("--lucb-runs", type=int, default=3, help="runs of today's lucb")
    ap.add_argument("--arms", type=int, default=300)
    ap.add_argument("--instances", type=str, default="1", help="generated instance seeds")
    ap.add_argument(
        "--tables",
        type=str,
        default="measuring_cup,water_bottle,stapler,tape_roll",
        help="Fig. 8 replay tables in bench/data (missing ones are skipped)",
    )
    ap.add_argument("--err-runs", type=int, default=1000, help="runs on the error-rate instance")
    ap.add_argument("--lucb-err-runs", type=int, default=200, help="lucb runs on it")
    ap.add_argument("--err-runs-tc", type=int, default=0, help="eb_tc runs on it (0: --err-runs)")
    ap.add_argument("--fb-policies", default="eb_tc,lucb_betting,top_two_thompson,lucb,uniform")
    ap.add_argument("--fb-tables", type=int, default=1, help="tables with fixed-budget rows")
    ap.add_argument(
        "--cap-per-arm", type=int, default=3000, help="samples per arm before giving up"
    )
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--budget-runs", type=int, default=50)
    ap.add_argument("--width-reps", type=int, default=100, help="samples per width cell")
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--fc-only", action="store_true", help="only the many-run replay table")
    ap.add_argument(
        "--fc-objects", default="water_bottle,measuring_cup,stapler,tape_roll,gen0,gen1,gen2,gen3"
    )
    ap.add_argument("--fc-runs", default="lucb_betting=1000,eb_tc=1000,lucb=1")
    ap.add_argument("--fc-chunk", type=int, default=10, help="runs per chunk")
    ap.add_argument("--zi-widths", action="store_true", help="only item 6's width table")
    a = ap.parse_args(argv)
    if a.zi_widths:
        RESULTS.mkdir(exist_ok=True)
        text = "\n".join(zi_report(zero_inflated_widths(a.width_reps))) + "\n"
        (RESULTS / "certify_zi.md").write_text(text)
        print(text)
        return 0
    if a.fc_only:
        return fc_only(a)
    if a.quick:
        a.runs, a.lucb_runs, a.budget_runs, a.arms, a.err_runs = 2, 1, 5, 50, 20
        a.lucb_err_runs, a.tables, a.width_reps = 10, "", 50
    insts = [int(s) for s in a.instances.split(",")]
    tables = [t for t in a.tables.split(",") if t and (DATA / f"{t}.npz").exists()]
    RESULTS.mkdir(exist_ok=True)
    out: dict[str, Any] = {"widths": widths(a.width_reps), "fc": [], "fb": []}
    jobs = []
    new = ("lucb_betting", "eb_tc")
    with ProcessPoolExecutor(a.jobs) as ex:
        specs = [(f"generated #{i}", ("gen", a.arms, i)) for i in insts]
        specs += [(t, ("table", t)) for t in tables]
        plan = []
        for name, spec in specs:
            plan.append((name, spec, "lucb", a.lucb_runs, 0))
            plan += [(name, spec, pol, a.runs, 0) for pol in new]
            if spec[0] == "gen":
                plan.append((name, spec, "eb_tc", a.runs, 1))
        plan.append(("tight (10 arms)", ("tight",), "lucb_betting", a.err_runs, 0))
        plan.append(("tight (10 arms)", ("tight",), "eb_tc", a.err_runs_tc or a.err_runs, 0))
        plan.append(("tight (10 arms)", ("tight",), "lucb", a.lucb_err_runs, 0))
        for name, spec, pol, runs, fl in plan:
            size = 50 if spec[0] == "tight" else 2
            chunks = _chunks(pol, spec, runs, fl, size, a.cap_per_arm)
            futs = [ex.submit(fixed_confidence, c) for c in chunks]
            key = {
                "policy": pol,
                "instance": name,
                "arms": make_arms(spec).num_arms,
                "in_flight": fl,
            }
            jobs.append(("fc", key, futs))
        for name, spec in specs[:1] + specs[len(insts) : len(insts) + a.fb_tables]:
            K = make_arms(spec).num_arms
            for pol in a.fb_policies.split(","):
                for per_arm in (2, 10):
                    args = (pol, spec, a.budget_runs, per_arm * K)
                    key = {"policy": pol, "instance": name, "budget": per_arm * K}
                    jobs.append(("fb", key, [ex.submit(fixed_budget, args)]))
        out["command"] = " ".join([Path(sys.argv[0]).name, *(argv or sys.argv[1:])])
        out["arms"] = a.arms
        out["machine"] = f"{platform.node()} {platform.machine()}, {os.cpu_count()} cores (shared)"
        for kind, key, futs in jobs:
            res = [f.result() for f in futs]
            out[kind].append({**key, **(_merge(res) if kind == "fc" else res[0])})
            print(kind, key, "done", flush=True)
            (RESULTS / "certify.md").write_text(report(out))  # partial results as they come
    out["machine"] = (
        f"{platform.node()} {platform.machine()}, {os.cpu_count()} cores (shared with other jobs)"
    )
    out["command"] = " ".join([Path(sys.argv[0]).name, *(argv or sys.argv[1:])])
    out["arms"] = a.arms
    (RESULTS / "certify.json").write_text(json.dumps(out))
    (RESULTS / "certify.md").write_text(report(out))
    print(report(out))
    return 0


def report(out: dict[str, Any]) -> str:
    w = out["widths"]
    lines = [
        "# Certify sooner (issue #16)",
        "",
        f"Command: `{out['command']}`; {out['machine']}. K = {out['arms']} generated arms.",
        "",
        f"## Interval width, one arm with E[Q] = {w['mean']} (70 % zeros), K = 1000, δ = 0.05",
        "",
        "| n | empirical Bernstein (today) | "
        + " | ".join(WIDTH_VARIANTS)
        + " | ratio (today / last) |",
        "|---|---|" + "---|" * len(WIDTH_VARIANTS) + "---|",
    ]
    last = list(WIDTH_VARIANTS)[-1]
    for r in w["rows"]:
        cells = " | ".join(f"{r[k]:.4f}" for k in WIDTH_VARIANTS)
        lines.append(f"| {r['n']:,} | {r['eb']:.4f} | {cells} | {r['eb'] / r[last]:.1f}× |")
    lines += [
        "",
        f"Refresh cost (CPU): {w['cpu_ms_64_rewards_one_arm']:.2f} ms for 64 rewards of one arm, "
        f"{w['cpu_ms_64_rewards_64_arms']:.2f} ms for a batch of 64 arms × 1 reward "
        "(eb_tc update_many).",
        "",
        "## Fixed confidence: ε = 10 % relative, δ = 0.05",
        "",
        "| instance | K | policy | pulls in flight | runs | median samples | vs lucb | stopped "
        "| wrong | CP 95 % upper |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    base = {
        (r["instance"], r["arms"]): float(np.median(r["samples"]))
        for r in out["fc"]
        if r["policy"] == "lucb"
    }
    for r in out["fc"]:
        n, k = len(r["samples"]), int(sum(r["wrong"]))
        med = float(np.median(r["samples"]))
        fl = "4×16, random order" if r["in_flight"] else "batches of 64"
        ref = base.get((r["instance"], r["arms"]))
        ratio = f"{ref / med:.1f}×" if ref else "–"
        lines.append(
            f"| {r['instance']} | {r['arms']} | `{r['policy']}` | {fl} | {n} | {med:,.0f} | "
            f"{ratio} | {sum(r['stopped'])}/{n} | {k} | "
            f"{clopper_pearson_upper(k, n):.4f} |"
        )
    lines += [
        "",
        "## Fixed budget: P(ε-good) of the recommendation, no target",
        "",
        "| instance | budget | policy | ε = 1 % | ε = 5 % | ε = 10 % |",
        "|---|---|---|---|---|---|",
    ]
    for r in out["fb"]:
        lines.append(
            f"| {r['instance']} | {r['budget']:,} | `{r['policy']}` | {r['0.01']:.2f} | "
            f"{r['0.05']:.2f} | {r['0.1']:.2f} |"
        )
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    sys.exit(main())
