"""Fixtures for the client tests (test doubles in ``client_fakes``)."""

from __future__ import annotations

from collections.abc import AsyncIterator, Iterator

import httpx
import pytest
from client_fakes import BASE, NO_JITTER, AsyncFakeSleep, FakeSleep, Script

from graspbandit.client import AsyncClient, Client


@pytest.fixture
def script() -> Script:
    return Script()


@pytest.fixture
def sleep() -> FakeSleep:
    return FakeSleep()


@pytest.fixture
def client(script: Script, sleep: FakeSleep) -> Iterator[Client]:
    c = Client(BASE, api_key="secret-key", retries=NO_JITTER, transport=httpx.MockTransport(script))
    c._sleep, c._clock = sleep, sleep.clock
    yield c
    c.close()


@pytest.fixture
def asleep() -> AsyncFakeSleep:
    return AsyncFakeSleep()


@pytest.fixture
async def aclient(script: Script, asleep: AsyncFakeSleep) -> AsyncIterator[AsyncClient]:
    c = AsyncClient(
        BASE, api_key="secret-key", retries=NO_JITTER, transport=httpx.MockTransport(script)
    )
    c._sleep, c._clock = asleep, asleep.clock
    yield c
    await c.aclose()
