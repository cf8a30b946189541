"""Detail-predictor pairs from the generator's round trip: exact decoding, layout, bounds, reproducibility."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from wavediff.models.data.dataset import CoefficientDataset
from wavediff.models.data.prepare import prepare
from wavediff.models.inference.pipeline import Pipeline
from wavediff.models.representation import wavelet
from wavediff.models.training.detail_pairs import build_detail_pairs, corrected_detail, round_trip_steps
from wavediff.models.training.trainer import TrainConfig, Trainer


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("pairs")
    prepare("synth:table:5:0", root / "data", resolution=32, levels=2, chunk_size=4)
    model = Pipeline.random("tiny", seed=0).save(root / "model")
    return root / "data", model


def test_round_trip_steps_run_from_t0_down_to_zero() -> None:
    assert round_trip_steps(300, 50) == [300, 250, 200, 150, 100, 50]
    assert round_trip_steps(120, 50) == [120, 80, 40]
    assert round_trip_steps(10, 50) == [10]  # always at least one step


def test_corrected_detail_decodes_the_perturbed_coarse_to_the_exact_low_pass() -> None:
    g = torch.Generator().manual_seed(0)
    pyr = wavelet.decompose(torch.randn(2, 1, 32, 32, 32, generator=g), 2)
    c, d, size = pyr.coarse, pyr.details[1], (pyr.sizes[1],) * 3
    c2 = c + 0.3 * torch.randn(c.shape, generator=g)
    d2 = corrected_detail(c, d, c2, "bior6.8")
    torch.testing.assert_close(wavelet.synthesis(c2, size) + d2, wavelet.synthesis(c, size) + d, atol=1e-5,
                               rtol=1e-5)
    assert not torch.allclose(d2, d)  # the detail does take up the coarse error


def test_pairs_keep_the_exact_set_and_add_reproducible_round_trips(tiny: tuple[Path, Path], tmp_path: Path) -> None:
    data, model = tiny
    info = build_detail_pairs(model, data, tmp_path / "a", t_range=(20, 60), stride=20, batch=4)
    ds, src = CoefficientDataset(tmp_path / "a"), CoefficientDataset(data)
    assert len(ds) == 2 * len(src) and info["shapes"] == len(src)
    exact = [i for i, k in enumerate(ds.ids) if "~" not in k]
    assert [ds.ids[i] for i in exact] == src.ids
    for j, i in enumerate(exact):
        np.testing.assert_array_equal(ds[i][0], src[j][0])
    perturbed = [i for i, k in enumerate(ds.ids) if k.endswith("~0")]
    assert any(not np.allclose(ds[i][0], src[j][0]) for j, i in enumerate(perturbed))
    again = build_detail_pairs(model, data, tmp_path / "b", t_range=(20, 60), stride=20, batch=4)
    assert again == info
    np.testing.assert_array_equal(CoefficientDataset(tmp_path / "b")[perturbed[0]][0], ds[perturbed[0]][0])
    build_detail_pairs(model, data, tmp_path / "c", t_range=(20, 60), batch=4, keep_exact=False)
    only = CoefficientDataset(tmp_path / "c")
    assert len(only) == len(src) and all(k.endswith("~0") for k in only.ids)


def test_detail_training_reads_the_pairs(tiny: tuple[Path, Path], tmp_path: Path) -> None:
    data, model = tiny
    build_detail_pairs(model, data, tmp_path / "p", t_range=(20, 60), stride=20, batch=4)
    cfg = TrainConfig(role="detail", data=str(tmp_path / "p"), val_data=str(data), out=str(tmp_path / "run"),
                      preset="tiny", batch_size=4, lr=2e-3, steps=3, ckpt_every=3, val_size=4)
    assert np.isfinite(Trainer(cfg).train()["val_loss"])


def test_pairs_refuse_a_dataset_of_other_sizes(tiny: tuple[Path, Path], tmp_path: Path) -> None:
    data, _ = tiny
    other = Pipeline.random("cpu", seed=0).save(tmp_path / "cpu_model")
    with pytest.raises(ValueError, match="sizes"):
        build_detail_pairs(other, data, tmp_path / "x")
