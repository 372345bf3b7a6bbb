"""Shared fixtures: small fitted models that several test modules reuse."""

from __future__ import annotations

import os

# One BLAS thread, as the service runs: tests on 2 shared cores must not oversubscribe.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import pytest
from builders import ellipse_observations

from graspbandit.workers.gpis import GPIS


@pytest.fixture(scope="session")
def ellipse_gpis() -> GPIS:
    """A fitted GPIS of a half-occluded ellipse (uncertain on its far side)."""
    return GPIS(seed=0).fit(ellipse_observations())
