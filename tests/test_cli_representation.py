"""The representation commands through the real CLI entry point."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import trimesh
from typer.testing import CliRunner

from wavediff.cli import app

runner = CliRunner()


def test_roundtrip_json_on_real_mesh(furniture_dir, tmp_path: Path) -> None:
    out = tmp_path / "rt.glb"
    res = runner.invoke(app, ["roundtrip", str(furniture_dir / "kenney_chair.glb"), "--resolution", "64",
                              "--levels", "3", "--out", str(out), "--json"])
    assert res.exit_code == 0, res.output
    report = json.loads(res.output.strip().splitlines()[-1])
    assert report["sizes"] == [64, 40, 28, 22]
    total = 22**3 + 28**3 + 40**3 + 64**3
    assert np.isclose(report["kept_fraction"], (22**3 + 28**3) / total)
    assert 0 < report["rel_l1_change"] < 0.5 and 0.3 < report["iou"] <= 1.0
    assert len(trimesh.load(out, force="mesh").faces) > 0


def test_roundtrip_all_details_is_exact(furniture_dir) -> None:
    res = runner.invoke(app, ["roundtrip", str(furniture_dir / "kenney_chair.glb"), "-r", "48", "-J", "2",
                              "-K", "2", "--json"])
    report = json.loads(res.output.strip().splitlines()[-1])
    assert report["kept_fraction"] == 1.0 and report["rel_l1_change"] < 1e-5 and report["iou"] > 0.999


def test_tsdf_and_synth(tmp_path: Path) -> None:
    mesh = tmp_path / "ball.obj"
    trimesh.creation.icosphere(3).export(mesh)
    res = runner.invoke(app, ["tsdf", str(mesh), "--resolution", "24", "--out", str(tmp_path / "b.npy")])
    assert res.exit_code == 0, res.output
    vol = np.load(tmp_path / "b.npy")
    assert vol.shape == (24, 24, 24) and vol.dtype == np.float32 and vol.min() == -0.1 and vol.max() == 0.1
    res = runner.invoke(app, ["synth", "table", str(tmp_path / "t"), "-n", "2", "--seed", "7", "-r", "32", "--tsdf"])
    assert res.exit_code == 0, res.output
    layout = json.loads((tmp_path / "t" / "layout.json").read_text())
    assert set(layout) == {"table_000007", "table_000008"} and "top" in layout["table_000007"]["parts"]
    assert len(trimesh.load(tmp_path / "t" / "table_000007.glb", force="mesh").faces) > 0
