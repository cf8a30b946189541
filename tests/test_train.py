"""Tiny-config training: loss goes down, checkpoints round-trip, resume equals an uninterrupted run."""

from __future__ import annotations

import csv
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from wavediff.models.config import get_preset
from wavediff.models.data.prepare import prepare
from wavediff.models.nn.checkpoint import build_networks, load_checkpoint, save_checkpoint
from wavediff.models.training.export import export_model
from wavediff.models.training.trainer import TrainConfig, Trainer


@pytest.fixture(scope="module")
def tiny_data(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("data") / "tiny"
    prepare("synth:chair:6:0", out, resolution=32, levels=2, chunk_size=4)
    return out


def _cfg(role: str, data: Path, out: Path, **kw) -> TrainConfig:
    base = dict(role=role, data=str(data), out=str(out), preset="tiny", batch_size=4, lr=2e-3,
                ckpt_every=5, val_size=4, seed=0, encoder=role == "generator")
    base.update(kw)
    return TrainConfig(**base)


def test_detail_training_reduces_loss(tiny_data: Path, tmp_path: Path) -> None:
    tr = Trainer(_cfg("detail", tiny_data, tmp_path / "d", steps=30, ckpt_every=30))
    before = tr.validate(tr.nets)
    result = tr.train()
    assert result["val_loss"] < 0.7 * before


def test_generator_training_reduces_loss(tiny_data: Path, tmp_path: Path) -> None:
    tr = Trainer(_cfg("generator", tiny_data, tmp_path / "g", steps=40, ckpt_every=40))
    before = tr.validate(tr.nets)
    result = tr.train()
    assert result["val_loss"] < before
    assert (tmp_path / "g" / "latest" / "encoder_ema.safetensors").is_file()
    with open(tmp_path / "g" / "log.csv") as f:
        row = list(csv.DictReader(f))[-1]
    # The code's worth: EMA val loss with every z dropped vs none (a collapsed encoder makes them equal).
    assert float(row["val_uncond_ema"]) > 0 and float(row["val_cond_ema"]) > 0


def test_high_t_weight_moves_the_loss_to_where_the_shape_is_lost() -> None:
    from wavediff.models.diffusion.schedule import Schedule

    sched = Schedule()
    np.testing.assert_array_equal(sched.loss_weights(1.0), np.ones(sched.T))  # the paper's uniform loss
    w = sched.loss_weights(20.0)
    assert w.mean() == pytest.approx(1.0)
    assert np.all(np.diff(w) >= 0) and w[-1] / w[0] == pytest.approx(20.0)
    assert w[100] == w[0] and w[900] == w[-1]  # ε weight while SNR > 1, capped x₀ weight at large t
    with pytest.raises(ValueError):
        sched.loss_weights(0.5)


def test_weighted_training_scales_each_sample_and_validation_stays_uniform(tiny_data: Path,
                                                                          tmp_path: Path) -> None:
    plain = Trainer(_cfg("generator", tiny_data, tmp_path / "u", steps=1))
    heavy = Trainer(_cfg("generator", tiny_data, tmp_path / "w", steps=1, high_t_weight=20.0))
    coarse = plain.val[0]

    def loss(tr: Trainer, weighted: bool) -> float:
        with torch.no_grad():
            return float(tr.loss(tr.nets, coarse, None, torch.Generator().manual_seed(3), latent_drop=0.0,
                                 weighted=weighted))

    assert loss(heavy, False) == pytest.approx(loss(plain, True))  # same init, same draws
    assert loss(heavy, True) != pytest.approx(loss(heavy, False), rel=1e-3)
    assert heavy.validate(heavy.nets) == pytest.approx(plain.validate(plain.nets))


def test_resume_matches_uninterrupted(tiny_data: Path, tmp_path: Path) -> None:
    straight = Trainer(_cfg("generator", tiny_data, tmp_path / "a", steps=10))
    straight.train()
    part = Trainer(_cfg("generator", tiny_data, tmp_path / "b", steps=10))
    part.train(steps=5)
    resumed = Trainer(_cfg("generator", tiny_data, tmp_path / "b", steps=10), resume=True)
    assert resumed.step == 5
    resumed.train()
    for k, v in straight.nets["generator"].state_dict().items():
        torch.testing.assert_close(resumed.nets["generator"].state_dict()[k], v, rtol=1e-4, atol=1e-5)
    with pytest.raises(FileExistsError):
        Trainer(_cfg("generator", tiny_data, tmp_path / "b", steps=10))


def test_cosine_schedule_decays_to_zero_and_a_resumed_run_follows_it(tiny_data: Path, tmp_path: Path) -> None:
    from wavediff.models.training.trainer import scheduled_lr

    assert scheduled_lr(1e-3, "constant", 7, 10) == 1e-3
    lrs = [scheduled_lr(1e-3, "cosine", k, 10) for k in range(11)]
    assert lrs[0] == pytest.approx(1e-3) and lrs[5] == pytest.approx(5e-4) and lrs[10] == pytest.approx(0.0)
    assert all(a > b for a, b in zip(lrs, lrs[1:], strict=False))
    with pytest.raises(ValueError, match="lr_schedule"):
        Trainer(_cfg("detail", tiny_data, tmp_path / "x", steps=4, lr_schedule="linear"))
    straight = Trainer(_cfg("detail", tiny_data, tmp_path / "a", steps=6, lr_schedule="cosine"))
    straight.train()
    assert straight.opt.param_groups[0]["lr"] == pytest.approx(scheduled_lr(2e-3, "cosine", 5, 6))
    part = Trainer(_cfg("detail", tiny_data, tmp_path / "b", steps=6, lr_schedule="cosine"))
    part.train(steps=3)
    resumed = Trainer(_cfg("detail", tiny_data, tmp_path / "b", steps=6, lr_schedule="cosine"), resume=True)
    resumed.train()
    for k, v in straight.nets["detail"].state_dict().items():
        torch.testing.assert_close(resumed.nets["detail"].state_dict()[k], v, rtol=1e-4, atol=1e-5)


def test_export_round_trip(tiny_data: Path, tmp_path: Path) -> None:
    g = Trainer(_cfg("generator", tiny_data, tmp_path / "g", steps=5))
    g.train()
    d = Trainer(_cfg("detail", tiny_data, tmp_path / "d", steps=5))
    d.train()
    choice = export_model(tmp_path / "g", tmp_path / "d", tmp_path / "model", half=True)
    assert set(choice) == {"generator", "encoder", "detail"}
    preset, nets = load_checkpoint(tmp_path / "model")
    assert preset.name == "tiny" and set(nets) == {"generator", "encoder", "detail"}
    src = g.ema if choice["generator"] == "ema" else g.nets
    ref = src["generator"].state_dict()
    for k, v in nets["generator"].state_dict().items():
        torch.testing.assert_close(v, ref[k].float(), rtol=1e-2, atol=1e-3)  # float16 storage


def _trained_model(data: Path, tmp_path: Path, name: str, half: bool) -> Path:
    """A generator and a detail run of 5 steps each, exported to ``tmp_path / name``."""
    for role in ("generator", "detail"):
        Trainer(_cfg(role, data, tmp_path / f"{name}_{role}", steps=5)).train()
    export_model(tmp_path / f"{name}_generator", tmp_path / f"{name}_detail", tmp_path / name, half=half)
    return tmp_path / name


def test_init_from_starts_a_new_run_from_exported_weights(tiny_data: Path, tmp_path: Path) -> None:
    _trained_model(tiny_data, tmp_path, "model", half=False)
    _, exported = load_checkpoint(tmp_path / "model")
    warm = Trainer(_cfg("generator", tiny_data, tmp_path / "warm", steps=5, init_from=str(tmp_path / "model")))
    assert warm.step == 0
    for name in ("generator", "encoder"):
        ref = exported[name].state_dict()
        for k, v in warm.nets[name].state_dict().items():
            torch.testing.assert_close(v, ref[k])
        for k, v in warm.ema[name].state_dict().items():
            torch.testing.assert_close(v, ref[k])
    cold = Trainer(_cfg("generator", tiny_data, tmp_path / "cold", steps=5))
    assert warm.validate(warm.nets) < cold.validate(cold.nets)
    with pytest.raises(ValueError, match="architecture"):
        Trainer(_cfg("generator", tiny_data, tmp_path / "x", preset="cpu", init_from=str(tmp_path / "model")))


def test_init_from_a_legacy_encoder_head_is_refused_with_the_reason(tiny_data: Path, tmp_path: Path) -> None:
    tiny = get_preset("tiny")
    legacy = tiny.with_(encoder=replace(tiny.encoder, head="mean"))
    save_checkpoint(tmp_path / "legacy", legacy, build_networks(legacy))
    with pytest.raises(ValueError, match="'mean' head; train from scratch"):
        Trainer(_cfg("generator", tiny_data, tmp_path / "warm", steps=5, init_from=str(tmp_path / "legacy")))


def test_export_keeps_the_detail_predictor_of_a_model_folder(tiny_data: Path, tmp_path: Path) -> None:
    _trained_model(tiny_data, tmp_path, "first", half=True)
    g2 = Trainer(_cfg("generator", tiny_data, tmp_path / "g2", steps=5, seed=1))
    g2.train()
    choice = export_model(tmp_path / "g2", tmp_path / "first", tmp_path / "second", half=True)
    assert choice["detail"].startswith("from ")
    _, first = load_checkpoint(tmp_path / "first")
    _, second = load_checkpoint(tmp_path / "second")
    for k, v in second["detail"].state_dict().items():
        torch.testing.assert_close(v, first["detail"].state_dict()[k], rtol=0, atol=0)  # fp16 → fp16: lossless
    w1, w2 = (m["generator"].state_dict()["inp.weight"] for m in (first, second))
    assert not torch.equal(w1, w2)


def test_export_keeps_generator_encoder_and_clamp_of_a_model_folder(tiny_data: Path, tmp_path: Path) -> None:
    """A retrained detail predictor ships beside a model's unchanged generator, encoder, prior and config."""
    _trained_model(tiny_data, tmp_path, "first", half=True)
    Trainer(_cfg("detail", tiny_data, tmp_path / "d2", steps=5, seed=1)).train()
    (tmp_path / "first" / "recon_points.json").write_text("{}")
    choice = export_model(tmp_path / "first", tmp_path / "d2", tmp_path / "second", version="9")
    assert choice["generator"].startswith("from ") and choice["encoder"].startswith("from ")
    assert choice["detail"] in ("ema", "raw")
    p1, first = load_checkpoint(tmp_path / "first")
    p2, second = load_checkpoint(tmp_path / "second")
    assert p2.extra["coarse_range"] == p1.extra["coarse_range"] and p2.version == "9"
    for name in ("generator", "encoder"):
        for k, v in second[name].state_dict().items():
            torch.testing.assert_close(v, first[name].state_dict()[k], rtol=0, atol=0)
    assert not torch.equal(first["detail"].state_dict()["inp.weight"], second["detail"].state_dict()["inp.weight"])
    assert (tmp_path / "second" / "recon_points.json").is_file()


def test_bf16_training_follows_fp32_and_keeps_fp32_weights(tiny_data: Path, tmp_path: Path) -> None:
    """bf16 autocast is a speed setting: same batches and noise, fp32 weights, a loss near fp32's."""
    runs = {}
    for precision in ("fp32", "bf16"):
        tr = Trainer(_cfg("generator", tiny_data, tmp_path / precision, steps=10, ckpt_every=10,
                          precision=precision, channels_last=precision == "fp32"))
        runs[precision] = (tr, tr.train())
    (fp32, r32), (bf16, r16) = runs["fp32"], runs["bf16"]
    assert all(p.dtype == torch.float32 for p in bf16.nets["generator"].parameters())
    assert np.isfinite(r16["val_loss"]) and r16["val_loss"] == pytest.approx(r32["val_loss"], rel=0.1)
    a, b = (dict(t.nets["generator"].named_parameters()) for t in (fp32, bf16))
    assert any(not torch.equal(a[k], b[k]) for k in a)  # the arithmetic really differed
    with pytest.raises(ValueError, match="precision"):
        Trainer(_cfg("generator", tiny_data, tmp_path / "bad", precision="fp8"))


def test_export_labels_category_and_version(tiny_data: Path, tmp_path: Path) -> None:
    for role in ("generator", "detail"):
        Trainer(_cfg(role, tiny_data, tmp_path / role, steps=2)).train()
    export_model(tmp_path / "generator", tmp_path / "detail", tmp_path / "model", category="table", version="1")
    preset, _ = load_checkpoint(tmp_path / "model")
    assert (preset.category, preset.version) == ("table", "1")
