"""Dataset preparation: chunks, manifest with hashes, skipped inputs with reasons, resume; streaming."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import trimesh

from wavediff.models.data.dataset import CoefficientDataset
from wavediff.models.data.prepare import prepare


def test_prepare_folder_with_bad_mesh_and_resume(tmp_path: Path) -> None:
    src = tmp_path / "src"
    src.mkdir()
    trimesh.creation.icosphere(2).export(src / "ball.obj")
    trimesh.creation.box().export(src / "box.stl")
    (src / "broken.obj").write_text("v 0 0 0\nv nan 1 0\nv 0 1 0\nf 1 2 3\n")
    out = tmp_path / "ds"
    summary = prepare(str(src), out, resolution=32, levels=2, chunk_size=2)
    assert summary["shapes"] == 2 and summary["skipped"] == 1 and summary["coarse_size"] == 20
    metas = [json.loads(p.read_text()) for p in sorted(out.glob("chunk_*.json"))]
    skipped = [s for m in metas for s in m["skipped"]]
    assert skipped[0]["id"] == "broken" and "NaN" in skipped[0]["reason"]
    shapes = [s for m in metas for s in m["shapes"]]
    assert all(len(s["sha256"]) == 64 for s in shapes)
    mtime = (out / "chunk_00000.coarse.npy").stat().st_mtime_ns
    again = prepare(str(src), out, resolution=32, levels=2, chunk_size=2)  # resumes: nothing recomputed
    assert again["shapes"] == 2 and (out / "chunk_00000.coarse.npy").stat().st_mtime_ns == mtime
    ds = CoefficientDataset(out)
    c, d = ds[0]
    assert c.shape == (20, 20, 20) and d.shape == (24, 24, 24)


def test_prepare_synth_and_stream(tmp_path: Path) -> None:
    out = tmp_path / "synth"
    summary = prepare("synth:chair:5:10", out, resolution=32, levels=2, chunk_size=2, workers=1)
    assert summary["shapes"] == 5 and summary["chunks"] == 3
    ds = CoefficientDataset(out)
    assert ds.ids[0] == "chair_000010"
    first = [b[0].clone() for b, _ in zip(ds.batches(2, seed=3), range(4), strict=False)]
    resumed = next(ds.batches(2, seed=3, start_step=3))[0]
    np.testing.assert_array_equal(first[3].numpy(), resumed.numpy())
    assert first[0].shape == (2, 1, 20, 20, 20)
