"""Grasp-sample throughput per core: p(g) sampling + Ferrari–Canny quality.

Run from the repository root::

    .venv/bin/python bench/bench_sampling.py            # full size (a few minutes)
    .venv/bin/python bench/bench_sampling.py --quick    # seconds

A *grasp sample* is one draw ``g ~ p(g | Γ)`` of a two-finger plan (two
contacts with normals, SPEC §3) and its quality ``Q(g)`` (SPEC §5): the reward
of one pull. On each bundled object (n×n grid, default 25×25, L = 50) the GPIS
is fitted and ``--arms`` random plans are prepared first (their line
distributions built: set-up, excluded here — see ``bench_setup.py``). A round
then pulls every arm ``count`` times through ``GraspEvaluator.pull`` in calls of
``--batch-arms`` arms, as a worker would; throughput = grasp samples / s, best
of ``--repeats`` rounds after one warm-up round.

Tables:

1. **Throughput** per object, number of arms and samples per call.
2. **Batch shape**: the same work cut into calls of different sizes, to show
   what the working set of one call does to the rate.
3. **Where the time goes**: the stages of ``workers/lines.py::sample_contacts``
   re-implemented here with a clock around each (RNG, value matmul, crossing
   search, gradient conditional) plus the quality, for calls of 100 arms; each
   stage's minimum over the rounds (their sum is a lower bound of one call),
   next to the best library call measured in the same rounds. The
   re-implementation is checked to reproduce the library's draws bit for bit
   from the same seed; if the library changes layout the check says so.
4. **Flops**: an operation count per grasp sample from the ranks actually
   used, the achieved GFLOP/s, and its share of one core's double-precision
   peak, measured here with a large ``numpy`` matmul.

Writes a markdown report to stdout and ``bench/results/sampling.md`` and a plot
to ``bench/results/sampling.png``.
"""

from __future__ import annotations

import os

# One BLAS thread, set before numpy loads: the figures are per core.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np
from benchlib import (
    RunInfo,
    add_clock_option,
    best_time,
    clock_label,
    command_line,
    load,
    now,
    use_clock,
    write_results,
)

from graspbandit.api.grasps import random_grasps
from graspbandit.workers import lines as lines_mod
from graspbandit.workers.evaluator import GraspEvaluator
from graspbandit.workers.gpis import GPIS
from graspbandit.workers.lines import LineDistributions, sample_contacts
from graspbandit.workers.mass import mass_properties
from graspbandit.workers.objects import make_object
from graspbandit.workers.quality import ferrari_canny

SEED = 20150824
FRICTION = 0.5
MUST = 300_000.0
AIM = 1_000_000.0
# Flops of one m = 2 Ferrari–Canny closed form, counted by hand from
# workers/quality.py (4 wrenches ≈ 30, four tetrahedron faces ≈ 100, tests and
# scale ≈ 40); ±30 %, and small next to the value matmul.
QUALITY_FLOPS = 170
STAGES = ("RNG", "value matmul", "crossing search", "gradient conditional", "quality")


# ------------------------------------------------------------ environment
def peak_gflops(size: int, repeats: int = 5) -> float:
    """One core's double-precision matmul rate, GFLOP/s (the practical peak)."""
    rng = np.random.default_rng(0)
    a, b = rng.standard_normal((size, size)), rng.standard_normal((size, size))
    return 2 * size**3 / best_time(lambda: a @ b, repeats, warm_up=True) / 1e9


# --------------------------------------------------------------- fixtures
@dataclass
class Setup:
    obj: str
    n: int
    evaluator: GraspEvaluator


def make_setup(obj: str, n: int, arms: int) -> Setup:
    gp = GPIS(seed=0).fit(make_object(obj, n).observations)
    mp = mass_properties(gp)
    plans = random_grasps(mp.center_of_mass, mp.torque_scale, arms, np.random.default_rng(SEED))
    ev = GraspEvaluator(
        gp,
        list(plans),
        center_of_mass=mp.center_of_mass,
        torque_scale=mp.torque_scale,
        friction=FRICTION,
    )
    ev.prepare(np.arange(arms))  # set-up, excluded from every timing below
    return Setup(obj, n, ev)


