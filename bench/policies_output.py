"""Figures and saved runs of the Fig. 8 benchmark (``bench_policies.py``): the per-object
anytime plots, the parallel-worker plot, and the ``.npz`` store of each job's curves."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from graspbandit.service.rewards import RewardTable

__all__ = ["DEFAULT_LABEL", "EPSILONS", "TARGET", "load_runs", "plot", "save_runs"]

DEFAULT_LABEL = "top_two_thompson"
"""The default policy's configuration label (bold in the tables, thick in the plots)."""
EPSILONS = (0.01, 0.05)
"""ε of P(ε-good): E[Q_rec] ≥ (1 - ε) max E[Q]."""
TARGET = 0.95
"""The P(ε-good) every table counts samples to."""


def plot(results: list[dict[str, Any]], tables: dict[str, RewardTable], out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    objects = list(dict.fromkeys(r["object"] for r in results))
    for o in objects:
        mu = tables[o].means
        best = mu.max()
        fig, ax = plt.subplots(1, 3, figsize=(16, 4.5))
        for r in results:
            if r["object"] != o or r["parallel"] != 1:
                continue
            x = r["checks"]
            reg = (best - mu[r["recs"][:, :, r["rule"]]]) / best
            lw = 2.5 if r["label"] == DEFAULT_LABEL else 1.2
            (line,) = ax[0].loglog(x, np.maximum(reg.mean(axis=0), 1e-5), lw=lw, label=r["label"])
            ax[0].loglog(
                x,
                np.maximum(np.quantile(reg, 0.9, axis=0), 1e-5),
                lw=lw * 0.7,
                ls="--",
                color=line.get_color(),
            )
            for k, (e, ls) in enumerate(zip(EPSILONS, ("-", ":"), strict=True)):
                p = (reg <= e).mean(axis=0)
                ax[1 + k].semilogx(x, p, lw=lw, ls=ls, color=line.get_color(), label=r["label"])
        ax[0].set(
            xlabel="samples",
            ylabel="simple regret / best E[Q]",
            title=f"{o}: mean (solid) and 90th percentile (dashed)",
        )
        for k, e in enumerate(EPSILONS):
            ax[1 + k].axhline(TARGET, color="k", lw=0.6)
            ax[1 + k].set(
                xlabel="samples",
                ylabel=f"P(recommendation {int(e * 100)} %-good)",
                ylim=(-0.02, 1.02),
                title=f"{o}: ε = {int(e * 100)} % of best E[Q]",
            )
        ax[0].legend(fontsize=7)
        fig.tight_layout()
        fig.savefig(out / f"policies_{o}.png", dpi=110)
        plt.close(fig)
    par = [r for r in results if r["label"] == DEFAULT_LABEL]
    if len({r["parallel"] for r in par}) > 1:
        fig, ax = plt.subplots(1, len(objects), figsize=(5 * len(objects), 4), squeeze=False)
        for j, o in enumerate(objects):
            mu = tables[o].means
            for r in sorted((r for r in par if r["object"] == o), key=lambda r: r["parallel"]):
                good = mu[r["recs"][:, :, r["rule"]]] >= 0.99 * mu.max()
                ax[0, j].semilogx(r["checks"], good.mean(axis=0), label=f"W = {r['parallel']}")
            ax[0, j].axhline(TARGET, color="k", lw=0.6)
            ax[0, j].set(
                title=f"{o}: {DEFAULT_LABEL}, ε = 1 %",
                xlabel="samples",
                ylabel="P(1 %-good)",
                ylim=(-0.02, 1.02),
            )
            ax[0, j].legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(out / "policies_parallel.png", dpi=110)
        plt.close(fig)


def save_runs(path: Path, results: list[dict[str, Any]], fc: list[dict[str, Any]]) -> None:
    flat: dict[str, Any] = {}
    for i, r in enumerate(results):
        for k, v in r.items():
            flat[f"r{i}/{k}"] = np.asarray(v)
    for i, f in enumerate(fc):
        for k, v in f.items():
            flat[f"f{i}/{k}"] = np.asarray(v)
    np.savez_compressed(path, **flat)


def load_runs(path: Path) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    groups: dict[str, dict[str, Any]] = {}
    with np.load(path) as data:
        for key in data.files:
            g, _, k = key.partition("/")
            v = data[key]
            groups.setdefault(g, {})[k] = v.item() if v.ndim == 0 else v
    res = [groups[g] for g in sorted((g for g in groups if g[0] == "r"), key=lambda s: int(s[1:]))]
    fc = [groups[g] for g in sorted((g for g in groups if g[0] == "f"), key=lambda s: int(s[1:]))]
    return res, fc
