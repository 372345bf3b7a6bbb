"""``graspbandit serve`` prints the operator page's URL; ``graspbandit demo --keep-serving``
leaves its service up with the job's page until interrupted. Real processes, real HTTP."""

from __future__ import annotations

import os
import queue
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import httpx
import pytest

pytestmark = pytest.mark.slow

EXE = str(Path(sys.executable).with_name("graspbandit"))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _read_until(proc: subprocess.Popen, pattern: str, timeout: float) -> re.Match[str]:
    """Lines of ``proc``'s stdout until one matches ``pattern`` (or fail with what came).

    A thread reads the lines (a selector on the pipe would miss lines already in the
    file object's buffer)."""
    lines: queue.Queue[str | None] = queue.Queue()

    def pump() -> None:
        for line in proc.stdout:
            lines.put(line)
        lines.put(None)

    threading.Thread(target=pump, daemon=True).start()
    seen: list[str] = []
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            line = lines.get(timeout=0.5)
        except queue.Empty:
            continue
        if line is None:
            break
        seen.append(line)
        m = re.search(pattern, line)
        if m:
            return m
    raise AssertionError(f"no line matched {pattern!r}; output: {''.join(seen)}")


def _env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("GRASPBANDIT_")}
    env["PYTHONUNBUFFERED"] = "1"
    return env


def test_serve_prints_the_ui_url(tmp_path: Path) -> None:
    port = _free_port()
    cmd = [EXE, "serve", "--sampler", "local", "--port", str(port), "--db", str(tmp_path / "d.db")]
    proc = subprocess.Popen(
        cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=_env()
    )
    try:
        m = _read_until(proc, r"operator page: (\S+)", 60)
        url = m.group(1)
        assert url == f"http://127.0.0.1:{port}/ui/"
        deadline = time.monotonic() + 60
        while True:
            try:
                r = httpx.get(url, timeout=5)
                break
            except httpx.TransportError:
                assert time.monotonic() < deadline, "the server did not come up"
                time.sleep(0.2)
        assert r.status_code == 200 and "<title>Jobs" in r.text
    finally:
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=30)


def test_demo_keep_serving_leaves_the_job_page_up(tmp_path: Path) -> None:
    cmd = [EXE, "demo", "--n", "12", "--grasps", "8", "--budget", "800", "--deadline", "4"]
    cmd += ["--out", str(tmp_path), "--keep-serving"]
    proc = subprocess.Popen(
        cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, env=_env()
    )
    try:
        m = _read_until(proc, r"job page: (http://127\.0\.0\.1:\d+)/ui/jobs/(\S+)", 180)
        base, job_id = m.group(1), m.group(2)
        page = httpx.get(f"{base}/ui/jobs/{job_id}", timeout=10)
        assert page.status_code == 200 and 'id="picture"' in page.text
        job = httpx.get(f"{base}/v1/jobs/{job_id}", timeout=10).json()
        assert job["status"] == "done" and job["best"] is not None
        time.sleep(1.0)
        assert proc.poll() is None  # still serving
    finally:
        proc.send_signal(signal.SIGINT)
        rc = proc.wait(timeout=60)
    assert rc == 0
    with pytest.raises(httpx.TransportError):
        httpx.get(f"{base}/healthz", timeout=2)
