"""Best-arm identification benchmark (paper Fig. 8): simple regret and P(ε-good) vs samples.

Run from the repository root, after ``bench/make_reward_tables.py``, in the
background on a shared machine (the full run takes about an hour on 2 cores)::

    nice .venv/bin/python bench/bench_policies.py [--runs 100] [--jobs 2] \
        [--objects measuring_cup,water_bottle,stapler] [--policies a,b] [--quick]

    .venv/bin/python bench/bench_policies.py --report-only   # redraw from saved runs

What it does, per object (a reward table: 1000 grasp plans × 5000 stored
Ferrari–Canny qualities; ground truth ``E[Q]`` = the stored row mean):

* **Replay.** A pull of arm i draws one of its stored qualities uniformly with
  replacement (bootstrap), so the replayed arm's expected reward is exactly the
  ground truth and runs need no GPIS work.
* **Anytime curves.** ``--runs`` seeded runs per policy configuration, all runs
  of a configuration advanced in lockstep over a geometric grid of sample
  counts. At each grid point the recommended arm under every recommendation rule
  is recorded: simple regret = ``E[Q*] - E[Q_rec]``, ε-good means
  ``E[Q_rec] ≥ (1 - ε) E[Q*]`` for ε = 1 % and 5 %. A configuration stops early
  once P(ε-good) ≥ 0.95 has held for both ε over a factor of two in samples
  (or at its horizon, or when every run has one arm left).
* **Sequential (batch 1).** Pull-by-pull policies are asked for one pull and
  told its reward before the next. Uniform, sequential halving and the
  elimination family are driven a round at a time (one pull per active arm,
  then the updates, as the paper does; their allocation is the same either
  way), with at least 64 pulls per step once fewer arms are left, so the last
  near-tied arms do not cost a Python step per pull.
* **Simulated parallel workers.** ``--parallel 16,64``: that many pulls in
  flight as 4 batches of W/4; each batch comes back after an Exp(1) delay, so
  in random order, and is immediately replaced by a new request.
* **Fixed confidence.** Policies with valid bounds run with
  ``epsilon_rel = --fc-epsilon`` and ``delta = --fc-delta`` until they certify
  an arm (synchronous batches of 64 pulls, which does not affect validity),
  ``--fc-runs`` runs each (``lucb``, ``lucb_betting``, ``eb_tc``,
  ``anytime_elimination``); the rate of answers that are not ε-good is compared
  with delta, with its Clopper–Pearson bound (``bench_certify.fc_table``).

Writes ``bench/results/policies.md`` (tables), ``bench/results/policies_<object>.png``
and ``bench/results/policies_parallel.png``, and the raw curves of every
job to ``bench/results/runs/`` (ignored by git). A job whose results are saved is
not run again (``--force`` reruns), so an interrupted benchmark resumes, and
jobs can be run in several invocations and reported together.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import datetime
import heapq
import json
import logging
import math
import platform
import sys
import time
import zlib
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from bench_certify import fc_table
from policies_output import DEFAULT_LABEL, EPSILONS, TARGET, load_runs, plot, save_runs

from graspbandit.service.policies import DEFAULT_POLICY, RECOMMENDATION_RULES, make_policy
from graspbandit.service.rewards import RewardTable, ZeroInflatedArms

HERE = Path(__file__).resolve().parent
DATA = HERE / "data"
RESULTS = HERE / "results"
GRID_RATIO = 1.12
STABLE_FACTOR = 2.0
MIN_STEP = 64
log = logging.getLogger("bench_policies")


@dataclass(frozen=True)
class Config:
    """One policy configuration of the benchmark."""

    label: str
    policy: str
    params: dict[str, Any] = field(default_factory=dict)
    drive: str = "pull"  # "pull": one at a time; "round": a round over the active set
    horizon: int = 200_000


CONFIGS: dict[str, Config] = {
    c.label: c
    for c in (
        Config("uniform", "uniform", drive="round", horizon=100_000_000),
        Config(
            "successive_elimination", "successive_elimination", drive="round", horizon=5_000_000
        ),
        Config("anytime_elimination", "anytime_elimination", drive="round", horizon=2_000_000),
        Config("lucb", "lucb", horizon=40_000),
        Config("sequential_halving", "sequential_halving", drive="round", horizon=2_000_000),
        Config("top_two_thompson", "top_two_thompson", horizon=400_000),
        # Fixed-confidence policies of issue #16 (betting confidence sequences).
        Config("lucb_betting", "lucb_betting", horizon=400_000),
        Config("eb_tc", "eb_tc", horizon=400_000),
        # Tuning variants of the default (not run unless named in --policies).
        Config("top_two_thompson_w05", "top_two_thompson", {"prior_weight": 0.5}, horizon=400_000),
        Config("top_two_thompson_w1", "top_two_thompson", {"prior_weight": 1.0}, horizon=400_000),
        Config(
            "top_two_thompson_bound",
            "top_two_thompson",
            {"prior": "bound", "prior_weight": 1.0},
            horizon=400_000,
        ),
    )
}
DEFAULT_CONFIGS = (
    "uniform",
    "successive_elimination",
    "anytime_elimination",
    "lucb",
    "sequential_halving",
    "top_two_thompson",
)
FIXED_CONFIDENCE = ("lucb", "lucb_betting", "eb_tc", "anytime_elimination")
DEFAULT_OBJECTS = ("measuring_cup", "water_bottle", "stapler")


def load_table(name: str) -> RewardTable:
    """A stored table, or ``synthetic:<seed>`` (a zero-inflated instance, for smoke runs)."""
    if name.startswith("synthetic"):
        seed = int(name.partition(":")[2] or 0)
        arms = ZeroInflatedArms.random(1000, np.random.default_rng(seed), best_gap=0.02)
        samples = np.stack(
            arms.pull(np.arange(1000), np.full(1000, 2000), np.random.default_rng(seed + 1))
        ).astype(np.float32)
        return RewardTable(samples, arms.reward_bound, {"object": name})
    path = DATA / f"{name}.npz"
    if not path.exists():
        raise SystemExit(f"{path} is missing: run bench/make_reward_tables.py first")
    return RewardTable.load(path)


def grid(horizon: int, start: int = 100) -> np.ndarray:
    """Geometric grid of sample counts from ``start`` to ``horizon`` (inclusive)."""
    n = math.ceil(math.log(horizon / start) / math.log(GRID_RATIO)) + 1
    g = np.unique(np.round(start * GRID_RATIO ** np.arange(n)).astype(np.int64))
    return np.append(g[g < horizon], horizon)


class Run:
    """One seeded run: a policy, its replay stream, and its completed samples."""

    def __init__(
        self,
        cfg: Config,
        table: RewardTable,
        seed: np.random.SeedSequence,
        parallel: int,
        batches: int,
    ) -> None:
        pseed, dseed = seed.spawn(2)
        self.p = make_policy(
            cfg.policy, table.num_arms, table.reward_bound, seed=pseed, **cfg.params
        )
        self.rng = np.random.default_rng(dseed)
        self.S = table.samples
        self.cfg = cfg
        self.t = 0
        self.parallel = parallel
        self.batch = max(1, parallel // batches)
        self.clock = 0.0
        self.heap: list[tuple[float, int, np.ndarray, list[np.ndarray]]] = []
        self.seq = 0
        if parallel > 1:
            for _ in range(batches):
                self._request()

    @property
    def finished(self) -> bool:
        return (
            self.cfg.drive == "round"
            and self.p.name != "uniform"
            and self.p.name != "sequential_halving"
            and self.p.num_active == 1
        )

    def _bootstrap(self, acts: np.ndarray) -> list[np.ndarray]:
        owner = np.repeat(acts[:, 0], acts[:, 1])
        flat = self.S[owner, self.rng.integers(self.S.shape[1], size=owner.size)]
        return np.split(flat, np.cumsum(acts[:, 1])[:-1])

    def _request(self) -> None:
        acts = self.p.actions(self.batch)
        done = self.clock + float(self.rng.exponential())
        heapq.heappush(self.heap, (done, self.seq, acts, self._bootstrap(acts)))
        self.seq += 1

    def advance(self, target: int) -> None:
        if self.parallel > 1:
            while self.t < target:
                self.clock, _, acts, rewards = heapq.heappop(self.heap)
                self.p.update_many(acts[:, 0], rewards)
                self.t += int(acts[:, 1].sum())
                self._request()
        elif self.cfg.drive == "pull":
            cols = self.rng.integers(self.S.shape[1], size=max(0, target - self.t))
            S, p = self.S, self.p
            for col in cols.tolist():
                arm = int(p.actions(1)[0, 0])
                p.update(arm, S[arm, col : col + 1])
            self.t = max(self.t, target)
        else:
            while self.t < target and not self.finished:
                # A round: one pull per active arm (64 for uniform, which never
                # eliminates), but at least MIN_STEP pulls once few arms are left.
                per_round = max(
                    MIN_STEP, self.p.num_active * (64 if self.p.name == "uniform" else 1)
                )
                acts = self.p.actions(min(per_round, target - self.t))
                if acts.shape[0] == 0:
                    break
                self.p.update_many(acts[:, 0], self._bootstrap(acts))
                self.t += int(acts[:, 1].sum())

    def recommendations(self) -> list[int]:
        return [self.p.recommendation(rule) for rule in RECOMMENDATION_RULES]


def _stable(ok: np.ndarray, checks: np.ndarray) -> bool:
    """Whether ``ok`` (per grid point) has held over the last factor STABLE_FACTOR."""
    if not ok[-1]:
        return False
    bad = np.flatnonzero(~ok)
    since = checks[bad[-1] + 1] if bad.size else checks[0]
    return checks[-1] >= STABLE_FACTOR * since


def run_config(
    obj: str, label: str, runs: int, seed: int, parallel: int, batches: int, horizon_scale: float
) -> dict[str, Any]:
    """All runs of one configuration on one object, in lockstep; returns the curves."""
    cfg = CONFIGS[label]
    table = load_table(obj)
    mu = table.means
    best = float(mu.max())
    horizon = max(2000, int(cfg.horizon * horizon_scale))
    checks = grid(horizon)
    base = np.random.SeedSequence([seed, zlib.crc32(obj.encode())])
    all_runs = [
        Run(cfg, table, np.random.SeedSequence(base.entropy, spawn_key=(r,)), parallel, batches)
        for r in range(runs)
    ]
    R = len(RECOMMENDATION_RULES)
    recs = np.zeros((runs, checks.size, R), dtype=np.int32)
    rule = RECOMMENDATION_RULES.index(all_runs[0].p.recommend)
    t0 = time.perf_counter()
    last = checks.size
    for c, target in enumerate(checks):
        for i, run in enumerate(all_runs):
            run.advance(int(target))
            recs[i, c] = run.recommendations()
        good = [mu[recs[:, : c + 1, rule]] >= (1 - e) * best for e in EPSILONS]
        ok = [g.mean(axis=0) >= TARGET for g in good]
        if all(_stable(o, checks[: c + 1]) for o in ok) or all(r.finished for r in all_runs):
            last = c + 1
            if all(r.finished for r in all_runs):
                recs[:, last:] = recs[:, c : c + 1]
                last = checks.size
            break
    best_arm = int(np.argmax(mu))
    extra: dict[str, Any] = {}
    if cfg.policy in ("successive_elimination", "anytime_elimination"):
        good5 = mu >= (1 - EPSILONS[1]) * best
        good1 = mu >= (1 - EPSILONS[0]) * best
        extra = {
            "best_dropped": float(np.mean([not r.p.active_[best_arm] for r in all_runs])),
            "no_good1_left": float(np.mean([not r.p.active_[good1].any() for r in all_runs])),
            "no_good5_left": float(np.mean([not r.p.active_[good5].any() for r in all_runs])),
            "final_samples": float(np.mean([r.t for r in all_runs])),
        }
    dt = time.perf_counter() - t0
    log.info(
        "%s %s parallel=%d: %d runs to %d samples in %.0f s",
        obj,
        label,
        parallel,
        runs,
        checks[last - 1],
        dt,
    )
    return {
        "object": obj,
        "label": label,
        "parallel": parallel,
        "checks": checks[:last],
        "recs": recs[:, :last],
        "rule": rule,
        "seconds": dt,
        **extra,
    }


def run_fixed_confidence(
    obj: str, label: str, runs: int, seed: int, epsilon: float, delta: float, cap: int
) -> dict[str, Any]:
    """Runs stopping on the valid bounds: samples used and whether the answer was ε-good."""
    cfg = CONFIGS[label]
    table = load_table(obj)
    mu = table.means
    best = float(mu.max())
    base = np.random.SeedSequence([seed, zlib.crc32(obj.encode()), 7])
    samples, wrong, stopped = [], [], []
    t0, cpu0 = time.perf_counter(), time.process_time()
    for r in range(runs):
        pseed, dseed = np.random.SeedSequence(base.entropy, spawn_key=(r,)).spawn(2)
        p = make_policy(
            cfg.policy,
            table.num_arms,
            table.reward_bound,
            seed=pseed,
            epsilon_rel=epsilon,
            delta=delta,
            **cfg.params,
        )
        rng = np.random.default_rng(dseed)
        t = 0
        while t < cap and not p.confidence_reached() and p.num_active > 1:
            acts = p.actions(64)
            owner = np.repeat(acts[:, 0], acts[:, 1])
            flat = table.samples[owner, rng.integers(table.samples.shape[1], size=owner.size)]
            p.update_many(acts[:, 0], np.split(flat, np.cumsum(acts[:, 1])[:-1]))
            t += owner.size
        done = p.confidence_reached() or p.num_active == 1
        stopped.append(done)
        samples.append(t)
        wrong.append(bool(done and mu[p.recommendation()] < (1 - epsilon) * best))
    dt = time.perf_counter() - t0
    log.info("%s %s fixed confidence: %d runs in %.0f s", obj, label, runs, dt)
    return {
        "object": obj,
        "label": label,
        "samples": np.array(samples),
        "wrong": np.array(wrong),
        "stopped": np.array(stopped),
        "arms": table.num_arms,
        "cpu_s": time.process_time() - cpu0,
        "epsilon": epsilon,
        "delta": delta,
        "cap": cap,
        "seconds": dt,
    }


# ----------------------------------------------------------------- analysis
def samples_to_target(
    res: dict[str, Any], mu: np.ndarray, epsilon: float, rule: int | None = None
) -> float:
    """First grid point from which P(ε-good) ≥ TARGET holds to the end; inf if never."""
    rule = res["rule"] if rule is None else rule
    good = mu[res["recs"][:, :, rule]] >= (1 - epsilon) * mu.max()
    ok = good.mean(axis=0) >= TARGET
    if not ok[-1]:
        return math.inf
    bad = np.flatnonzero(~ok)
    return float(res["checks"][bad[-1] + 1] if bad.size else res["checks"][0])


def _fmt_n(n: float, end: float) -> str:
    if math.isinf(n):
        return f"> {end:,.0f}"
    return f"{n:,.0f}"


def _ratio(u: float, p: float, u_end: float, p_end: float) -> str:
    if math.isinf(p):
        return "—" if math.isinf(u) else f"< {u / p_end:.2g}×"
    if math.isinf(u):
        return f"> {u_end / p:.0f}×"
    return f"{u / p:.1f}×" if u / p < 10 else f"{u / p:.0f}×"


def report(
    results: list[dict[str, Any]],
    fc: list[dict[str, Any]],
    args: argparse.Namespace,
    tables: dict[str, RewardTable],
) -> str:
    objects = list(dict.fromkeys(r["object"] for r in results))
    seq = {(r["object"], r["label"]): r for r in results if r["parallel"] == 1}
    par = {(r["object"], r["parallel"]): r for r in results if r["label"] == DEFAULT_LABEL}
    labels = [lb for lb in CONFIGS if any((o, lb) in seq for o in objects)]
    lines = [
        "# Best-arm identification benchmark (paper Fig. 8)",
        "",
        f"Generated by `bench/bench_policies.py` on {datetime.date.today()}: "
        f"{platform.processor() or platform.machine()}, Python {platform.python_version()}, "
        f"numpy {np.__version__}. {args.runs} seeded runs per configuration, bootstrap "
        f"replay of stored rewards (ground truth = stored mean of "
        f"{next(iter(tables.values())).samples.shape[1]} samples per arm). "
        f"Default policy: `{DEFAULT_POLICY}`.",
        "",
        "## Instances",
        "",
        "| object | arms | best E[Q] | runner-up | 1 %-good arms | 5 %-good arms | "
        "zero rewards | observed cells |",
        "|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for o in objects:
        mu = tables[o].means
        top = np.sort(mu)[::-1]
        lines.append(
            f"| {o} | {mu.size} | {top[0]:.4f} | {top[1]:.4f} "
            f"({100 * (1 - top[1] / top[0]):.1f} % below) | {(mu >= 0.99 * top[0]).sum()} | "
            f"{(mu >= 0.95 * top[0]).sum()} | {100 * (tables[o].samples == 0).mean():.0f} % | "
            f"{100 * tables[o].meta.get('observed_fraction', float('nan')):.0f} % |"
        )
    lines += [
        "",
        "## Samples until P(recommendation is ε-good) ≥ 0.95",
        "",
        "Sequential (one pull at a time), each policy's own recommendation rule; "
        "in brackets: how many times fewer samples than `uniform`. "
        '"> N": not reached by the end of that configuration\'s runs.',
        "",
    ]
    head = (
        "| policy | "
        + " | ".join(f"{o} ε={int(e * 100)} %" for o in objects for e in EPSILONS)
        + " | geo-mean ratio |"
    )
    lines += [head, "|---|" + "---:|" * (len(objects) * len(EPSILONS) + 1)]
    summary: dict[str, list[float]] = {}
    for lb in labels:
        cells, logs = [], []
        never = 0
        for o in objects:
            mu = tables[o].means
            for e in EPSILONS:
                r, u = seq.get((o, lb)), seq.get((o, "uniform"))
                if r is None:
                    cells.append("")
                    continue
                n = samples_to_target(r, mu, e)
                never += math.isinf(n)
                end = float(r["checks"][-1])
                cell = _fmt_n(n, end)
                if u is not None and lb != "uniform":
                    un = samples_to_target(u, mu, e)
                    cell += f" ({_ratio(un, n, float(u['checks'][-1]), end)})"
                    if not (math.isinf(un) or math.isinf(n)):
                        logs.append(math.log(un / n))
                    elif math.isinf(un) and not math.isinf(n):
                        logs.append(math.log(float(u["checks"][-1]) / n))  # a lower bound
                cells.append(cell)
        gm = f"{math.exp(np.mean(logs)):.0f}×" if logs and lb != "uniform" else ""
        if never and lb != "uniform":  # a mean over the reached cells alone would flatter it
            gm = f"— (not reached in {never} of {len(objects) * len(EPSILONS)})"
        summary[lb] = logs
        lines.append(f"| `{lb}` | " + " | ".join(cells) + f" | {gm} |")
    lines += [
        "",
        "Geometric mean over the objects and both ε; where `uniform` did not "
        "reach the target its horizon is used, so those ratios are lower bounds.",
        "",
    ]

    d = seq.get
    lines += [
        "## Recommendation rules",
        "",
        "Samples to P(ε-good) ≥ 0.95 when the same runs name their arm by each rule "
        "(`mean`: highest empirical mean; `lcb`: highest valid lower bound; "
        "`most_pulled`: most pulls).",
        "",
        "| policy | object | ε | " + " | ".join(RECOMMENDATION_RULES) + " |",
        "|---|---|---:|" + "---:|" * len(RECOMMENDATION_RULES),
    ]
    for lb in labels:
        if lb in ("uniform", "successive_elimination"):
            continue
        for o in objects:
            r = d((o, lb))
            if r is None:
                continue
            for e in EPSILONS:
                cells = [
                    _fmt_n(samples_to_target(r, tables[o].means, e, k), float(r["checks"][-1]))
                    for k in range(len(RECOMMENDATION_RULES))
                ]
                lines.append(f"| `{lb}` | {o} | {int(e * 100)} % | " + " | ".join(cells) + " |")

    if par:
        ps = sorted({p for (_, p) in par})
        lines += [
            "",
            f"## Parallel workers (`{DEFAULT_LABEL}`)",
            "",
            "W pulls in flight as 4 batches of W/4, each returned after an Exp(1) "
            "delay (random order). Samples to P(ε-good) ≥ 0.95, and the ratio to W = 1.",
            "",
            "| object | ε | " + " | ".join(f"W = {p}" for p in ps) + " |",
            "|---|---:|" + "---:|" * len(ps),
        ]
        for o in objects:
            for e in EPSILONS:
                mu = tables[o].means
                base = samples_to_target(par[(o, 1)], mu, e) if (o, 1) in par else math.nan
                cells = []
                for p in ps:
                    r = par.get((o, p))
                    if r is None:
                        cells.append("")
                        continue
                    n = samples_to_target(r, mu, e)
                    cell = _fmt_n(n, float(r["checks"][-1]))
                    if p != 1 and math.isfinite(n) and math.isfinite(base):
                        cell += f" ({n / base:.2f}×)"
                    cells.append(cell)
                lines.append(f"| {o} | {int(e * 100)} % | " + " | ".join(cells) + " |")

    if fc:
        lines += [
            "",
            "## Fixed confidence",
            "",
            f"Stop when the valid bounds certify the recommendation ε-good "
            f"(ε = {int(fc[0]['epsilon'] * 100)} % relative, δ = {fc[0]['delta']}), or "
            f"at {fc[0]['cap']:,} samples; synchronous batches of 64 pulls.",
            "",
            *fc_table([{**f, "instance": f["object"], "policy": f["label"]} for f in fc]),
        ]

    se = [
        (o, d((o, "successive_elimination")))
        for o in objects
        if d((o, "successive_elimination")) is not None
    ]
    if se:
        lines += [
            "",
            "## What paper-faithful elimination costs",
            "",
            "`successive_elimination` (n_init = 2, 1.96·σ̂/√n), run to one arm left; "
            "`anytime_elimination` for comparison at the end of its runs.",
            "",
            "| object | policy | discarded the best arm | no 1 %-good arm left | "
            "no 5 %-good arm left | mean samples used |",
            "|---|---|---:|---:|---:|---:|",
        ]
        for o, r in se:
            for lb, rr in (
                ("successive_elimination", r),
                ("anytime_elimination", d((o, "anytime_elimination"))),
            ):
                if rr is None:
                    continue
                lines.append(
                    f"| {o} | `{lb}` | {100 * rr['best_dropped']:.0f} % | "
                    f"{100 * rr['no_good1_left']:.0f} % | "
                    f"{100 * rr['no_good5_left']:.0f} % | {rr['final_samples']:,.0f} |"
                )
    lines += [
        "",
        "Figures: "
        + ", ".join(f"`policies_{o}.png`" for o in objects)
        + (", `policies_parallel.png`" if par else "")
        + ".",
        "",
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--objects", default=",".join(DEFAULT_OBJECTS))
    p.add_argument(
        "--policies",
        default=",".join(DEFAULT_CONFIGS),
        help=f"configuration labels, from {', '.join(CONFIGS)}",
    )
    p.add_argument("--runs", type=int, default=100)
    p.add_argument(
        "--parallel", default="16,64", help="pulls in flight for the default policy ('' for none)"
    )
    p.add_argument("--batches", type=int, default=4, help="batches in flight (parallel runs)")
    p.add_argument(
        "--horizon-scale", type=float, default=1.0, help="multiplies every configuration's horizon"
    )
    p.add_argument("--fc-policies", default=",".join(FIXED_CONFIDENCE))
    p.add_argument("--fc-epsilon", type=float, default=0.1)
    p.add_argument("--fc-delta", type=float, default=0.05)
    p.add_argument("--fc-cap", type=int, default=1_000_000)
    p.add_argument("--fc-runs", type=int, default=0, help="fixed-confidence runs (0: --runs)")
    p.add_argument("--seed", type=int, default=8)
    p.add_argument("--jobs", type=int, default=1, help="worker processes")
    p.add_argument(
        "--quick", action="store_true", help="smoke run: 8 runs, horizons / 20, one object"
    )
    p.add_argument("--out", type=Path, default=RESULTS)
    p.add_argument(
        "--report-only", action="store_true", help="redraw tables and figures from the saved runs"
    )
    p.add_argument("--force", action="store_true", help="rerun jobs that have saved results")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s")
    if args.quick:
        args.runs, args.horizon_scale = 8, args.horizon_scale / 20
        args.objects = args.objects.split(",")[0]
        args.fc_cap = 200_000
        args.out = args.out / "quick"
    args.out.mkdir(parents=True, exist_ok=True)
    cache = args.out / "runs"
    cache.mkdir(exist_ok=True)
    objects = [s for s in args.objects.split(",") if s]
    labels = [s for s in args.policies.split(",") if s]
    fc_labels = [s for s in args.fc_policies.split(",") if s]
    unknown = set(labels + fc_labels) - set(CONFIGS)
    if unknown:
        raise SystemExit(f"unknown configurations {sorted(unknown)}; known: {list(CONFIGS)}")
    pars = [int(s) for s in args.parallel.split(",") if s]
    jobs = [("c", o, lb, 1) for o in objects for lb in labels]
    jobs += [("c", o, DEFAULT_LABEL, w) for o in objects for w in pars]
    jobs += [("f", o, lb, 0) for o in objects for lb in fc_labels]
    tag = f"runs{args.runs}_seed{args.seed}_h{args.horizon_scale:g}"

    fc_tag = f"eps{args.fc_epsilon:g}_delta{args.fc_delta:g}_cap{args.fc_cap}_n{args.fc_runs}"

    def path(kind: str, o: str, lb: str, w: int) -> Path:
        return cache / f"{kind}__{o}__{lb}__W{w}__{tag}{'_' + fc_tag if kind == 'f' else ''}.npz"

    if not args.report_only:
        todo = [j for j in jobs if args.force or not path(*j).exists()]
        # Longest first, so the workers finish together.
        todo.sort(key=lambda j: -(CONFIGS[j[2]].horizon * (1 if j[3] <= 1 else 0.3)))
        log.info(
            "%d of %d jobs to run (%d cached in %s)",
            len(todo),
            len(jobs),
            len(jobs) - len(todo),
            cache,
        )
        with ProcessPoolExecutor(max_workers=args.jobs) as pool:
            futs = {}
            for j in todo:
                kind, o, lb, w = j
                if kind == "c":
                    fut = pool.submit(
                        run_config, o, lb, args.runs, args.seed, w, args.batches, args.horizon_scale
                    )
                else:
                    fut = pool.submit(
                        run_fixed_confidence,
                        o,
                        lb,
                        args.fc_runs or args.runs,
                        args.seed,
                        args.fc_epsilon,
                        args.fc_delta,
                        args.fc_cap,
                    )
                futs[fut] = j
            for fut in as_completed(futs):
                save_runs(path(*futs[fut]), [fut.result()], [])
    results: list[dict[str, Any]] = []
    fc: list[dict[str, Any]] = []
    for j in jobs:
        if path(*j).exists():
            res, _ = load_runs(path(*j))
            (results if j[0] == "c" else fc).extend(res)
        else:
            log.warning("no results for %s", j)
    objects = [o for o in objects if any(r["object"] == o for r in results)]
    tables = {o: load_table(o) for o in objects}
    text = report(results, fc, args, tables)
    md = args.out / "policies.md"
    md.write_text(text)
    plot(results, tables, args.out)
    print(text)
    meta = {"runs": args.runs, "objects": objects, "written": str(md)}
    log.info("done: %s", json.dumps(meta))
    return 0


if __name__ == "__main__":
    sys.exit(main())
