"""The GPIS hyperparameter fit: before / after CPU time and accuracy, and deadline-bounded plans.

Run from the repository root::

    .venv/bin/python bench/bench_fit.py                 # every bundled object, 25×25 and 64×64
    .venv/bin/python bench/bench_fit.py --quick         # two objects, no plans

Part 1, in one process: for each bundled object and grid, the CPU time of the
hyperparameter optimisation alone (``GPIS._optimise``, best of ``--repeats``) of
this tree's fit and of the fit at ``--before`` (the code loaded from git), and the
log marginal likelihood on the *whole* training set of each against the
three-start fit at ``--reference`` (the fit before #14: a heuristic start and two
random restarts, L-BFGS-B to convergence). Every fit is scored by this tree's
``GPIS.log_marginal_likelihood``.

Part 2 (``--plans`` calls per case): ``POST /v1/plan`` on a real server
(``graspbandit serve`` in a subprocess, the local backend) with new observations
inline on every call (a bundled object, its SDF shifted by a different nanometre
each call so the shape is new), 50 generated grasps and a deadline: the job's
``elapsed_s``, ``timings`` and ``settings.fit`` (its budget, whether it was cut
short) and the samples drawn.

Writes ``bench/results/fit.md`` and ``bench/results/fit.png``.
"""

from __future__ import annotations

import os

# One BLAS thread, set before numpy loads: the figures are per core.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import argparse
import importlib.util
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import Any

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np
from benchlib import REPO, RunInfo, api_server, command_line, write_results

from graspbandit.workers.gpis import GPIS, GPParams
from graspbandit.workers.objects import list_objects, make_object

BEFORE = "b8c0a1d"  # main before this change
REFERENCE = "f3e5716"  # the three-start fit that #14 replaced


