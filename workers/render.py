"""Pictures of a GPIS and its grasps (paper Figs. 5 and 7).

The picture shows the posterior mean surface (its zero level set is the most
likely outline), a spread of zero-crossings of sampled shapes (the outline's
uncertainty), the unobserved cells, the expected centre of mass and, if given,
grasp plans with their lines of action.
"""

from __future__ import annotations

import io
from collections.abc import Sequence

import matplotlib

matplotlib.use("Agg")  # headless: workers and servers have no display

import matplotlib.pyplot as plt
import numpy as np

from graspbandit.workers.gpis import GPIS
from graspbandit.workers.shape_sampling import field_distribution

__all__ = ["draw_gpis", "render_png"]


def draw_gpis(
    ax: plt.Axes,
    gpis: GPIS,
    *,
    center_of_mass: np.ndarray | None = None,
    grasps: Sequence[np.ndarray] = (),
    labels: Sequence[str] | None = None,
    shape_samples: int = 12,
    observed: np.ndarray | None = None,
    rng: np.random.Generator | None = None,
) -> None:
    """Draw the GPIS picture on ``ax``.

    Parameters
    ----------
    grasps : sequence of ndarray of shape (m, 2, 2)
        Grasp plans to draw; the first is highlighted as the recommendation.
    observed : ndarray of bool, shape (rows, cols), optional
        Cells that carried a measurement; the others are hatched grey.
    """
    ws = gpis.workspace_
    X = ws.cell_centers()
    mu = gpis.predict(X).reshape(ws.size)
    xmin, xmax, ymin, ymax = ws.extent
    xs = np.linspace(xmin, xmax, ws.cols)
    ys = np.linspace(ymin, ymax, ws.rows)
    lim = float(np.max(np.abs(mu))) or 1.0
    ax.imshow(
        mu,
        origin="lower",
        extent=(xmin, xmax, ymin, ymax),
        cmap="RdBu_r",
        vmin=-lim,
        vmax=lim,
        alpha=0.55,
        interpolation="bilinear",
    )
    if observed is not None and not observed.all():
        with plt.rc_context({"hatch.color": "0.55", "hatch.linewidth": 0.5}):
            ax.contourf(
                xs,
                ys,
                (~observed).astype(float),
                levels=[0.5, 1.5],
                colors="none",
                hatches=["////"],
            )
    if shape_samples > 0:
        rng = rng or np.random.default_rng(0)
        fields = field_distribution(gpis).sample(shape_samples, rng)
        for f in fields:
            ax.contour(xs, ys, f, levels=[0.0], colors="0.35", linewidths=0.6, alpha=0.6)
    ax.contour(xs, ys, mu, levels=[0.0], colors="k", linewidths=1.8)
    if center_of_mass is not None:
        ax.plot(*center_of_mass, marker="x", color="k", markersize=9, mew=2, label="centre of mass")
    for i, plan in enumerate(grasps):
        color = "tab:green" if i == 0 else "tab:orange"
        lw = 2.2 if i == 0 else 1.0
        for j, (a, b) in enumerate(np.asarray(plan)):
            ax.annotate(
                "", xy=b, xytext=a, arrowprops={"arrowstyle": "->", "color": color, "lw": lw}
            )
            if j == 0 and labels is not None and i < len(labels):
                ax.text(*a, labels[i], fontsize=7, color=color)
    ax.set_xlim(xmin, xmax)
    ax.set_ylim(ymin, ymax)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")


def render_png(gpis: GPIS, **kwargs: object) -> bytes:
    """The picture of :func:`draw_gpis` as PNG bytes."""
    fig, ax = plt.subplots(figsize=(5, 5), dpi=110)
    try:
        draw_gpis(ax, gpis, **kwargs)
        ax.set_title("GPIS: mean outline (black), sampled outlines (grey)", fontsize=9)
        buf = io.BytesIO()
        fig.savefig(buf, format="png", bbox_inches="tight")
        return buf.getvalue()
    finally:
        plt.close(fig)
