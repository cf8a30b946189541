"""Light Field Distance: the original descriptor tool, wavediff's matcher, and their agreement.

Needs the tool built by scripts/build_lfd.sh (``make test`` builds it and sets ``WAVEDIFF_REQUIRE_LFD=1``,
which turns a missing tool into a failure instead of a skip).
"""

from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np
import pytest
import trimesh
from service_fixtures import setup_missing

from wavediff.models.evaluation import lfd


@pytest.fixture(scope="module")
def tool() -> lfd.LFDTool:
    try:
        return lfd.LFDTool.find()
    except lfd.LFDUnavailable as exc:
        setup_missing(str(exc), "WAVEDIFF_REQUIRE_LFD")
        raise


def _rotated(mesh: trimesh.Trimesh, angle: float, axis: tuple[float, float, float]) -> trimesh.Trimesh:
    out = mesh.copy()
    out.apply_transform(trimesh.transformations.rotation_matrix(angle, axis))
    return out


@pytest.fixture(scope="module")
def shapes() -> dict[str, trimesh.Trimesh]:
    from wavediff.models.data.shapes.families import make_shape
    from wavediff.models.representation.meshing import volume_to_mesh

    box = trimesh.creation.box((1.0, 0.5, 0.3))
    chair = volume_to_mesh(make_shape("chair", 3).tsdf(48))
    moved = chair.copy()
    moved.apply_scale(2.5)
    moved.apply_translation((3.0, -1.0, 0.5))
    return {
        "box": box, "box_rot": _rotated(box, 0.4, (0, 1, 0)),
        "cylinder": trimesh.creation.cylinder(0.3, 1.0), "sphere": trimesh.creation.icosphere(3),
        "chair": chair, "chair_rot": _rotated(chair, 0.5, (0, 1, 0)), "chair_moved": moved,
        "chair2": volume_to_mesh(make_shape("chair", 7).tsdf(48)),
        "table": volume_to_mesh(make_shape("table", 3).tsdf(48)),
    }


@pytest.fixture(scope="module")
def desc(tool: lfd.LFDTool, shapes: dict[str, trimesh.Trimesh]) -> dict[str, lfd.Descriptor]:
    names = list(shapes)
    return dict(zip(names, lfd.describe_meshes([shapes[n] for n in names], workers=2, tool=tool), strict=True))


def test_descriptors_are_deterministic_and_identical_meshes_give_zero(
        tool: lfd.LFDTool, shapes: dict[str, trimesh.Trimesh], desc: dict[str, lfd.Descriptor]) -> None:
    again = lfd.describe_meshes([shapes["chair"]], tool=tool)[0]
    for field in ("art", "fd", "cir", "ecc"):
        assert np.array_equal(getattr(again, field), getattr(desc["chair"], field))
    assert lfd.lfd_distance(desc["chair"], again, tool) == 0
    assert lfd.lfd_distance(desc["box"], desc["box"], tool) == 0


def test_rotated_and_moved_copies_are_near(tool: lfd.LFDTool, desc: dict[str, lfd.Descriptor]) -> None:
    d = {k: lfd.lfd_distance(desc["chair"], desc[k], tool) for k in ("chair_rot", "chair_moved", "table")}
    assert d["chair_moved"] < 0.05 * d["table"], d  # the tool normalises translation and scale
    assert 0 < d["chair_rot"] < 0.5 * d["table"], d  # rotation: nearest of 60 alignments, not exact


def test_known_pairs_are_ordered(tool: lfd.LFDTool, desc: dict[str, lfd.Descriptor]) -> None:
    def d(a: str, b: str) -> int:
        return lfd.lfd_distance(desc[a], desc[b], tool)

    assert d("box", "box_rot") < d("box", "cylinder") < d("box", "sphere")
    assert d("chair", "chair_rot") < d("chair", "chair2") < d("chair", "table")
    assert d("chair", "sphere") > d("chair", "table")


def test_matrix_is_symmetric_with_zero_diagonal(tool: lfd.LFDTool, desc: dict[str, lfd.Descriptor]) -> None:
    group = [desc[k] for k in ("box", "cylinder", "chair", "table")]
    full = lfd.pairwise_lfd(group, group, tool)
    assert np.array_equal(full, full.T) and not full.diagonal().any()
    assert np.array_equal(lfd.pairwise_lfd(group, None, tool), full)


