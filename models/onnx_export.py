"""ONNX export of the detail predictor (dynamic batch axis) and an onnxruntime session for it."""

from __future__ import annotations

import hashlib
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING

import torch

if TYPE_CHECKING:
    from models.pipeline import Pipeline

INPUT, OUTPUT = "coarse_up", "detail"


def export_detail_onnx(pipe: Pipeline, out: Path | str, opset: int = 17) -> Path:
    """Write the detail predictor as ONNX; input (B,1,D,D,D) = coarse upsampled to the detail size."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    net = pipe.nets["detail"].float().cpu().eval()
    d = pipe.preset.detail_size
    dummy = torch.zeros(1, 1, d, d, d)
    torch.onnx.export(net, (dummy,), str(out), input_names=[INPUT], output_names=[OUTPUT],
                      dynamic_axes={INPUT: {0: "batch"}, OUTPUT: {0: "batch"}}, opset_version=opset,
                      dynamo=False)
    return out


def detail_session(pipe: Pipeline, path: Path | str | None = None):
    """onnxruntime session for the pipeline's detail predictor, exporting (and caching) if needed.

    A ``detail.onnx`` beside the checkpoint is used when present; otherwise the export is cached
    under the temp folder, keyed by a hash of the weights.
    """
    import onnxruntime as ort

    if path is None and pipe.source is not None and (pipe.source / "detail.onnx").is_file():
        path = pipe.source / "detail.onnx"
    if path is None:
        h = hashlib.sha256()
        for v in pipe.nets["detail"].state_dict().values():
            h.update(v.detach().cpu().numpy().tobytes())
        path = Path(tempfile.gettempdir()) / "wavediff-onnx" / f"detail-{h.hexdigest()[:16]}.onnx"
        if not path.is_file():
            export_detail_onnx(pipe, path)
    opts = ort.SessionOptions()
    opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    return ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