def pull_round(
    ev: GraspEvaluator, arms: int, batch_arms: int, count: int, rng: np.random.Generator
) -> None:
    """Every one of the first ``arms`` arms pulled ``count`` times, ``batch_arms`` per call."""
    for start in range(0, arms, batch_arms):
        sel = np.arange(start, min(start + batch_arms, arms))
        ev.pull(sel, np.full(sel.size, count), rng)


# --------------------------------------------------- stage re-implementation
class Clock:
    """Accumulates time (of the chosen clock) per stage between successive ``lap`` calls."""

    def __init__(self) -> None:
        self.seconds = dict.fromkeys(STAGES, 0.0)
        self._last = now()

    def start(self) -> None:
        self._last = now()

    def lap(self, stage: str) -> None:
        t = now()
        self.seconds[stage] += t - self._last
        self._last = t


def staged_sample_contacts(
    dist: LineDistributions, count: int, rng: np.random.Generator, rows: np.ndarray, clock: Clock
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``lines.sample_contacts`` step by step, with a clock lap after each stage.

    Mirrors the library's code (segment tables ``seg_gain``/``seg_mean``/
    ``seg_cov``, dense gradient step); the 2×2 draw is split into its normals
    (RNG) and its transform (gradient conditional). Same arguments and results.
    """
    clock.start()
    r = int(dist.rank[rows].max())
    factor_t = dist.factor[rows, :r].transpose(0, 2, 1)  # (n, L, r)
    n, L, _ = factor_t.shape
    clock.lap("value matmul")
    z = rng.standard_normal((n, r, count))
    clock.lap("RNG")
    f = np.matmul(factor_t, z)
    f += dist.mean_f[rows][:, :, None]
    clock.lap("value matmul")
    hit, k, s = lines_mod._first_crossing(f)
    a = dist.points[rows, 0][:, None, :]
    step = ((dist.points[rows, -1] - dist.points[rows, 0]) / (L - 1))[:, None, :]
    contact = a + ((k - 1) + s)[..., None] * step
    clock.lap("crossing search")
    zt = np.ascontiguousarray(z.transpose(0, 2, 1))
    seg = (rows[:, None] * (L - 1) + (k - 1)).ravel()
    w1 = s.ravel()
    w0 = 1.0 - w1
    gain = dist.seg_gain.reshape(-1, 4, dist.seg_gain.shape[-1])[seg, :, :r]
    gz = np.einsum("hjr,hr->hj", gain, zt.reshape(n * count, r))
    gz += dist.seg_mean.reshape(-1, 4)[seg]
    mean = w0[:, None] * gz[:, :2] + w1[:, None] * gz[:, 2:]
    weights = np.stack([w0 * w0, w0 * w1, w1 * w1], axis=1)
    cov = np.einsum("hew,hw->he", dist.seg_cov.reshape(-1, 3, 3)[seg], weights)
    ca = np.sqrt(np.maximum(cov[:, 0], 0.0))
    safe = np.where(ca > 0, ca, 1.0)
    cb = np.where(ca > 0, cov[:, 1] / safe, 0.0)
    cd = np.sqrt(np.maximum(cov[:, 2] - cb * cb, 0.0))
    clock.lap("gradient conditional")
    e = rng.standard_normal((2, cov.shape[0]))
    clock.lap("RNG")
    noise = np.stack([ca * e[0], cb * e[0] + cd * e[1]], axis=1)
    g = (mean + noise).reshape(n, count, 2)
    normals, valid = lines_mod._inward_normals(g, hit)
    clock.lap("gradient conditional")
    return contact, normals, valid


def staged_pull(
    ev: GraspEvaluator, arms: np.ndarray, count: int, rng: np.random.Generator, clock: Clock
) -> np.ndarray:
    """``GraspEvaluator.pull`` for equal counts of two-line arms, with stage laps; (A, count)."""
    rows = ev.cache.rows(ev._line_ids(arms))
    c, n, v = staged_sample_contacts(ev.cache.dist, count, rng, rows, clock)
    A, m = arms.size, 2
    clock.start()
    c = c.reshape(A, m, count, 2).transpose(0, 2, 1, 3).reshape(A * count, m, 2)
    n = n.reshape(A, m, count, 2).transpose(0, 2, 1, 3).reshape(A * count, m, 2)
    v = v.reshape(A, m, count).transpose(0, 2, 1).reshape(A * count, m)
    q = ferrari_canny(c, n, v, ev.center_of_mass, ev.torque_scale, ev.friction)
    clock.lap("quality")
    return q.reshape(A, count)


def mirror_check(ev: GraspEvaluator, arms: np.ndarray, count: int) -> str:
    """Whether the staged code reproduces the library's draws and rewards exactly."""
    rows = ev.cache.rows(ev._line_ids(arms))
    try:
        mine = staged_sample_contacts(ev.cache.dist, count, np.random.default_rng(1), rows, Clock())
        q_mine = staged_pull(ev, arms, count, np.random.default_rng(2), Clock())
    except (AttributeError, ValueError, IndexError) as exc:
        return f"FAILED ({type(exc).__name__}: {exc}) — library layout changed"
    lib = sample_contacts(ev.cache.dist, count, np.random.default_rng(1), rows=rows)
    q_lib = np.stack(ev.pull(arms, np.full(arms.size, count), np.random.default_rng(2)))
    same = all(np.array_equal(a, b) for a, b in zip(mine, lib, strict=True))
    same &= np.array_equal(q_mine, q_lib)
    return "exact" if same else "MISMATCH — the breakdown no longer mirrors the library"


