"""The store's filesystem full under load (a 16 MiB tmpfs, needs root to mount)."""

from __future__ import annotations

import os
import shutil
from typing import Any

import drills
import pytest

pytestmark = [
    pytest.mark.slow,
    pytest.mark.timeout(180),
    pytest.mark.skipif(
        os.geteuid() != 0 or shutil.which("mount") is None, reason="mounting a tmpfs needs root"
    ),
]


@pytest.fixture(scope="module")
def drill(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    return drills.disk_full(
        tmp_path_factory.mktemp("full"), robots=2, during_s=4.0, log=lambda *a: None
    )


def test_a_full_disk_corrupts_nothing_and_the_service_recovers(drill: dict[str, Any]) -> None:
    assert drill["integrity_check"] == "ok"
    assert drill["server_alive"]
    assert drill["pre_jobs"] > 0 and drill["pre_jobs_lost"] == 0
    assert drill["recover_s_after_free"] is not None
    assert drill["post_plans"] > 0 and drill["post_jobs_lost"] == 0
    assert drill["during"]["timeouts"] == 0


def test_a_full_disk_answers_a_clear_error(drill: dict[str, Any]) -> None:
    # Was a 500 internal_error and a dropped connection (fixed in d697710).
    err = drill["sample_error"]
    assert err["status"] in (503, 507), err
    assert "store" in err["body"] or "disk" in err["body"]
    assert err["retry_after"] is not None
    assert drill["during"]["transport_errors"] == 0
