"""ONNX export of the detail predictor (dynamic batch axis) and an onnxruntime session for it.

Both take the network and its input size, not a pipeline: the pipeline builds its session from here.
"""

from __future__ import annotations

import copy
import hashlib
import tempfile
from pathlib import Path

import torch
from torch import nn

INPUT, OUTPUT = "coarse_up", "detail"


def export_detail_onnx(net: nn.Module, detail_size: int, out: Path | str, opset: int = 17) -> Path:
    """Write the detail predictor as ONNX; input (B,1,D,D,D) = coarse upsampled to the detail size.

    A float32 CPU copy is exported, so the served network keeps its device and dtype."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    cpu_net = copy.deepcopy(net).float().cpu().eval()
    d = detail_size
    dummy = torch.zeros(1, 1, d, d, d)
    torch.onnx.export(cpu_net, (dummy,), str(out), input_names=[INPUT], output_names=[OUTPUT],
                      dynamic_axes={INPUT: {0: "batch"}, OUTPUT: {0: "batch"}}, opset_version=opset,
                      dynamo=False)
    return out


def detail_session(net: nn.Module, detail_size: int, model_dir: Path | None = None,
                   path: Path | str | None = None):
    """onnxruntime session for a detail predictor, exporting (and caching) it if needed.

    A ``detail.onnx`` in ``model_dir`` (the checkpoint folder) is used when present; otherwise the
    export is cached under the temp folder, keyed by a hash of the weights.
    """
    import onnxruntime as ort

    if path is None and model_dir is not None and (model_dir / "detail.onnx").is_file():
        path = model_dir / "detail.onnx"
    if path is None:
        h = hashlib.sha256()
        for v in net.state_dict().values():
            h.update(v.detach().cpu().numpy().tobytes())
        path = Path(tempfile.gettempdir()) / "wavediff-onnx" / f"detail-{h.hexdigest()[:16]}.onnx"
        if not path.is_file():
            export_detail_onnx(net, detail_size, path)
    opts = ort.SessionOptions()
    opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    return ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