@dataclass(frozen=True)
class Breakdown:
    obj: str
    count: int
    arms: int
    seconds: dict[str, float]  # per stage (its minimum over rounds), arms × count samples
    pull_s: float  # the library's pull for the same call
    rank: int  # draw width r used by the call
    hit_rate: float

    @property
    def samples(self) -> int:
        return self.arms * self.count

    def ns(self, stage: str) -> float:
        return 1e9 * self.seconds[stage] / self.samples

    @property
    def staged_total(self) -> float:
        return sum(self.seconds.values())


def breakdown(setup: Setup, arms: int, count: int, repeats: int) -> Breakdown:
    ev = setup.evaluator
    sel = np.arange(arms)
    rng = np.random.default_rng([SEED, count])
    runs = []
    # Stage timings are short and the machine is shared: take each stage's
    # minimum over three times the usual repeats, interleaved with the library
    # call, so both see the same background load.
    pull_times = []
    for i in range(3 * repeats + 1):  # the first round is a warm-up
        clock = Clock()
        staged_pull(ev, sel, count, rng, clock)
        start = now()
        ev.pull(sel, np.full(arms, count), rng)
        if i:
            pull_times.append(now() - start)
            runs.append(clock.seconds)
    best = {stage: min(r[stage] for r in runs) for stage in STAGES}
    pull_s = min(pull_times)
    rows = ev.cache.rows(ev._line_ids(sel))
    _, _, valid = sample_contacts(ev.cache.dist, count, rng, rows=rows)
    return Breakdown(
        setup.obj,
        count,
        arms,
        best,
        pull_s,
        int(ev.cache.dist.rank[rows].max()),
        float(valid.mean()),
    )


def flops_per_sample(L: int, r: int, m: int = 2) -> dict[str, float]:
    """Arithmetic per grasp sample (m lines), by stage; r is the draw width."""
    per_line = {
        "value matmul": 2 * L * r + L,  # A z, + μ_f
        "crossing search": L + 8,  # f ≤ 0 per point; s and the contact point
        # G z (4 rows), + μ, interpolation, weights, 3×3 einsum, 2×2 Cholesky and
        # transform, normalisation.
        "gradient conditional": 2 * 4 * r + 4 + 6 + 3 + 18 + 10 + 6 + 6,
    }
    out = {k: m * v for k, v in per_line.items()}
    out["quality"] = QUALITY_FLOPS
    return out


