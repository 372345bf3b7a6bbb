"""Fixtures of the API tests: an in-process app with keys, a fitted shape on it."""

from __future__ import annotations

from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from api_helpers import KEY, OTHER_KEY, serve, settings, shape_body


@pytest.fixture
async def api(tmp_path: Path) -> AsyncIterator[httpx.AsyncClient]:
    """The app with two API keys, called with ``KEY``."""
    async with serve(settings(tmp_path, api_keys=[KEY, OTHER_KEY]), KEY) as client:
        yield client


@pytest.fixture
async def shape(api: httpx.AsyncClient) -> dict[str, Any]:
    """A shape on ``api`` whose gp is given in full (nothing to fit)."""
    r = await api.post("/v1/shapes", json=shape_body())
    assert r.status_code == 201, r.text
    return r.json()
