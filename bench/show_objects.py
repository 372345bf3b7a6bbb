"""Render every bundled object at n=25 into ``bench/results/objects.png``.

Per object, two panels: what the simulated camera observed (grey: unobserved;
blue: observed cells measured inside; arrow: viewing direction) and the noise
standard deviation map (mm, log colour scale). The red line is the true outline.

    .venv/bin/python bench/show_objects.py [--n 25] [--seed 0] [--out PATH]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.colors import ListedColormap, LogNorm

from graspbandit.workers.objects import list_objects, make_object


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=25)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--out", type=Path, default=Path(__file__).parent / "results" / "objects.png"
    )
    args = parser.parse_args()

    names = list_objects()
    cols = 2  # objects per figure row
    rows = -(-len(names) // cols)
    fig, axes = plt.subplots(rows, 2 * cols, figsize=(5.0 * cols, 2.7 * rows))
    fig.subplots_adjust(left=0.01, right=0.9, bottom=0.01, top=0.97, wspace=0.05, hspace=0.15)
    states = ListedColormap(["0.55", "white", "#9ecae1"])  # unobserved, free, inside
    norm = LogNorm(vmin=3.0, vmax=60.0)
    image = None
    for k, name in enumerate(names):
        obj = make_object(name, args.n, seed=args.seed)
        obs = obj.observations
        xmin, xmax, ymin, ymax = obs.workspace.extent
        h = obs.workspace.resolution
        box = (xmin - h / 2, xmax + h / 2, ymin - h / 2, ymax + h / 2)
        state = np.where(obs.observed, np.where(obs.sdf < 0, 2, 1), 0)
        std_mm = np.ma.masked_where(~obs.observed, np.sqrt(obs.noise) * 1e3)
        ax_obs, ax_noise = axes[k // cols, 2 * (k % cols)], axes[k // cols, 2 * (k % cols) + 1]
        ax_obs.imshow(
            state, origin="lower", extent=box, cmap=states, vmin=0, vmax=2, interpolation="nearest"
        )
        ax_noise.set_facecolor("0.55")
        image = ax_noise.imshow(
            std_mm, origin="lower", extent=box, cmap="viridis", norm=norm, interpolation="nearest"
        )
        for ax in (ax_obs, ax_noise):
            for loop in obj.outline:
                ax.plot(loop[:, 0], loop[:, 1], color="red", lw=1.0)
            ax.set_xticks([])
            ax.set_yticks([])
            ax.set_aspect("equal")
        centre = np.array([(xmin + xmax) / 2, (ymin + ymax) / 2])
        tail = centre - 0.47 * (xmax - xmin) * obj.camera
        ax_obs.annotate(
            "",
            xy=tail + 0.12 * (xmax - xmin) * obj.camera,
            xytext=tail,
            arrowprops={"arrowstyle": "->", "color": "black", "lw": 1.5},
        )
        ax_obs.set_title(f"{name}: observed {obs.observed.mean():.0%}", fontsize=9)
        ax_noise.set_title("noise std (mm)", fontsize=9)
    for k in range(len(names), rows * cols):
        axes[k // cols, 2 * (k % cols)].axis("off")
        axes[k // cols, 2 * (k % cols) + 1].axis("off")
    if image is not None:
        fig.colorbar(image, cax=fig.add_axes((0.92, 0.3, 0.015, 0.4)), label="noise std (mm)")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=90)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