def measure(
    setup: Setup,
    arm_counts: list[int],
    counts: list[int],
    shape_arms: list[int],
    batch_arms: int,
    repeats: int,
) -> tuple[
    list[tuple[str, int, int, int, float]], list[tuple[str, int, int, float]], list[Breakdown]
]:
    """Throughput rows, batch-shape rows and stage breakdowns of one object."""
    ev = setup.evaluator
    rng = np.random.default_rng([SEED, 1])
    tp = []
    for arms in arm_counts:
        for count in counts:
            secs = best_time(
                lambda a=arms, c=count: pull_round(ev, a, batch_arms, c, rng), repeats, warm_up=True
            )
            tp.append((setup.obj, arms, batch_arms, count, secs))
    # The same work (the largest arm count × the extreme counts), cut differently.
    total_arms = max(shape_arms)
    shape = []
    for count in (min(counts), max(counts)):
        for batch in shape_arms:
            secs = best_time(
                lambda b=batch, c=count: pull_round(ev, total_arms, b, c, rng),
                repeats,
                warm_up=True,
            )
            shape.append((setup.obj, batch, count, total_arms * count / secs))
    items = [breakdown(setup, 100, count, repeats) for count in (min(counts), max(counts))]
    return tp, shape, items


# ------------------------------------------------------------------ output
def throughput_table(rows: list[tuple[str, int, int, int, float]]) -> str:
    lines = [
        "| object | arms | arms per call | samples per arm per call | grasp samples "
        f"| {clock_label()} (s) | grasp samples/s | vs 300k must | vs 1M aim |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for obj, arms, batch, count, secs in rows:
        rate = arms * count / secs
        lines.append(
            f"| {obj} | {arms:,} | {batch} | {count:,} | {arms * count:,} "
            f"| {secs:.3f} | {rate / 1e3:,.0f}k | {rate / MUST:.2f}× "
            f"| {rate / AIM:.2f}× |"
        )
    return "\n".join(lines)


def breakdown_table(items: list[Breakdown], L: int) -> str:
    head = " | ".join(f"{s} (ns)" for s in STAGES)
    lines = [
        f"| object | call | r | hit rate | {head} | staged total (ns) "
        "| library pull (ns) | pull − staged (ns) | grasp samples/s (pull) |",
        "|---|---|---:|---:|" + "---:|" * (len(STAGES) + 4),
    ]
    for b in items:
        cells = " | ".join(
            f"{b.ns(s):.0f} ({100 * b.seconds[s] / b.staged_total:.0f} %)" for s in STAGES
        )
        pull_ns = 1e9 * b.pull_s / b.samples
        staged_ns = 1e9 * b.staged_total / b.samples
        lines.append(
            f"| {b.obj} | {b.arms} × {b.count} | {b.rank} | {b.hit_rate:.2f} "
            f"| {cells} | {staged_ns:.0f} | {pull_ns:.0f} | {pull_ns - staged_ns:.0f} "
            f"| {b.samples / b.pull_s / 1e3:,.0f}k |"
        )
    return "\n".join(lines)


def flops_table(items: list[Breakdown], L: int, peak: float) -> str:
    lines = [
        "| object | call | flops / grasp sample | of which value matmul "
        "| achieved GFLOP/s (pull) | share of 1-core peak | value matmul GFLOP/s "
        "| normals / grasp sample |",
        "|---|---|---:|---:|---:|---:|---:|---:|",
    ]
    for b in items:
        fl = flops_per_sample(L, b.rank)
        total = sum(fl.values())
        rate = b.samples / b.pull_s
        mm = fl["value matmul"] * b.samples / b.seconds["value matmul"] / 1e9
        lines.append(
            f"| {b.obj} | {b.arms} × {b.count} | {total:,.0f} "
            f"| {fl['value matmul']:,.0f} | {total * rate / 1e9:.2f} "
            f"| {100 * total * rate / 1e9 / peak:.1f} % | {mm:.1f} "
            f"| {2 * (b.rank + 2)} |"
        )
    return "\n".join(lines)


def plot(
    tp: list[tuple[str, int, int, int, float]],
    shape: list[tuple[str, int, int, float]],
    items: list[Breakdown],
    path: Path,
) -> None:
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.6))
    ax = axes[0]
    objects = list(dict.fromkeys(o for o, *_ in tp))
    configs = list(dict.fromkeys((a, c) for _, a, _, c, _ in tp))
    width = 0.8 / len(configs)
    for j, (arms, count) in enumerate(configs):
        rates = [
            next(a * c / s for o, a, _, c, s in tp if o == obj and (a, c) == (arms, count)) / 1e6
            for obj in objects
        ]
        ax.bar(
            np.arange(len(objects)) + (j - (len(configs) - 1) / 2) * width,
            rates,
            width,
            label=f"{arms} arms × {count}",
        )
    ax.axhline(MUST / 1e6, color="tab:red", ls="--", lw=1, label="must: 300k/s")
    ax.axhline(AIM / 1e6, color="tab:green", ls="--", lw=1, label="aim: 1M/s")
    ax.set_xticks(range(len(objects)), objects)
    ax.set_ylim(0, 1.3)
    ax.set_ylabel("grasp samples / s (millions, one core)")
    ax.set_title(f"Throughput ({tp[0][2]} arms per call)")
    ax.legend(fontsize=6, ncol=3, loc="upper center")
    ax = axes[1]
    objects = list(dict.fromkeys(o for o, *_ in shape))
    for obj in objects:
        for count in sorted({c for o, _, c, _ in shape if o == obj}):
            pts = sorted((b, r) for o, b, c, r in shape if o == obj and c == count)
            ax.plot(
                [p[0] for p in pts],
                [p[1] / 1e6 for p in pts],
                "o-",
                label=f"{obj}, {count} samples/arm/call",
            )
    ax.axhline(MUST / 1e6, color="tab:red", ls="--", lw=1)
    ax.axhline(AIM / 1e6, color="tab:green", ls="--", lw=1)
    ax.set_xscale("log")
    ax.set_xlabel("arms per call")
    ax.set_ylabel("grasp samples / s (millions)")
    ax.set_title("Batch shape: same work, different call sizes")
    ax.set_ylim(0.0, 1.3)
    ax.legend(fontsize=6, ncol=2, loc="upper center")
    ax = axes[2]
    colours = ["#fdae6b", "#6baed6", "#74c476", "#9e9ac8", "#969696"]
    bottom = np.zeros(len(items))
    for stage, colour in zip(STAGES, colours, strict=True):
        vals = np.array([b.ns(stage) for b in items])
        ax.bar(range(len(items)), vals, bottom=bottom, color=colour, label=stage)
        bottom += vals
    pull = np.array([1e9 * b.pull_s / b.samples for b in items])
    ax.plot(range(len(items)), pull, "k_", ms=25, mew=2, label="library pull")
    ax.axhline(1e9 / AIM, color="tab:green", ls="--", lw=1, label="1M/s budget (1000 ns)")
    ax.set_xticks(
        range(len(items)), [f"{b.obj}\n{b.arms}×{b.count}" for b in items], fontsize=6, rotation=20
    )
    ax.set_ylabel("ns per grasp sample")
    ax.set_title("Where the time goes")
    ax.legend(fontsize=6, loc="upper left", ncol=2)
    ax.set_ylim(0, max(pull.max(), bottom.max()) * 1.75)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--objects", default="tape_roll,loofa,measuring_cup")
    ap.add_argument("--n", type=int, default=25, help="grid size n (n×n)")
    ap.add_argument("--arms", default="100,1000", help="arm counts, comma-separated")
    ap.add_argument("--batch-arms", type=int, default=100, help="arms per pull call")
    ap.add_argument("--counts", default="100,300,1000", help="samples per arm per call")
    ap.add_argument(
        "--shape-arms", default="10,25,100,400,1000", help="arms per call for the batch-shape table"
    )
    ap.add_argument("--repeats", type=int, default=5, help="best of this many rounds")
    ap.add_argument("--peak-size", type=int, default=3000, help="matmul size for the peak")
    ap.add_argument(
        "--quick", action="store_true", help="one object, 100 arms, counts 100,300, 2 repeats"
    )
    ap.add_argument("--out", default="sampling", help="results name (bench/results/<out>.md)")
    add_clock_option(ap)
    args = ap.parse_args(argv)
    use_clock(args.clock)
    if args.quick:
        args.objects, args.arms, args.counts = "tape_roll", "100", "100,300"
        args.shape_arms, args.repeats, args.peak_size = "10,100", 2, 1500
    objects = args.objects.split(",")
    arm_counts = [int(a) for a in args.arms.split(",")]
    counts = [int(c) for c in args.counts.split(",")]
    shape_arms = [int(a) for a in args.shape_arms.split(",")]
    run = RunInfo.start()
    # The peak is taken at the start and again at the end (the larger counts):
    # on a shared machine a single measurement can land in a busy moment.
    peak = peak_gflops(args.peak_size)

    tp: list[tuple[str, int, int, int, float]] = []
    shape: list[tuple[str, int, int, float]] = []
    items: list[Breakdown] = []
    checks = []
    L = 50
    for obj in objects:
        setup = make_setup(obj, args.n, max(max(arm_counts), max(shape_arms)))
        L = setup.evaluator.line_points
        checks.append(f"{obj}: {mirror_check(setup.evaluator, np.arange(100), 50)}")
        t, sh, it = measure(setup, arm_counts, counts, shape_arms, args.batch_arms, args.repeats)
        tp, shape, items = tp + t, shape + sh, items + it
        print(f"  {obj} done (load {load()})", file=sys.stderr, flush=True)

    peak = max(peak, peak_gflops(args.peak_size))
    best_rate = max(a * c / s for _, a, _, c, s in tp)
    worst_rate = min(a * c / s for _, a, _, c, s in tp)
    shape_md = [
        "| object | samples per arm per call | "
        + " | ".join(f"{b} arms/call" for b in shape_arms)
        + " |",
        "|---|---:|" + "---:|" * len(shape_arms),
    ]
    for obj in objects:
        for count in sorted({c for o, _, c, _ in shape if o == obj}):
            rates = {b: r for o, b, c, r in shape if o == obj and c == count}
            shape_md.append(
                f"| {obj} | {count:,} | "
                + " | ".join(f"{rates[b] / 1e3:,.0f}k" for b in shape_arms)
                + " |"
            )
    report = (
        f"{run.header()}\n\nCommand: `{command_line(__file__, argv)}`; {args.n}×{args.n} grid, "
        f"L = {L}, friction {FRICTION}, m = 2 lines per plan; best of {args.repeats} rounds "
        f"after a warm-up; line distributions prepared beforehand (set-up excluded).\n\n"
        f"### Throughput ({args.batch_arms} arms per call)\n\n{throughput_table(tp)}\n\n"
        f"Range: {worst_rate / 1e3:,.0f}k – {best_rate / 1e3:,.0f}k grasp samples/s; must "
        f"≥ 300k: {'met' if worst_rate >= MUST else 'NOT met'} in every row; aim 1M: "
        f"best row at {best_rate / AIM:.2f}× ({AIM / best_rate:.2f}× short).\n\n"
        f"### Batch shape ({max(shape_arms):,} arms, grasp samples/s by arms per call)\n\n"
        + "\n".join(shape_md)
        + "\n\n"
        f"### Where the time goes (per grasp sample = 2 line draws + 1 quality)\n\n"
        f"{breakdown_table(items, L)}\n\nStage re-implementation vs library: "
        f"{'; '.join(checks)}.\n\n"
        f"### Flops (one core's peak: {peak:.1f} GFLOP/s, best {args.peak_size}² matmul "
        f"at the start and end of this run)\n\n{flops_table(items, L, peak)}\n"
    )
    write_results(args.out, report, lambda path: plot(tp, shape, items, path))
    return 0 if worst_rate >= MUST else 1


if __name__ == "__main__":
    sys.exit(main())
