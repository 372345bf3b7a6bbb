"""Objects from real font outlines: matplotlib's bundled DejaVu Sans.

A glyph's Bézier outline (``matplotlib.textpath.TextPath``) is flattened into
closed polygons, scaled so its larger side spans :data:`GLYPH_SPAN` of the unit
workspace and centred there; inside is the even–odd rule (holes of ``A``,
``&``...). Nothing is downloaded: the font ships with matplotlib.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path as FilePath

import matplotlib
import numpy as np
from matplotlib.font_manager import FontProperties
from matplotlib.ft2font import FT2Font
from matplotlib.path import Path
from matplotlib.textpath import TextPath

from graspbandit.workers.objects.shapes import PolygonShape

__all__ = ["FONT_FILE", "GLYPH_SPAN", "glyph_shape", "has_glyph"]

FONT_FILE = FilePath(matplotlib.get_data_path()) / "fonts" / "ttf" / "DejaVuSans.ttf"
GLYPH_SPAN = 0.55
"""Larger side of the glyph's bounding box, as a fraction of the workspace side."""
_CURVE_SAMPLES = 16  # points per quadratic/cubic piece; chord error ≪ any grid cell


@lru_cache(maxsize=1)
def _font() -> FT2Font:
    return FT2Font(str(FONT_FILE))


def has_glyph(char: str) -> bool:
    """Whether DejaVu Sans has a glyph for the single character ``char``."""
    return len(char) == 1 and _font().get_char_index(ord(char)) != 0


def _flatten(path: Path) -> list[np.ndarray]:
    """Closed polylines (k, 2) from a path of lines and Bézier pieces."""
    loops: list[list[np.ndarray]] = []
    ts = np.linspace(0.0, 1.0, _CURVE_SAMPLES)[1:]
    for bezier, code in path.iter_bezier():
        if code == Path.MOVETO:
            loops.append([bezier.control_points[-1:]])
        elif code in (Path.LINETO, Path.CLOSEPOLY):
            loops[-1].append(bezier.control_points[-1:])
        else:
            loops[-1].append(bezier(ts))
    out = []
    for pieces in loops:
        loop = np.concatenate(pieces)
        keep = np.r_[True, np.any(np.diff(loop, axis=0) != 0, axis=1)]  # drop repeats
        loop = loop[keep]
        if len(loop) < 3:
            continue
        if not np.array_equal(loop[0], loop[-1]):
            loop = np.vstack([loop, loop[:1]])
        out.append(loop)
    return out


@lru_cache(maxsize=64)
def glyph_shape(char: str) -> PolygonShape:
    """The glyph ``char`` as a polygon shape in unit coordinates.

    Raises
    ------
    ValueError
        If the font has no glyph or no outline for ``char`` (e.g. a space).
    """
    if not has_glyph(char):
        raise ValueError(f"DejaVu Sans has no glyph for {char!r}")
    path = TextPath((0.0, 0.0), char, size=1.0, prop=FontProperties(fname=FONT_FILE))
    loops = _flatten(path)
    if not loops:
        raise ValueError(f"the glyph {char!r} has no outline")
    allv = np.concatenate(loops)
    lo, hi = allv.min(axis=0), allv.max(axis=0)
    scale = GLYPH_SPAN / float(np.max(hi - lo))
    mid = 0.5 * (lo + hi)
    return PolygonShape(loops=tuple((loop - mid) * scale + 0.5 for loop in loops))