def load_gpis(rev: str) -> ModuleType:
    """``workers/gpis.py`` at git revision ``rev`` as a module (it imports this tree's
    other modules, which kept their interfaces)."""
    src = subprocess.run(
        ["git", "show", f"{rev}:workers/gpis.py"],
        cwd=REPO,
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    path = Path(tempfile.mkdtemp()) / f"gpis_{rev}.py"
    path.write_text(src)
    spec = importlib.util.spec_from_file_location(f"gpis_{rev}", path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # dataclasses look their module up there
    spec.loader.exec_module(mod)
    return mod


def timed_fit(cls: type, obs: Any, repeats: int, **kw: Any) -> tuple[float, GPParams]:
    """Best CPU time of ``cls(seed=0, **kw)._optimise`` over ``repeats`` fits, and its params."""
    times: list[float] = []
    out: list[Any] = []
    original = cls._optimise

    def wrapped(self: Any, *a: Any, **k: Any) -> Any:
        t0 = time_cpu()
        p = original(self, *a, **k)
        times.append(time_cpu() - t0)
        out.append(p)
        return p

    cls._optimise = wrapped
    try:
        for _ in range(repeats):
            cls(seed=0, **kw).fit(obs)
    finally:
        cls._optimise = original
    p = out[-1]
    return min(times), GPParams.from_dict(p.to_dict())


def time_cpu() -> float:
    import time

    return time.process_time()


def full_lml(obs: Any, p: GPParams) -> float:
    """Log marginal likelihood of ``p`` on the whole training set (this tree's code)."""
    return GPIS.from_params(p).fit(obs).log_marginal_likelihood(p)


@dataclass(frozen=True)
class FitRow:
    obj: str
    n: int
    train: int
    ref_ms: float  # the three-start fit, once
    before_ms: float
    after_ms: float
    evaluations: int
    d_after: float  # nats, after − three-start reference
    d_before: float


def bench_fits(objects: list[str], sizes: list[int], repeats: int) -> list[FitRow]:
    before, ref = load_gpis(BEFORE), load_gpis(REFERENCE)
    rows = []
    for n in sizes:
        for obj in objects:
            obs = make_object(obj, n).observations
            t_ref, p_ref = timed_fit(ref.GPIS, obs, 1)
            t_before, p_before = timed_fit(before.GPIS, obs, repeats)
            t_after, p_after = timed_fit(GPIS, obs, repeats)
            report = GPIS(seed=0).fit(obs).fit_report_
            assert report is not None
            base = full_lml(obs, p_ref)
            rows.append(
                FitRow(
                    obj,
                    n,
                    obs.training_set()[0].shape[0],
                    1e3 * t_ref,
                    1e3 * t_before,
                    1e3 * t_after,
                    report.evaluations,
                    full_lml(obs, p_after) - base,
                    full_lml(obs, p_before) - base,
                )
            )
            r = rows[-1]
            print(
                f"{obj} {n}: before {r.before_ms:.0f} ms, after {r.after_ms:.0f} ms, "
                f"Δ {r.d_after:+.3f} (before {r.d_before:+.3f})",
                file=sys.stderr,
                flush=True,
            )
    return rows


# ------------------------------------------------------------------ plans
@dataclass(frozen=True)
class PlanCase:
    n: int
    deadline: float
    latency: list[float]
    elapsed: list[float]
    fit_s: list[float]
    fit_opt_s: list[float]
    sampling: list[float]
    samples: list[int]
    cut: int
    budget: list[float]


def bench_plans(objects: list[str], cases: list[tuple[int, float]], calls: int) -> list[PlanCase]:
    import time

    import httpx

    out = []
    log = Path(tempfile.mkdtemp()) / "server.log"
    env = {
        "GRASPBANDIT_DB": str(log.parent / "graspbandit.db"),
        "GRASPBANDIT_API_KEYS": "[]",
        "GRASPBANDIT_SAMPLER": "local",
    }
    shift = 0
    with api_server(env, log) as url:
        for n, deadline in cases:
            rec: dict[str, list[Any]] = {k: [] for k in PlanCase.__dataclass_fields__}
            cut = 0
            for i in range(calls):
                shift += 1
                wire = make_object(objects[i % len(objects)], n).observations.to_dict()
                # A new shape on every call: the SDF moved by a different nanometre.
                wire["sdf"] = (np.asarray(wire["sdf"]) + 1e-9 * shift).tolist()
                body = {
                    "shape": {"observations": wire},
                    "generate": {"count": 50, "seed": i},
                    "budget": {"deadline_s": deadline},
                }
                t0 = time.monotonic()
                r = httpx.post(f"{url}/v1/plan", json=body, timeout=120)
                took = time.monotonic() - t0
                r.raise_for_status()
                job = r.json()
                fit = job["settings"]["fit"]
                t = job["timings"]
                rec["latency"].append(took)
                rec["elapsed"].append(job["elapsed_s"])
                rec["fit_s"].append(t["fit_s"])
                rec["fit_opt_s"].append(fit.get("seconds", 0.0))
                rec["sampling"].append(t["sampling_s"] or 0.0)
                rec["samples"].append(job["samples"])
                rec["budget"].append(fit.get("time_budget_s") or 0.0)
                cut += bool(fit["cut_short"])
                print(
                    f"plan {n}×{n} @{deadline}: elapsed {job['elapsed_s']:.3f} s, "
                    f"fit_s {t['fit_s']:.3f} (optimisation {fit.get('seconds', 0.0):.3f}), "
                    f"{job['samples']} samples",
                    file=sys.stderr,
                    flush=True,
                )
            out.append(
                PlanCase(
                    n,
                    deadline,
                    rec["latency"],
                    rec["elapsed"],
                    rec["fit_s"],
                    rec["fit_opt_s"],
                    rec["sampling"],
                    rec["samples"],
                    cut,
                    rec["budget"],
                )
            )
    return out


# ---------------------------------------------------------------- report
def markdown_fits(rows: list[FitRow]) -> str:
    lines = [
        f"| object | n×n | N observed | three starts ({REFERENCE}, ms CPU) "
        f"| fit before ({BEFORE}, ms CPU) | fit after (ms CPU) "
        f"| × | likelihood evaluations | ΔLML after (nat) | ΔLML before (nat) |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        lines.append(
            f"| {r.obj} | {r.n}×{r.n} | {r.train:,} | {r.ref_ms:.0f} | {r.before_ms:.0f} "
            f"| {r.after_ms:.0f} "
            f"| {r.before_ms / r.after_ms:.1f}× | {r.evaluations} "
            f"| {r.d_after:+.3f} | {r.d_before:+.3f} |"
        )
    for n in sorted({r.n for r in rows}):
        rs = [r for r in rows if r.n == n]
        lines.append(
            f"| **all {len(rs)}** | {n}×{n} | | {min(r.ref_ms for r in rs):.0f}–"
            f"{max(r.ref_ms for r in rs):.0f} | {min(r.before_ms for r in rs):.0f}–"
            f"{max(r.before_ms for r in rs):.0f} | {min(r.after_ms for r in rs):.0f}–"
            f"{max(r.after_ms for r in rs):.0f} | | | worst {min(r.d_after for r in rs):+.3f} "
            f"| worst {min(r.d_before for r in rs):+.3f} |"
        )
    return "\n".join(lines)


def _p(xs: list[float], q: float) -> float:
    return float(np.percentile(xs, q))


def markdown_plans(cases: list[PlanCase]) -> str:
    lines = [
        "| n×n | deadline (s) | calls | latency p50 / max (s) | elapsed_s p50 / max "
        "| fit budget (s) | fit_s p50 / max | of which optimisation p50 | cut short "
        "| sampling_s p50 (share of deadline) | samples p50 |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for c in cases:
        lines.append(
            f"| {c.n}×{c.n} | {c.deadline} | {len(c.latency)} "
            f"| {_p(c.latency, 50):.3f} / {max(c.latency):.3f} "
            f"| {_p(c.elapsed, 50):.3f} / {max(c.elapsed):.3f} | {_p(c.budget, 50):.3f} "
            f"| {_p(c.fit_s, 50):.3f} / {max(c.fit_s):.3f} | {_p(c.fit_opt_s, 50):.3f} "
            f"| {c.cut} of {len(c.latency)} "
            f"| {_p(c.sampling, 50):.3f} ({_p(c.sampling, 50) / c.deadline:.0%}) "
            f"| {_p(c.samples, 50):,.0f} |"
        )
    return "\n".join(lines)


def plot(rows: list[FitRow], path: Path) -> None:
    sizes = sorted({r.n for r in rows})
    fig, axes = plt.subplots(1, len(sizes), figsize=(5 * len(sizes), 4), squeeze=False)
    for ax, n in zip(axes[0], sizes, strict=True):
        rs = [r for r in rows if r.n == n]
        x = np.arange(len(rs))
        ax.bar(x - 0.2, [r.before_ms for r in rs], 0.4, label=f"before ({BEFORE})")
        ax.bar(x + 0.2, [r.after_ms for r in rs], 0.4, label="after")
        ax.axhline(100 if n <= 25 else 300, color="k", ls=":", label="goal (#14)")
        ax.set_xticks(x, [r.obj for r in rs], rotation=60, fontsize=7)
        ax.set_ylabel("hyperparameter fit, ms CPU (one core)")
        ax.set_title(f"{n}×{n}")
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", default="25,64")
    ap.add_argument("--objects", default=",".join(list_objects()))
    ap.add_argument("--repeats", type=int, default=3, help="best of this many fits")
    ap.add_argument("--plans", type=int, default=10, help="calls per deadline case (0: none)")
    ap.add_argument("--cases", default="25:0.5,64:0.5,64:1.0", help="n:deadline_s, ...")
    ap.add_argument("--quick", action="store_true", help="two objects at 25×25, no plans")
    ap.add_argument("--skip-fits", action="store_true", help="the plans only")
    ap.add_argument("--out", default="fit")
    args = ap.parse_args(argv)
    objects = args.objects.split(",")
    sizes = [int(s) for s in args.sizes.split(",")]
    if args.quick:
        objects, sizes, args.plans, args.repeats = objects[:2], [25], 0, 1
    info = RunInfo.start()
    rows = [] if args.skip_fits else bench_fits(objects, sizes, args.repeats)
    cases = []
    if args.plans > 0:
        spec = [(int(a), float(b)) for a, b in (c.split(":") for c in args.cases.split(","))]
        cases = bench_plans(objects, spec, args.plans)
    report = "\n\n".join(
        [
            "# GPIS hyperparameter fit: before / after, and deadline-bounded plans",
            f"Command: `{command_line(__file__, argv)}`",
            info.header(timings=False),
            "Fit times: process CPU time of `GPIS._optimise`, best of "
            f"{args.repeats}. ΔLML: log marginal likelihood on the whole training set "
            f"minus that of the three-start fit at {REFERENCE}.",
            markdown_fits(rows),
        ]
        + (
            [
                "Plans: `POST /v1/plan`, new observations inline each call, 50 generated "
                "grasps, local backend; wall-clock figures from the job's own record.",
                markdown_plans(cases),
            ]
            if cases
            else []
        )
    )
    write_results(args.out, report + "\n", (lambda p: plot(rows, p)) if rows else None)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
