"""Dataset preparation: chunks, manifest with hashes, skipped inputs with reasons, resume; streaming."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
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


def _ids(out: Path) -> list[str]:
    return [s["id"] for p in sorted(out.glob("chunk_*.json")) for s in json.loads(p.read_text())["shapes"]]


def test_shards_are_disjoint_and_merge_into_the_whole_set(tmp_path: Path) -> None:
    """Three shards of 12 procedural shapes cover every id once; merged, training reads them as one set, in
    the same arrays as a one-process run."""
    from wavediff.models.data.prepare import merge

    whole = prepare("synth:chair:12:0", tmp_path / "whole", resolution=32, levels=2, chunk_size=4)
    parts = [tmp_path / f"part{k}" for k in (1, 2, 3)]
    for k, part in enumerate(parts, start=1):
        prepare("synth:chair:12:0", part, resolution=32, levels=2, chunk_size=4, shard=(k, 3))
    shard_ids = [_ids(p) for p in parts]
    assert sorted(sum(shard_ids, [])) == sorted(_ids(tmp_path / "whole")) and all(shard_ids)
    assert len(set(sum(shard_ids, []))) == whole["shapes"] == 12
    summary = merge(parts, tmp_path / "merged")
    assert summary["shapes"] == 12 and summary["parts"] == 3
    merged, ref = CoefficientDataset(tmp_path / "merged"), CoefficientDataset(tmp_path / "whole")
    for i, shape_id in enumerate(merged.ids):
        np.testing.assert_array_equal(merged[i][0], ref[ref.ids.index(shape_id)][0])
    with pytest.raises(ValueError, match="is in both"):
        merge([parts[0], parts[0]], tmp_path / "twice")


def test_shard_of_a_shape_does_not_depend_on_the_rest_of_the_folder() -> None:
    from wavediff.models.data.prepare import list_sources, parse_shard

    small = {s.id for s in list_sources("synth:table:20:0", shard=(2, 4))}
    large = {s.id for s in list_sources("synth:table:200:0", shard=(2, 4))}
    assert small and small == {i for i in large if int(i.split("_")[1]) < 20}
    for bad in ("0/2", "3/2", "1-2", "a/b"):
        with pytest.raises(ValueError, match="--shard"):
            parse_shard(bad)


def _shapenet(root: Path) -> None:
    """ShapeNetCore v2 and v1 models under a synset folder, with their materials and textures beside them,
    one v2 file broken, and one model in both layouts (v2 wins)."""
    for model_id, v2 in (("1a2b", True), ("3c4d", False), ("5e6f", True), ("7a8b", True)):
        folder = root / "03001627" / model_id
        mesh_dir = folder / "models" if v2 else folder
        mesh_dir.mkdir(parents=True)
        name = "model_normalized.obj" if v2 else "model.obj"
        (mesh_dir / name.replace(".obj", ".mtl")).write_text("newmtl a\n")
        (folder / "images").mkdir()
        if model_id == "5e6f":
            (mesh_dir / name).write_bytes(b"v 0 0 0\nf 1 2 3 4 5\n\x00\xff garbage")
        else:
            trimesh.creation.box(extents=(1.0, 0.5 + len(model_id) * 0.01, 0.3)).export(mesh_dir / name)
    trimesh.creation.icosphere(1).export(root / "03001627" / "7a8b" / "model.obj")  # v1 copy of a v2 model


def test_shapenet_layouts_split_file_and_failure_report(tmp_path: Path) -> None:
    src, out = tmp_path / "ShapeNetCore", tmp_path / "ds"
    _shapenet(src)
    split = tmp_path / "train.txt"
    split.write_text("# train\n1a2b\n3c4d\n5e6f\n")
    from wavediff.models.data.prepare import list_sources, read_split

    sources = {s.id: s.ref for s in list_sources(str(src))}
    assert sorted(sources) == ["1a2b", "3c4d", "5e6f", "7a8b"]
    assert sources["7a8b"].endswith("models/model_normalized.obj") and sources["3c4d"].endswith("3c4d/model.obj")
    summary = prepare(str(src), out, resolution=32, levels=2, split=read_split(split))
    assert summary["shapes"] == 2 and summary["skipped"] == 1 and sorted(_ids(out)) == ["1a2b", "3c4d"]
    header, row = (out / "failures.tsv").read_text().splitlines()
    assert header == "id\tpath\treason" and row.startswith("5e6f\t") and "5e6f/models/model_normalized.obj" in row
    csv_split = tmp_path / "all.csv"
    csv_split.write_text("id,synsetId,subSynsetId,modelId,split\n1,03001627,1,1a2b,train\n2,03001627,1,3c4d,test\n")
    assert read_split(csv_split, "test") == {"3c4d"}


def test_prepare_cli_shards_and_merges(tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from wavediff.cli import app

    runner = CliRunner()
    for k in (1, 2):
        res = runner.invoke(app, ["prepare", "synth:chair:4:0", str(tmp_path / f"p{k}"), "-r", "32", "-J", "2",
                                  "--shard", f"{k}/2"])
        assert res.exit_code == 0, res.output
    res = runner.invoke(app, ["prepare", "--merge", str(tmp_path / "p1"), str(tmp_path / "p2"), str(tmp_path / "all")])
    assert res.exit_code == 0 and json.loads(res.output)["shapes"] == 4, res.output
    res = runner.invoke(app, ["prepare", "synth:chair:4:0", str(tmp_path / "x"), "--shard", "3/2"])
    assert res.exit_code == 2 and "k must be between 1 and n" in res.output


def test_training_reads_the_authors_coefficient_arrays(tmp_path: Path) -> None:
    """Arrays in the authors' layout (one float32 file per level, ``{cat}_{clip}_{wavelet}_{level}_{pad}``),
    made with the same wavelet and zero padding, train without preparing meshes again."""
    import torch

    from wavediff.models.data.shapes import make_shape
    from wavediff.models.representation.wavelet import coarse_detail
    from wavediff.models.training.trainer import TrainConfig, Trainer

    volumes = torch.stack([torch.from_numpy(make_shape("chair", s).tsdf(32)) for s in range(5)])[:, None]
    coarse, detail = coarse_detail(volumes, 2)
    folder = tmp_path / "Dataset"
    folder.mkdir()
    np.save(folder / "03001627_0.1_bior6.8_2_zero.npy", coarse[:, 0].numpy().astype(np.float32))
    np.save(folder / "03001627_0.1_bior6.8_1_zero.npy", detail[:, 0].numpy().astype(np.float32))
    np.save(folder / "03001627_0.1_bior6.8_2_zero_testing.npy", coarse[:2, 0].numpy().astype(np.float32))
    np.save(folder / "03001627_0.1_bior6.8_1_zero_testing.npy", detail[:2, 0].numpy().astype(np.float32))
    ds = CoefficientDataset(folder)
    assert len(ds) == 5 and ds.ids[0] == "03001627_00000"
    assert ds.config == {"resolution": 32, "levels": 2, "wavelet": "bior6.8", "clip": 0.1, "coarse_size": 20,
                         "detail_size": 24}
    np.testing.assert_allclose(ds[3][0], coarse[3, 0].numpy(), rtol=1e-6)
    assert len(CoefficientDataset(folder / "03001627_0.1_bior6.8_2_zero_testing.npy")) == 2
    cfg = TrainConfig(role="generator", data=str(folder), out=str(tmp_path / "run"), preset="tiny", batch_size=2,
                      steps=3, ckpt_every=3, val_size=2, encoder=True,
                      val_data=str(folder / "03001627_0.1_bior6.8_2_zero_testing.npy"))
    Trainer(cfg).train()
    assert (tmp_path / "run" / "latest" / "generator.safetensors").is_file()
