"""Batch-size rows of the Fig. 8 benchmark (issue #15 item 1): does a policy's answer depend
on how its pulls are batched?

Run from the repository root, after ``bench/make_reward_tables.py``, in the background on a
shared machine::

    nice .venv/bin/python bench/policies_batch.py [--runs 20] [--jobs 2] \
        [--batches 1,256,1024,4096,16384,65536] [--policies a,b] [--objects a,b] [--tag T]

    .venv/bin/python bench/policies_batch.py --report-only   # the table from saved runs

Every policy replays the reward tables of ``bench_policies.py`` (bootstrap draws of the
stored Ferrari–Canny samples) at each batch size B:

* **B = 1** is the Fig. 8 sequential drive (:class:`bench_policies.Run`): pull-by-pull
  policies are told each reward before the next pull; uniform, sequential halving and the
  elimination family are driven a round at a time (their allocation is the same either way).
* **B > 1** is driven as the service's :class:`~graspbandit.service.coordinator.Coordinator`
  sends pulls: ``max_in_flight = 2`` batches of ``actions(B)`` outstanding, the policy not
  seeing a batch's rewards until it completes (first sent, first back), and asked for the
  next batch as soon as one is back; a policy that returns no pulls waits for the next
  completion. The sizes are the service's: 256 (``batch_size``, local backend), 1,024
  (``pool_batch_size``, Ray plans shorter than ``pool_auto_batch_deadline_s``), and for
  long Ray jobs the pool's preferred size (one full call per actor) clamped to
  ``[1,024, pool_max_batch_size = 65,536]``, represented by 4,096, 16,384 and 65,536.
  Those long-job batches grow with the samples completed as the service sends them
  (``pool_batch_growth`` = 0.25, :attr:`JobConfig.batch_growth`): each at most
  ``max(1,024, ceil(0.25 · completed))`` pulls, up to B. ``--growth 0`` drives them at B
  from the first batch (the table before the growth limit).

At a geometric grid of sample counts the recommendation of every rule is recorded with the
completed samples of each run. "Samples to P(ε-good) ≥ 0.95" is the first grid point from
which the share of ε-good recommendations stays ≥ 0.95 to the end of the run, counted as the
most completed samples any run had there (a batch overshoots the grid point). The check:
``n_B ≤ 1.5 · max(n_1, 2 B_0)``, up to the next batch boundary (a batched job's samples
complete a batch at a time, so the first boundary at or after ``1.5 · n_1`` is the first
point at which it can have had that many; with growing batches the boundaries are those of
the growth schedule, :func:`boundaries`); ``2 B_0`` (``B_0`` the first batch: B, or 1,024
where the batches grow) is what a job has sent before its first result is back, so where
``2 B_0 > n_1`` the ratio ``n_B / n_1`` is bounded below by the batch and the row says so
(``batch-bound``). The command exits 1 if any policy fails the check.

Writes ``bench/results/policies_batch.md`` and ``policies_batch.png`` (``_nocap`` with
``--no-cap``); raw curves go to
``bench/results/runs/`` (git-ignored; a saved job is not rerun unless ``--force``).
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import datetime
import logging
import math
import platform
import sys
import time
import zlib
from collections import deque
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Any

import numpy as np
from bench_policies import (
    EPSILONS,
    RESULTS,
    STABLE_FACTOR,
    TARGET,
    Config,
    Run,
    grid,
    load_table,
)

from graspbandit.service.policies import RECOMMENDATION_RULES, Policy, make_policy
from graspbandit.service.rewards import RewardTable
from graspbandit.service.settings import Settings

log = logging.getLogger("policies_batch")

BATCHES = (1, 256, 1024, 4096, 16384, 65536)
IN_FLIGHT = 2
RATIO_BOUND = 1.5
BATCH_CONFIGS: dict[str, Config] = {
    c.label: c
    for c in (
        Config("uniform", "uniform", drive="round", horizon=2_000_000),
        Config(
            "successive_elimination", "successive_elimination", drive="round", horizon=2_000_000
        ),
        Config("anytime_elimination", "anytime_elimination", drive="round", horizon=2_000_000),
        Config("sequential_halving", "sequential_halving", drive="round", horizon=2_000_000),
        Config("lucb", "lucb", horizon=40_000),
        Config("lucb_betting", "lucb_betting", horizon=40_000),
        Config("eb_tc", "eb_tc", horizon=100_000),
        Config("top_two_thompson", "top_two_thompson", horizon=200_000),
        # The default's in-flight cap before #15 item 1 (batch_share 1; not run unless named).
        Config(
            "top_two_thompson_share1", "top_two_thompson", {"batch_share": 1.0}, horizon=200_000
        ),
    )
}
DEFAULT_LABELS = tuple(lb for lb in BATCH_CONFIGS if not lb.endswith("_share1"))
OBJECTS = ("measuring_cup", "water_bottle", "stapler")
STOP_RULES = ("mean", "shrunk")
CAP_SHARE = Policy.in_flight_share
POOL_FLOOR = Settings.model_fields["pool_batch_size"].default
"""The least batch of a long Ray job, where its batches start when they grow."""
GROWTH = Settings.model_fields["pool_batch_growth"].default
"""The service's ``pool_batch_growth``: a long job's batch ≤ this × the samples completed."""


def next_size(batch: int, growth: float, completed: int) -> int:
    """The next batch's pulls after ``completed`` samples (the coordinator's
    ``_batch_size`` with the pool preferring ``batch``): B for fixed batches (and for B up
    to the floor, the plans' and local sizes), else ``max(floor, ceil(g · completed))``
    up to B."""
    if growth <= 0 or batch <= POOL_FLOOR:
        return batch
    return min(batch, max(POOL_FLOOR, math.ceil(growth * completed)))


def first_batch(batch: int, growth: float) -> int:
    """Pulls of a job's first batches (nothing completed yet): B, or the pool's floor
    where the batches grow."""
    return next_size(batch, growth, 0)


def boundaries(batch: int, growth: float, upto: float) -> list[int]:
    """Completed-sample counts at which a job that always fills its batches finishes one,
    ``IN_FLIGHT`` out at a time, first sent first back, up to the first one ≥ ``upto``."""
    out = deque([first_batch(batch, growth)] * IN_FLIGHT)
    done, points = 0, []
    while done < upto:
        done += out.popleft()
        points.append(done)
        out.append(next_size(batch, growth, done))
    return points


class InFlightRun:
    """One seeded run driven as the coordinator drives a job: ``in_flight`` batches of
    ``actions(batch)`` out, each applied (``update_many``) when it is back, oldest first."""

    def __init__(
        self,
        cfg: Config,
        table: RewardTable,
        seed: np.random.SeedSequence,
        batch: int,
        growth: float = 0.0,
    ) -> None:
        pseed, dseed = seed.spawn(2)
        self.p = make_policy(
            cfg.policy, table.num_arms, table.reward_bound, seed=pseed, **cfg.params
        )
        self.rng = np.random.default_rng(dseed)
        self.S = table.samples
        self.batch = batch
        self.growth = growth
        self.t = 0
        self.stalled = False
        self.out: deque[tuple[np.ndarray, list[np.ndarray]]] = deque()
        self._fill()

    def _fill(self) -> None:
        while len(self.out) < IN_FLIGHT:
            acts = self.p.actions(next_size(self.batch, self.growth, self.t))
            if acts.shape[0] == 0:
                return
            owner = np.repeat(acts[:, 0], acts[:, 1])
            flat = self.S[owner, self.rng.integers(self.S.shape[1], size=owner.size)]
            self.out.append((acts, np.split(flat, np.cumsum(acts[:, 1])[:-1])))

    @property
    def finished(self) -> bool:
        return self.stalled

    def advance(self, target: int) -> None:
        while self.t < target and not self.stalled:
            if not self.out:
                self.stalled = True  # nothing out and nothing asked for: the job would end
                return
            acts, rewards = self.out.popleft()
            self.p.update_many(acts[:, 0], rewards)
            self.t += int(acts[:, 1].sum())
            self._fill()

    def recommendations(self) -> list[int]:
        return [self.p.recommendation(rule) for rule in RECOMMENDATION_RULES]


def run_batch(
    obj: str,
    label: str,
    runs: int,
    seed: int,
    batch: int,
    horizon_scale: float,
    cap: bool = True,
    growth: float = 0.0,
) -> dict[str, Any]:
    """All runs of one policy at one batch size on one object, in lockstep; ``cap=False``
    runs the code from before the in-flight cap of :mod:`~graspbandit.service.policies.inflight`
    (``Policy.in_flight_share = None``); ``growth`` as the service's ``pool_batch_growth``
    (0: every batch B)."""
    Policy.in_flight_share = CAP_SHARE if cap else None
    cfg = BATCH_CONFIGS[label]
    table = load_table(obj)
    mu = table.means
    best = float(mu.max())
    horizon = max(2000, int(cfg.horizon * horizon_scale), 8 * batch)
    checks = grid(horizon)
    base = np.random.SeedSequence([seed, zlib.crc32(obj.encode())])
    seeds = [np.random.SeedSequence(base.entropy, spawn_key=(r,)) for r in range(runs)]
    if batch == 1:
        all_runs: list[Any] = [Run(cfg, table, s, 1, 1) for s in seeds]
    else:
        all_runs = [InFlightRun(cfg, table, s, batch, growth) for s in seeds]
    R = len(RECOMMENDATION_RULES)
    recs = np.zeros((runs, checks.size, R), dtype=np.int32)
    done = np.zeros((runs, checks.size), dtype=np.int64)
    rule = RECOMMENDATION_RULES.index(all_runs[0].p.recommend)
    # Stop once the default rule and the `mean` and `shrunk` rules all hold (each is reported).
    watch = sorted({rule, *(RECOMMENDATION_RULES.index(k) for k in STOP_RULES)})
    t0 = time.process_time()
    last = checks.size
    for c, target in enumerate(checks):
        for i, run in enumerate(all_runs):
            run.advance(int(target))
            recs[i, c] = run.recommendations()
            done[i, c] = run.t
        good = [mu[recs[:, : c + 1, k]] >= (1 - e) * best for e in EPSILONS for k in watch]
        ok = [g.mean(axis=0) >= TARGET for g in good]
        stable = all(_stable(o, done[:, : c + 1].max(axis=0)) for o in ok)
        if stable or all(r.finished for r in all_runs):
            last = c + 1
            break
    dt = time.process_time() - t0
    log.info("%s %s B=%d: %d runs to %d samples, %.0f s CPU", obj, label, batch, runs,
             int(done[:, last - 1].max()), dt)  # fmt: skip
    return {
        "object": obj,
        "label": label,
        "batch": batch,
        "growth": growth if batch > POOL_FLOOR else 0.0,
        "checks": checks[:last],
        "done": done[:, :last],
        "recs": recs[:, :last],
        "rule": rule,
        "cpu_s": dt,
        "finished": float(np.mean([r.finished for r in all_runs])),
    }


def _stable(ok: np.ndarray, samples: np.ndarray) -> bool:
    """Whether ``ok`` (per grid point) has held over the last factor STABLE_FACTOR."""
    if not ok[-1]:
        return False
    bad = np.flatnonzero(~ok)
    since = samples[bad[-1] + 1] if bad.size else samples[0]
    return samples[-1] >= STABLE_FACTOR * since


def samples_needed(res: dict[str, Any], mu: np.ndarray, epsilon: float, rule: int) -> float:
    """Completed samples (most over the runs) from which P(ε-good) ≥ TARGET holds to the
    end of the runs; inf if it does not hold at the end."""
    good = mu[res["recs"][:, :, rule]] >= (1 - epsilon) * mu.max()
    ok = good.mean(axis=0) >= TARGET
    if not ok[-1]:
        return math.inf
    bad = np.flatnonzero(~ok)
    c = bad[-1] + 1 if bad.size else 0
    return float(res["done"][:, c].max())


def allowed(n1: float, batch: int, growth: float = 0.0) -> int:
    """The most samples the check allows at batch size ``batch``: 1.5 · max(n_1, 2 B_0), up
    to the batch boundary at or after it (a batched job's samples complete a batch at a
    time, so that boundary is the first point at which it can have had 1.5 · n_1)."""
    need = RATIO_BOUND * max(n1, IN_FLIGHT * first_batch(batch, growth))
    return boundaries(batch, growth, need - 1e-9)[-1]


def verdict(n1: float, nb: float, batch: int, growth: float = 0.0) -> tuple[str, bool]:
    """The ratio cell and whether the check passes (see the module docstring)."""
    if batch == 1:
        return "", True
    if math.isnan(n1):
        return "no B = 1 run", True
    if math.isinf(n1):
        return "— (batch 1 never)", True
    if math.isinf(nb):
        return "never", False
    ratio = nb / n1
    ok = nb <= allowed(n1, batch, growth)
    tag = " batch-bound" if IN_FLIGHT * first_batch(batch, growth) > n1 else ""
    return f"{ratio:.2f}×{tag}{'' if ok else ' FAIL'}", ok


def default_rule(label: str) -> str:
    """The recommendation rule a policy names its arm by in the code being reported."""
    cfg = BATCH_CONFIGS[label]
    return make_policy(cfg.policy, 2, 1.0, **cfg.params).recommend


def report(results: list[dict[str, Any]], tables: dict[str, RewardTable], rule: str | None) -> str:
    by = {(r["object"], r["label"], int(r["batch"])): r for r in results}
    objects = [o for o in OBJECTS if any(k[0] == o for k in by)]
    labels = [lb for lb in BATCH_CONFIGS if any(k[1] == lb for k in by)]
    batches = sorted({k[2] for k in by})
    lines = [
        "# Batch sizes: samples to P(ε-good) ≥ 0.95 (issue #15 item 1)",
        "",
        f"Generated by `bench/policies_batch.py` on {datetime.date.today()} "
        f"({platform.machine()}, Python {platform.python_version()}, numpy {np.__version__}); "
        f"{results[0]['recs'].shape[0] if results else 0} runs per cell. B = 1: one pull at a "
        "time (Fig. 8 drive); B > 1: two batches in flight as the coordinator sends them, "
        f"of B pulls{_growth_note(results)}. Cell: samples (ratio to B = 1); check "
        "n_B ≤ 1.5·max(n_1, 2B_0) up to the next batch boundary (B_0: the first batch), "
        "`batch-bound` where 2B_0 > n_1 (the ratio is then bounded below by the batch). "
        "Recommendation rule: "
        f"{rule or 'each policy default'}.",
        "",
        "| policy (rule) | object | ε | " + " | ".join(f"B = {b:,}" for b in batches) + " |",
        "|---|---|---:|" + "---:|" * len(batches),
    ]
    failures: list[str] = []
    for lb in labels:
        for o in objects:
            mu = tables[o].means
            for e in EPSILONS:
                r1 = by.get((o, lb, 1))
                k = RECOMMENDATION_RULES.index(rule or default_rule(lb))
                n1 = math.nan if r1 is None else samples_needed(r1, mu, e, k)
                cells = []
                for b in batches:
                    r = by.get((o, lb, b))
                    if r is None:
                        cells.append("")
                        continue
                    nb = samples_needed(r, mu, e, k)
                    end = int(r["done"][:, -1].max())
                    cell = f"> {end:,}" if math.isinf(nb) else f"{nb:,.0f}"
                    text, ok = verdict(n1, nb, b, float(r.get("growth", 0.0)))
                    if text:
                        cell += f" ({text})"
                    if not ok:
                        failures.append(f"{lb} {o} ε={e} B={b}")
                    cells.append(cell)
                head = f"| `{lb}` ({RECOMMENDATION_RULES[k]}) | {o} | {int(e * 100)} % | "
                lines.append(head + " | ".join(cells) + " |")
    lines += ["", f"Failures: {len(failures)}" + (": " + "; ".join(failures) if failures else "")]
    return "\n".join(lines) + "\n", failures


def _growth_note(results: list[dict[str, Any]]) -> str:
    grown = sorted({float(r.get("growth", 0.0)) for r in results} - {0.0})
    if not grown:
        return ""
    g = ", ".join(f"{x:g}" for x in grown)
    return (
        f"; for B > {POOL_FLOOR:,} (long jobs) growing from {POOL_FLOOR:,} with the samples "
        f"completed, each at most {g} × them, up to B (`pool_batch_growth`)"
    )


def plot(results: list[dict[str, Any]], tables: dict[str, RewardTable], out: Path) -> None:
    """Samples to P(1 %-good) ≥ 0.95 against B per policy, one panel per object."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    objects = [o for o in OBJECTS if o in tables]
    fig, ax = plt.subplots(1, len(objects), figsize=(6 * len(objects), 4.5), squeeze=False)
    for j, o in enumerate(objects):
        mu = tables[o].means
        for lb in dict.fromkeys(r["label"] for r in results if r["object"] == o):
            k = RECOMMENDATION_RULES.index(default_rule(lb))
            rows = sorted(
                (int(r["batch"]), samples_needed(r, mu, EPSILONS[0], k))
                for r in results
                if r["object"] == o and r["label"] == lb
            )
            xs = [b for b, n in rows if math.isfinite(n)]
            ax[0, j].loglog(xs, [n for _, n in rows if math.isfinite(n)], "o-", label=lb)
        grow = {int(r["batch"]): float(r.get("growth", 0.0)) for r in results}
        bs = sorted(grow)
        blind = [IN_FLIGHT * first_batch(b, grow[b]) for b in bs]
        ax[0, j].loglog(bs, blind, "k:", lw=0.8, label="2B_0 (sent before a result)")
        ax[0, j].set(title=o, xlabel="batch size B", ylabel="samples to P(1 %-good) ≥ 0.95")
        ax[0, j].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--objects", default=",".join(OBJECTS))
    p.add_argument("--policies", default=",".join(DEFAULT_LABELS))
    p.add_argument("--batches", default=",".join(map(str, BATCHES)))
    p.add_argument("--runs", type=int, default=20)
    p.add_argument("--seed", type=int, default=8)
    p.add_argument("--horizon-scale", type=float, default=1.0)
    p.add_argument(
        "--growth",
        type=float,
        default=GROWTH,
        help=f"long-job batch growth (the service's pool_batch_growth, {GROWTH:g}; 0: fixed)",
    )
    p.add_argument("--jobs", type=int, default=1)
    p.add_argument("--tag", default="", help="names the cached runs (e.g. 'before' a fix)")
    p.add_argument("--rule", default=None, choices=RECOMMENDATION_RULES, help="report this rule")
    p.add_argument("--out", type=Path, default=RESULTS)
    p.add_argument(
        "--no-cap", action="store_true", help="before the in-flight cap (Policy.in_flight_share)"
    )
    p.add_argument("--report-only", action="store_true")
    p.add_argument("--force", action="store_true")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s")
    cache = args.out / "runs"
    cache.mkdir(parents=True, exist_ok=True)
    objects = [s for s in args.objects.split(",") if s]
    labels = [s for s in args.policies.split(",") if s]
    batches = [int(s) for s in args.batches.split(",") if s]
    unknown = set(labels) - set(BATCH_CONFIGS)
    if unknown:
        raise SystemExit(f"unknown policies {sorted(unknown)}; known: {list(BATCH_CONFIGS)}")
    jobs = [(o, lb, b) for o in objects for lb in labels for b in batches]
    tag = f"runs{args.runs}_seed{args.seed}_h{args.horizon_scale:g}{args.tag and '_' + args.tag}"
    # One pull at a time the cap never binds: --no-cap reports the capped B = 1 runs.
    nocap = "_nocap" if args.no_cap else ""

    def path(o: str, lb: str, b: int) -> Path:
        grown = f"_g{args.growth:g}" if b > POOL_FLOOR and args.growth > 0 else ""
        return cache / f"batch__{o}__{lb}__B{b}__{tag}{nocap if b > 1 else ''}{grown}.npz"

    if not args.report_only:
        todo = [j for j in jobs if args.force or not path(*j).exists()]
        todo.sort(key=lambda j: (j[2] != 1, j[1] not in ("lucb", "lucb_betting", "eb_tc")))
        log.info("%d of %d jobs to run", len(todo), len(jobs))
        with ProcessPoolExecutor(max_workers=args.jobs) as pool:
            futs = {
                pool.submit(
                    run_batch,
                    o,
                    lb,
                    args.runs,
                    args.seed,
                    b,
                    args.horizon_scale,
                    not args.no_cap,
                    args.growth,
                ): (
                    o,
                    lb,
                    b,
                )
                for o, lb, b in todo
            }
            for fut in as_completed(futs):
                res = fut.result()
                np.savez_compressed(path(*futs[fut]), **{k: np.asarray(v) for k, v in res.items()})
    results = []
    for j in jobs:
        if path(*j).exists():
            with np.load(path(*j)) as d:
                results.append({k: (d[k].item() if d[k].ndim == 0 else d[k]) for k in d.files})
    tables = {o: load_table(o) for o in {r["object"] for r in results}}
    text, failures = report(results, tables, args.rule)
    name = f"policies_batch{args.tag and '_' + args.tag}{'_nocap' if args.no_cap else ''}"
    name += "_fixed" if args.growth <= 0 else ""
    name += f"{'_' + args.rule if args.rule else ''}.md"
    (args.out / name).write_text(text)
    plot(results, tables, (args.out / name).with_suffix(".png"))
    print(text)
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
