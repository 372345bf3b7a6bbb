"""The ``graspbandit`` command: ``demo`` end to end through the service, ``demo --offline``,
``plan FILE`` against a server, ``serve``'s settings."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from graspbandit.service import cli
from graspbandit.service.cli import main

needs_server = pytest.mark.skipif(
    importlib.util.find_spec("graspbandit.service.app") is None,
    reason="the server (graspbandit.service.app) has not landed",
)


@needs_server
def test_demo_runs_the_service_end_to_end(tmp_path: Path, capsys) -> None:
    rc = main(
        [
            "demo",
            "--n",
            "12",
            "--grasps",
            "10",
            "--budget",
            "1500",
            "--deadline",
            "5",
            "--out",
            str(tmp_path),
        ]
    )
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    assert "in-process" in captured.out and "best grasp #" in captured.out
    assert "best #" in captured.err and "100%" in captured.err  # the progress bar
    result = json.loads((tmp_path / "demo.json").read_text())
    job = result["job"]
    assert job["status"] == "done" and job["samples"] <= 1500
    best = job["best"]
    assert best["index"] == job["top"][0]["index"]
    assert best["ci"][0] <= best["mean"] <= best["ci"][1]
    assert len(result["grasps"]) == 10
    for name in ("demo.png", "interval.png"):
        assert (tmp_path / name).read_bytes()[:4] == b"\x89PNG"


def test_demo_offline_uses_the_core_alone(tmp_path: Path, capsys) -> None:
    rc = main(
        [
            "demo",
            "--offline",
            "--object",
            "loofa",
            "--n",
            "16",
            "--grasps",
            "20",
            "--samples",
            "60",
            "--out",
            str(tmp_path),
        ]
    )
    assert rc == 0
    captured = capsys.readouterr()
    out = captured.out
    assert "best grasp #" in out and "in-process" not in out
    # The one progress bar of the CLI: off a terminal, a line per tenth, ending at 100 %.
    bars = captured.err.strip().splitlines()
    assert 1 <= len(bars) <= 11 and bars[-1].endswith("60 / 60 samples"), bars
    assert "100%" in bars[-1]
    result = json.loads((tmp_path / "loofa.json").read_text())
    assert result["best"]["index"] == result["top"][0]["index"]
    assert result["best"]["ci"][0] <= result["best"]["mean"] <= result["best"]["ci"][1]
    assert (tmp_path / "loofa.png").read_bytes()[:4] == b"\x89PNG"


def test_demo_rejects_unknown_object(tmp_path: Path, capsys) -> None:
    assert main(["demo", "--object", "teapot", "--out", str(tmp_path)]) == 2
    assert "object" in capsys.readouterr().err


@pytest.fixture(scope="module")
def server_url(tmp_path_factory: pytest.TempPathFactory) -> Any:
    from graspbandit.service.settings import Settings

    db = tmp_path_factory.mktemp("cli") / "jobs.db"
    with cli.background_server(Settings(db=str(db), sampler="local", api_keys=[])) as url:
        yield url


def job_file(tmp_path: Path, **changes: Any) -> Path:
    yy, xx = np.mgrid[0:12, 0:12]
    sdf = (np.hypot(xx - 5.5, yy - 5.5) - 3.5) * 0.01
    body = {
        "shape": {
            "observations": {
                "sdf": sdf.tolist(),
                "origin": [0, 0],
                "resolution": 0.01,
                "noise": 1e-6,
            },
            "gp": {"variance": 5e-6, "lengthscale": 0.04, "noise_floor": 1e-6},
        },
        "generate": {"count": 4},
        "budget": {"samples": 120},
        **changes,
    }
    path = tmp_path / "job.json"
    path.write_text(json.dumps(body))
    return path


@needs_server
def test_plan_prints_the_final_result(tmp_path: Path, server_url: str, capsys) -> None:
    rc = main(["plan", str(job_file(tmp_path)), "--url", server_url])
    out = capsys.readouterr().out
    assert rc == 0
    result = json.loads(out)
    assert result["status"] == "done" and result["samples"] <= 120


@needs_server
def test_plan_reports_server_errors_with_the_field(tmp_path: Path, server_url: str, capsys) -> None:
    rc = main(["plan", str(job_file(tmp_path, budget={"deadline_s": 1e6})), "--url", server_url])
    assert rc == 2
    assert "body.budget.deadline_s" in capsys.readouterr().err


def test_plan_rejects_an_invalid_file_before_sending(tmp_path: Path, capsys) -> None:
    path = tmp_path / "bad.json"
    path.write_text(json.dumps({"shape": {"id": "s"}}))
    assert main(["plan", str(path), "--url", "http://127.0.0.1:9"]) == 2
    assert "exactly one of 'grasps' or 'generate'" in capsys.readouterr().err


def test_plan_without_a_server_fails_cleanly(tmp_path: Path, capsys) -> None:
    rc = main(["plan", str(job_file(tmp_path)), "--url", "http://127.0.0.1:9", "--retries", "0"])
    assert rc == 2
    assert "ConnectError" in capsys.readouterr().err


@pytest.fixture
def run_server_calls(monkeypatch: pytest.MonkeyPatch) -> list[tuple[Any, str, int]]:
    import graspbandit.service.app as app

    calls: list[tuple[Any, str, int]] = []
    monkeypatch.setattr(app, "run_server", lambda s, h, p: calls.append((s, h, p)))
    monkeypatch.delenv("GRASPBANDIT_SAMPLER", raising=False)
    return calls


@needs_server
def test_serve_joins_a_ray_cluster(run_server_calls: list) -> None:
    assert (
        main(
            [
                "serve",
                "--host",
                "127.0.0.1",
                "--port",
                "8123",
                "--ray-address",
                "ray://head:10001",
                "--db",
                ":memory:",
            ]
        )
        == 0
    )
    settings, host, port = run_server_calls[0]
    assert (host, port) == ("127.0.0.1", 8123)
    assert (settings.sampler, settings.ray_address, settings.db) == (
        "ray",
        "ray://head:10001",
        ":memory:",
    )


@needs_server
def test_serve_defaults_to_a_local_ray_unless_told_otherwise(
    run_server_calls: list, monkeypatch: pytest.MonkeyPatch
) -> None:
    main(["serve"])
    assert (run_server_calls[-1][0].sampler, run_server_calls[-1][0].ray_address) == ("ray", None)
    main(["serve", "--sampler", "local"])
    assert run_server_calls[-1][0].sampler == "local"
    monkeypatch.setenv("GRASPBANDIT_SAMPLER", "local")
    main(["serve"])
    assert run_server_calls[-1][0].sampler == "local"
    assert run_server_calls[-1][1:] == ("127.0.0.1", 8000)
