"""Fig. 8 with an independent truth (issue #16 item 5).

The Fig. 8 benchmark (``bench_policies.py``) replays a table of 5,000 samples
per arm and grades its recommendations by the same table's row means. Here a
second table of the same object and plans with independent samples
(``bench/make_reward_tables.py --samples 20000 --sample-seed 1 --suffix .truth``)
is the truth: its row means ``μ̃`` and their Monte-Carlo standard errors
``s̃ = sd / sqrt(S)``. Run from the repository root::

    .venv/bin/python bench/fig8_truth.py [--objects measuring_cup,water_bottle,stapler]

Writes ``bench/results/fig8_truth.md``:

* **Per object**: the best arm and runner-up by the truth, their gap and its
  standard error ``sqrt(s̃₁² + s̃₂²)``; the cell is **flagged** when the gap is
  below 1.96 of it (the runner-up lies within the truth's Monte-Carlo error, so
  which arm is best is not settled); the replay table's best arm and where the
  truth ranks it; the ε-good sets (ε = 1 %, 5 %) of both tables and how many
  arms lie within 1.96 s̃ of the truth's threshold ``(1 − ε) max μ̃``.
* **Per saved Fig. 8 job** (``--runs-dir``, default ``bench/results/runs``): the
  samples to P(ε-good) ≥ 0.95 graded by the replay table (as Fig. 8) and by the
  truth, with P(ε-good) at the end of the runs under each.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np
from policies_output import EPSILONS, load_runs

HERE = Path(__file__).resolve().parent
DATA = HERE / "data"
RESULTS = HERE / "results"
Z = 1.96


def table_stats(path: Path) -> tuple[np.ndarray, np.ndarray, int]:
    """Row means, their standard errors and the samples per row of a reward table."""
    with np.load(path) as d:
        s = d["samples"]
        means = s.mean(axis=1, dtype=np.float64)
        sd = s.std(axis=1, ddof=1, dtype=np.float64)
    return means, sd / math.sqrt(s.shape[1]), int(s.shape[1])


def compare(replay: np.ndarray, truth: np.ndarray, se: np.ndarray) -> dict[str, Any]:
    """The per-object comparison of the module docstring."""
    order = np.argsort(-truth)
    b, r = int(order[0]), int(order[1])
    gap = float(truth[b] - truth[r])
    gap_se = float(math.hypot(se[b], se[r]))
    rb = int(np.argmax(replay))
    out: dict[str, Any] = {
        "best": b,
        "best_mean": float(truth[b]),
        "best_se": float(se[b]),
        "runner_up": r,
        "runner_up_mean": float(truth[r]),
        "gap_rel": gap / float(truth[b]),
        "gap_se": gap_se,
        "flagged": gap < Z * gap_se,
        "replay_best": rb,
        "replay_best_truth_rank": int(np.flatnonzero(order == rb)[0]) + 1,
        "replay_best_truth_rel": float(truth[rb] / truth[b]),
        "replay_best_replay_mean": float(replay[rb]),
    }
    for e in EPSILONS:
        thr_t = (1 - e) * truth[b]
        good_t = truth >= thr_t
        good_r = replay >= (1 - e) * replay.max()
        out[f"good{e:g}"] = {
            "truth": int(good_t.sum()),
            "replay": int(good_r.sum()),
            "both": int((good_t & good_r).sum()),
            "near_threshold": int((np.abs(truth - thr_t) < Z * se).sum()),
        }
    return out


def samples_to_target(recs: np.ndarray, checks: np.ndarray, mu: np.ndarray, e: float) -> float:
    """First check from which P(ε-good) ≥ 0.95 holds to the end (as Fig. 8); inf if never."""
    ok = (mu[recs] >= (1 - e) * mu.max()).mean(axis=0) >= 0.95
    if not ok[-1]:
        return math.inf
    bad = np.flatnonzero(~ok)
    return float(checks[0] if bad.size == 0 else checks[bad[-1] + 1])


def regrade(objects: list[str], means: dict[str, tuple], runs_dir: Path) -> list[dict[str, Any]]:
    rows = []
    for path in sorted(runs_dir.glob("c__*.npz")):
        for res in load_runs(path)[0]:
            o = res["object"]
            if o not in objects:
                continue
            replay, truth = means[o]
            recs = res["recs"][:, :, res["rule"]]
            row = {"object": o, "label": res["label"], "parallel": res["parallel"]}
            row["runs"] = int(recs.shape[0])
            row["end"] = float(res["checks"][-1])
            for e in EPSILONS:
                for name, mu in (("replay", replay), ("truth", truth)):
                    row[f"n_{name}_{e:g}"] = samples_to_target(recs, res["checks"], mu, e)
                    good = mu[recs[:, -1]] >= (1 - e) * mu.max()
                    row[f"p_{name}_{e:g}"] = float(good.mean())
            rows.append(row)
    return rows


def _n(x: float, end: float) -> str:
    return f"> {end:,.0f}" if not math.isfinite(x) else f"{x:,.0f}"


def report(cmp: dict[str, dict[str, Any]], rows: list[dict[str, Any]], samples: dict) -> str:
    lines = [
        "# Fig. 8 with an independent truth (issue #16 item 5)",
        "",
        "Truth: a second table of the same object and plans, independent samples "
        "(`make_reward_tables.py --sample-seed 1 --suffix .truth`); flagged: the truth's "
        f"runner-up within {Z} standard errors of the gap (Monte-Carlo error) of its best.",
        "",
        "| object | truth samples / arm | truth best E[Q] ± se | runner-up | gap | gap / se "
        "| flagged | replay's best: truth rank, share of best | 1 %-good arms: replay, truth, "
        "both, near threshold | 5 %-good arms: same |",
        "|---|---:|---:|---:|---:|---:|---|---:|---:|---:|",
    ]
    for o, c in cmp.items():
        g1, g5 = c["good0.01"], c["good0.05"]
        lines.append(
            f"| {o} | {samples[o]:,} | {c['best_mean']:.4f} ± {c['best_se']:.4f} "
            f"(arm {c['best']}) | {c['runner_up_mean']:.4f} (arm {c['runner_up']}) | "
            f"{100 * c['gap_rel']:.2f} % | {c['gap_rel'] * c['best_mean'] / c['gap_se']:.1f} | "
            f"{'**yes**' if c['flagged'] else 'no'} | #{c['replay_best_truth_rank']}, "
            f"{100 * c['replay_best_truth_rel']:.1f} % | {g1['replay']}, {g1['truth']}, "
            f"{g1['both']}, {g1['near_threshold']} | {g5['replay']}, {g5['truth']}, "
            f"{g5['both']}, {g5['near_threshold']} |"
        )
    if rows:
        lines += [
            "",
            "Saved Fig. 8 jobs regraded: samples to P(ε-good) ≥ 0.95 and P(ε-good) at the end "
            "of the runs, graded by the replay table (as Fig. 8) and by the truth.",
            "",
            "| object | policy | W | runs | ε | samples: replay | truth | P(ε-good) at end: "
            "replay | truth | flagged |",
            "|---|---|---:|---:|---:|---:|---:|---:|---:|---|",
        ]
        for r in rows:
            for e in EPSILONS:
                lines.append(
                    f"| {r['object']} | `{r['label']}` | {r['parallel']} | {r['runs']} | "
                    f"{int(e * 100)} % | {_n(r[f'n_replay_{e:g}'], r['end'])} | "
                    f"{_n(r[f'n_truth_{e:g}'], r['end'])} | {r[f'p_replay_{e:g}']:.2f} | "
                    f"{r[f'p_truth_{e:g}']:.2f} | "
                    f"{'**yes**' if cmp[r['object']]['flagged'] else 'no'} |"
                )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--objects", default="measuring_cup,water_bottle,stapler")
    ap.add_argument("--suffix", default=".truth", help="the truth tables' file-name suffix")
    ap.add_argument(
        "--runs-dir", type=Path, default=RESULTS / "runs", help="bench_policies.py's saved jobs"
    )
    a = ap.parse_args(argv)
    objects = [o for o in a.objects.split(",") if (DATA / f"{o}{a.suffix}.npz").exists()]
    if not objects:
        raise SystemExit("no truth tables: run bench/make_reward_tables.py --sample-seed 1 ...")
    cmp, means, samples = {}, {}, {}
    for o in objects:
        replay, _, _ = table_stats(DATA / f"{o}.npz")
        truth, se, samples[o] = table_stats(DATA / f"{o}{a.suffix}.npz")
        cmp[o] = compare(replay, truth, se)
        means[o] = (replay, truth)
    text = report(cmp, regrade(objects, means, a.runs_dir), samples)
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "fig8_truth.md").write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
