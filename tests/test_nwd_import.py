"""Importing the authors' released checkpoints: the key map, and refusals of bad and unsafe files.

The authors' code is not imported here: ``tests/data/nwd_state_dicts.json`` records their state_dicts'
names and shapes (written by ``benchmarks/parity_nwd.py --dump-names`` from their modules), and the
numerical parity itself is measured by that benchmark.
"""

from __future__ import annotations

import json
import pickle
from pathlib import Path

import pytest

torch = pytest.importorskip("torch")

from typer.testing import CliRunner  # noqa: E402

from wavediff.cli import app  # noqa: E402
from wavediff.models.errors import InvalidCheckpoint  # noqa: E402
from wavediff.models.nn.checkpoint import build_networks  # noqa: E402
from wavediff.models.nn.nwd_import import import_nwd, nwd_preset, read_state_dict  # noqa: E402

RECORDED = Path(__file__).parent / "data" / "nwd_state_dicts.json"


def _names_and_shapes(module: torch.nn.Module) -> dict[str, list[int]]:
    return {k: list(v.shape) for k, v in module.state_dict().items()}


@pytest.fixture(scope="module")
def recorded() -> dict[str, dict[str, list[int]]]:
    return json.loads(RECORDED.read_text())


@pytest.fixture(scope="module")
def paper_nets() -> dict[str, torch.nn.Module]:
    return build_networks(nwd_preset("nwd", conditional=True, unconditional=True))


def test_the_recorded_official_names_are_ours_tensor_for_tensor(recorded: dict, paper_nets: dict) -> None:
    gen = paper_nets["generator"]
    assert _names_and_shapes(gen.unconditional) == recorded["generator"]
    assert _names_and_shapes(gen.conditional) == recorded["conditional_generator"]
    assert _names_and_shapes(paper_nets["detail"]) == recorded["detail"]
    encoder = {k.removeprefix("encoder."): v for k, v in recorded["autoencoder"].items() if k.startswith("encoder.")}
    assert _names_and_shapes(paper_nets["encoder"]) == encoder
    assert any(k.startswith("decoder.") for k in recorded["autoencoder"])  # the part import-nwd ignores


def _synthetic(shapes: dict[str, list[int]], prefix: str = "module.", seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return {prefix + k: torch.randn(s, generator=g) if s else torch.tensor(0) for k, s in shapes.items()}


@pytest.fixture(scope="module")
def official_files(tmp_path_factory: pytest.TempPathFactory, recorded: dict) -> dict[str, Path]:
    """Synthetic checkpoints with the official names and shapes, saved as their trainer saves them."""
    folder = tmp_path_factory.mktemp("official")
    files = {}
    for role in ("generator", "conditional_generator", "detail", "autoencoder"):
        files[role] = folder / f"{role}.pth"
        torch.save(_synthetic(recorded[role], seed=len(files)), files[role])
    return files


def test_paper_size_import_maps_every_tensor(official_files: dict[str, Path], tmp_path: Path) -> None:
    report = import_nwd(official_files["conditional_generator"], official_files["detail"], tmp_path / "m",
                        encoder=official_files["autoencoder"], unconditional=official_files["generator"])
    assert report["conditional"] and report["unconditional"] and report["ignored"]["count"] > 0
    from safetensors.torch import load_file

    stored = load_file(str(tmp_path / "m" / "generator.safetensors"))
    source = read_state_dict(official_files["conditional_generator"])
    for k, v in source.items():  # the values, not only the names, land where they belong
        torch.testing.assert_close(stored[f"conditional.{k}"], v, rtol=0, atol=0)
    card = (tmp_path / "m" / "README.md").read_text()
    assert "sha256" in card and "MIT" in card and report["files"]["encoder"]["sha256"] in card


def test_with_or_without_the_dataparallel_prefix(recorded: dict, tmp_path: Path) -> None:
    for prefix in ("module.", ""):
        path = tmp_path / f"detail{prefix or 'plain'}.pth"
        torch.save(_synthetic(recorded["detail"], prefix), path)
        assert set(read_state_dict(path)) == set(recorded["detail"])


def test_missing_unexpected_and_misshaped_tensors_are_named(official_files: dict[str, Path], recorded: dict,
                                                            tmp_path: Path) -> None:
    good = read_state_dict(official_files["detail"])
    name = "out.2.weight"
    cases = {
        "missing": {k: v for k, v in good.items() if k != name},
        "unexpected": {**good, "extra.weight": torch.zeros(1)},
        "mis-shaped": {**good, name: torch.zeros(3, 3)},
    }
    for kind, tensors in cases.items():
        path = tmp_path / f"{kind}.pth"
        torch.save(tensors, path)
        with pytest.raises(InvalidCheckpoint, match=kind) as info:
            import_nwd(official_files["generator"], path, tmp_path / kind)
        assert (name if kind != "unexpected" else "extra.weight") in str(info.value)
        assert not (tmp_path / kind).exists()  # nothing is written for a refused import


def test_a_truncated_file_is_refused_with_a_message(official_files: dict[str, Path], tmp_path: Path) -> None:
    data = official_files["detail"].read_bytes()
    cut = tmp_path / "cut.pth"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(InvalidCheckpoint, match="cut.pth: not a readable weights-only torch checkpoint"):
        read_state_dict(cut)


class _Payload:
    """Unpickling this would run ``open(marker, 'w')``: what a hostile checkpoint does."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):  # noqa: ANN204 - pickle protocol
        return (open, (str(self.marker), "w"))


def test_a_code_executing_pickle_is_refused_and_nothing_runs(tmp_path: Path) -> None:
    marker = tmp_path / "pwned"
    for name, save in (("zip.pth", lambda p: torch.save({"w": _Payload(marker)}, p)),
                       ("legacy.pth", lambda p: p.write_bytes(pickle.dumps({"w": _Payload(marker)})))):
        path = tmp_path / name
        save(path)
        assert not marker.exists()
        with pytest.raises(InvalidCheckpoint, match="not a readable weights-only"):
            read_state_dict(path)
        assert not marker.exists(), "loading ran pickled code"


def test_the_cli_refuses_in_one_line_without_a_traceback(official_files: dict[str, Path], tmp_path: Path) -> None:
    bad = tmp_path / "bad.pth"
    bad.write_bytes(b"not a checkpoint")
    result = CliRunner().invoke(app, ["import-nwd", "--generator", str(official_files["generator"]),
                                      "--detail", str(bad), "--out", str(tmp_path / "m")])
    assert result.exit_code == 2
    assert "Traceback" not in result.output and result.output.strip().count("\n") == 0
    assert result.output.startswith("error: bad.pth: not a readable weights-only torch checkpoint")
