"""``graspbandit demo`` runs end to end and leaves a result and a picture."""

from __future__ import annotations

import json
from pathlib import Path

from graspbandit.service.cli import main


def test_demo_prints_best_grasp_and_writes_picture(tmp_path: Path, capsys) -> None:
    rc = main(["demo", "--object", "loofa", "--n", "16", "--grasps", "20", "--samples", "60",
               "--out", str(tmp_path)])
    assert rc == 0
    out = capsys.readouterr().out
    assert "best grasp #" in out
    result = json.loads((tmp_path / "loofa.json").read_text())
    assert result["best"]["index"] == result["top"][0]["index"]
    assert result["best"]["ci"][0] <= result["best"]["mean"] <= result["best"]["ci"][1]
    assert (tmp_path / "loofa.png").read_bytes()[:4] == b"\x89PNG"


def test_demo_rejects_unknown_object(tmp_path: Path, capsys) -> None:
    assert main(["demo", "--object", "teapot", "--out", str(tmp_path)]) == 2
    assert "object" in capsys.readouterr().err
