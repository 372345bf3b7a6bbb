"""Shared fixtures: small fitted models that several test modules reuse."""

from __future__ import annotations

import pytest
from builders import ellipse_observations

from graspbandit.workers.gpis import GPIS


@pytest.fixture(scope="session")
def ellipse_gpis() -> GPIS:
    """A fitted GPIS of a half-occluded ellipse (uncertain on its far side)."""
    return GPIS(seed=0).fit(ellipse_observations())
