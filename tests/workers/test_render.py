"""The GPIS picture is a real PNG that shows the object."""

from __future__ import annotations

import io

import numpy as np
from matplotlib import image

from graspbandit.workers.gpis import GPIS
from graspbandit.workers.objects import make_object
from graspbandit.workers.render import render_png


def test_render_png_draws_outline_and_grasps() -> None:
    obj = make_object("tape_roll", 16)
    gp = GPIS(seed=0).fit(obj.observations)
    plan = np.array([[[0.0, 0.15], [0.15, 0.15]], [[0.3, 0.15], [0.15, 0.15]]])
    png = render_png(
        gp,
        center_of_mass=np.array([0.15, 0.15]),
        grasps=[plan],
        observed=obj.observations.observed,
        shape_samples=3,
    )
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    pixels = image.imread(io.BytesIO(png))
    assert pixels.shape[0] > 200 and pixels.shape[1] > 200
    # The recommended grasp is drawn in green: some pixels must be distinctly green.
    rgb = pixels[..., :3]
    green = (rgb[..., 1] > 0.45) & (rgb[..., 0] < 0.35) & (rgb[..., 2] < 0.35)
    assert green.sum() > 50
