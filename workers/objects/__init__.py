"""Bundled objects: procedural household objects and font glyphs with simulated observations.

Stand-ins for the household objects of Laskey et al. (2015), Fig. 4
(:data:`OBJECT_NAMES`), plus ``glyph:<char>`` shapes from matplotlib's bundled
DejaVu Sans. :func:`make_object` gives the true signed distance on an n×n
workspace grid and the :class:`~graspbandit.workers.observations.GridObservations`
of a simulated noisy, partial depth camera (:mod:`.sensor`). Nothing is
downloaded.

Modules: :mod:`.shapes` (implicit and polygon shapes, exact signed distances),
:mod:`.glyphs` (font outlines), :mod:`.sensor` (occlusion and noise),
:mod:`.library` (the catalogue).
"""

from graspbandit.workers.objects.library import (
    DEFAULT_EXTENT,
    DEFAULT_NOISE_STD,
    GLYPH_PREFIX,
    MAX_N,
    MIN_N,
    OBJECT_NAMES,
    BundledObject,
    list_objects,
    make_object,
)

__all__ = [
    "DEFAULT_EXTENT",
    "DEFAULT_NOISE_STD",
    "GLYPH_PREFIX",
    "MAX_N",
    "MIN_N",
    "OBJECT_NAMES",
    "BundledObject",
    "list_objects",
    "make_object",
]