def test_matcher_equals_the_pypi_binary_except_its_missing_eccentricity(
        tool: lfd.LFDTool, shapes: dict[str, trimesh.Trimesh], desc: dict[str, lfd.Descriptor],
        tmp_path: Path) -> None:
    """The package's ``Distance`` on the same descriptor files: equal to ``pypi_compat`` on every ordered pair,
    and nonzero on a shape against itself, which is the defect the real matcher fixes."""
    names = ["box", "box_rot", "chair", "table"]
    with lfd.virtual_display() as env:
        lfd.stage(tmp_path, tool)
        for n in names:
            lfd._write_obj(tmp_path / f"{n}.obj", shapes[n].vertices, shapes[n].faces)
            subprocess.run([str(tool.home / "3DAlignment"), n], cwd=tmp_path, env=env, check=True,
                           capture_output=True, timeout=300)
    for a in names:
        for b in names:
            out = subprocess.run([str(tool.home / "Distance"), a, b], cwd=tmp_path, capture_output=True,
                                 timeout=60).stdout  # its `void main` leaves the exit code undefined
            binary = int(out.split(b"SIMILARITY:")[1].split()[0])
            assert binary == lfd.lfd_distance(desc[a], desc[b], tool, pypi_compat=True), (a, b)
            if a == b:
                assert binary > 0 and lfd.lfd_distance(desc[a], desc[b], tool) == 0


def test_bad_input_and_missing_tool(tool: lfd.LFDTool, tmp_path: Path) -> None:
    with lfd.virtual_display() as env:
        with pytest.raises(ValueError, match="non-empty triangle mesh"):
            lfd.describe(np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64), env, tool)
        with pytest.raises(ValueError, match="finite"):
            lfd.describe(np.full((3, 3), np.nan), np.array([[0, 1, 2]]), env, tool)
    with pytest.raises(lfd.LFDUnavailable, match="build_lfd.sh"):
        lfd.LFDTool.find(tmp_path)


def test_evaluate_commands_take_lfd(tool: lfd.LFDTool, shapes: dict[str, trimesh.Trimesh],
                                    desc: dict[str, lfd.Descriptor], tmp_path: Path) -> None:
    import json

    from typer.testing import CliRunner

    from wavediff.cli import app

    def folder(name: str, items: dict[str, str]) -> Path:
        out = tmp_path / name
        out.mkdir()
        for stem, key in items.items():
            shapes[key].export(out / f"{stem}.obj")
        return out

    gen = folder("gen", {"a": "chair", "b": "table"})
    ref = folder("ref", {"a": "chair_rot", "b": "box", "c": "chair2"})
    runner = CliRunner()
    res = runner.invoke(app, ["evaluate", "inversion", "--inputs", str(gen), "--outputs", str(ref), "--metrics",
                              "cd,lfd", "--points", "256", "--json", str(tmp_path / "inv.json"), "--no-progress"])
    assert res.exit_code == 0, res.output
    inv = json.loads((tmp_path / "inv.json").read_text())
    assert inv["per_shape"]["a"]["LFD"] == lfd.lfd_distance(desc["chair"], desc["chair_rot"], tool)
    assert inv["per_shape"]["b"]["LFD"] == lfd.lfd_distance(desc["table"], desc["box"], tool)
    assert "LFD (raw)" in res.output

    res = runner.invoke(app, ["evaluate", "generation", "--generated", str(gen), "--reference", str(ref),
                              "--metrics", "lfd", "--json", str(tmp_path / "gen.json"), "--no-progress"])
    assert res.exit_code == 0, res.output
    data = json.loads((tmp_path / "gen.json").read_text())
    # MMD over the references: nearest generated shape of chair_rot, box and chair2
    near = [min(lfd.lfd_distance(desc[g], desc[r], tool) for g in ("chair", "table"))
            for r in ("chair_rot", "box", "chair2")]
    assert data["MMD-LFD"] == pytest.approx(np.mean(near)) and "1-NNA-LFD" in data

    res = runner.invoke(app, ["evaluate", "novelty", "--generated", str(gen), "--train", str(ref), "--metrics",
                              "cd,lfd", "--out", str(tmp_path / "nov"), "--points", "256", "--no-progress"])
    assert res.exit_code == 0, res.output
    report = json.loads((tmp_path / "nov" / "novelty.json").read_text())
    assert report["metric"] == "CD" and report["LFD"]["shapes"][0]["nearest_train"] == "a"
    assert (tmp_path / "nov" / "histogram_lfd.png").is_file()

    points = tmp_path / "points"
    points.mkdir()
    np.save(points / "a.npy", np.random.default_rng(0).random((256, 3)))
    res = runner.invoke(app, ["evaluate", "inversion", "--inputs", str(points), "--outputs", str(ref),
                              "--metrics", "lfd", "--no-progress"])
    assert res.exit_code != 0 and "point cloud" in res.output
