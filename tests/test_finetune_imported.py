"""Fine-tuning an imported NWD model: files saved as the authors' trainer saves them → ``import_nwd`` →
``train generator`` and ``train detail`` started ``--init-from`` that folder on a user's own 256³ set →
``train export`` → a model folder that loads and samples as a served one does.

The files hold a random-init model in the authors' architectures at the test size (``nwd-tiny``), written
by nwd_files.py, whose output layers make sampling give a few blobs rather than a random field's millions
of faces. The data are two analytic boxes (the procedural shapes' exact ``Box``) in the authors' array layout
(their ``{cat}_{clip}_{wavelet}_{level}_{pad}.npy`` files), so no mesh is prepared at 256³.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytestmark = pytest.mark.slow

PRESET = "nwd-tiny"


def _authors_arrays(folder: Path) -> None:
    from wavediff.models.data.shapes.primitives import Box
    from wavediff.models.data.shapes.shape import ProceduralShape
    from wavediff.models.representation.wavelet import coarse_detail

    boxes = [ProceduralShape("box", k, [("body", Box((0.0, 0.0, 0.0), half))])
             for k, half in enumerate([(0.5, 0.7, 0.4), (0.8, 0.3, 0.6)])]
    volumes = torch.stack([torch.from_numpy(b.tsdf(256)) for b in boxes])[:, None]
    coarse, detail = coarse_detail(volumes, 3)
    for suffix, rows in (("", slice(None)), ("_testing", slice(1, 2))):
        np.save(folder / f"03001627_0.1_bior6.8_3_zero{suffix}.npy", coarse[rows, 0].numpy())
        np.save(folder / f"03001627_0.1_bior6.8_2_zero{suffix}.npy", detail[rows, 0].numpy())


def _tensors(module: torch.nn.Module) -> dict[str, torch.Tensor]:
    return {k: v.detach().clone() for k, v in module.state_dict().items()}


def test_an_imported_model_fine_tunes_on_own_data_and_the_result_samples(tmp_path: Path) -> None:
    from nwd_files import write_authors_files

    from wavediff.models.inference.pipeline import Pipeline
    from wavediff.models.nn.checkpoint import load_checkpoint
    from wavediff.models.nn.nwd_import import import_nwd
    from wavediff.models.training.export import export_model
    from wavediff.models.training.trainer import TrainConfig, Trainer

    (tmp_path / "files").mkdir()
    files = write_authors_files(tmp_path / "files", PRESET)
    imported = tmp_path / "nwd-chair"
    import_nwd(files["generator"], files["detail"], imported, preset=PRESET)
    _, start = load_checkpoint(imported)
    data = tmp_path / "Dataset"
    data.mkdir()
    _authors_arrays(data)
    val = data / "03001627_0.1_bior6.8_3_zero_testing.npy"

    runs = {}
    for role, steps in (("generator", 2), ("detail", 1)):
        cfg = TrainConfig(role=role, data=str(data), val_data=str(val), out=str(tmp_path / role), preset=PRESET,
                          batch_size=1, steps=steps, ckpt_every=steps, val_size=1, lr=1e-4, seed=0,
                          init_from=str(imported))
        tr = Trainer(cfg)
        before = _tensors(tr.nets[role])
        imported_weights = _tensors(start[role])
        assert before.keys() == imported_weights.keys()
        for k, v in before.items():  # the run starts from the imported weights, not from a fresh init
            torch.testing.assert_close(v, imported_weights[k].to(v.dtype), rtol=0, atol=0, msg=k)
        result = tr.train()
        assert np.isfinite(result["val_loss"])
        after = _tensors(tr.nets[role])
        assert any(not torch.equal(before[k], after[k]) for k in before), f"{role}: no weight moved"
        runs[role] = tmp_path / role

    model = tmp_path / "fine-tuned"
    export_model(runs["generator"], runs["detail"], model, category="chair", version="ft1")
    pipe = Pipeline.load(model)
    assert pipe.card.preset == PRESET and pipe.card.resolution == 256 and pipe.card.version == "ft1"
    (shape,) = pipe.generate([0], sampler="ddim", steps=2)
    assert len(shape.mesh.faces) > 0 and (np.abs(shape.mesh.vertices) <= 1.0 + 1e-4).all()
