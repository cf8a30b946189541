"""Layers shared by the networks.

:class:`Conv3d` is ``torch.nn.Conv3d`` with the same parameters and state-dict keys, except that on the CPU
in fp32 it always takes oneDNN's kernel. PyTorch 2.13 sends a float 3-D convolution to oneDNN only when
``N·C·D·H > 20480`` (a size test written for 2-D inputs, ``N·C·H·W``) or the batch is larger than one;
otherwise it falls back to ``slow_conv3d`` (im2col + GEMM). A one-shape job (an invert, batch 1) on a 16- or
64-channel 28³ volume is that case, and there the fallback is several times slower
(``benchmarks/bench_conv3d.py``: 3.2× for the chair generator's forward, 3.6× for its detail predictor's,
the same outputs to 2e-6). 1×1 convolutions keep PyTorch's choice, the faster one there. So do bfloat16 and
CUDA, which already get their fast kernels; anything inside autocast (whose casts apply to ``F.conv3d``,
not to the oneDNN call); and an ONNX export or a compiled graph, which need the standard operator.
"""

from __future__ import annotations

import torch
from torch import nn

_HAS_ONEDNN = torch.backends.mkldnn.is_available()  # a property of this torch build: read once


def _onednn_applies(x: torch.Tensor) -> bool:
    return (x.device.type == "cpu" and x.dtype == torch.float32 and _HAS_ONEDNN
            and torch.backends.mkldnn.enabled and not torch.is_autocast_enabled("cpu")
            and not torch.compiler.is_compiling() and not torch.onnx.is_in_onnx_export()
            and not torch.jit.is_tracing())


class Conv3d(nn.Conv3d):
    """A drop-in ``nn.Conv3d`` that runs oneDNN for float CPU inputs of any size (see the module docstring);
    gradients flow as through ``nn.Conv3d``."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if (self.padding_mode == "zeros" and isinstance(self.padding, tuple) and self.kernel_size != (1, 1, 1)
                and _onednn_applies(x)):
            return torch.mkldnn_convolution(x, self.weight, self.bias, self.padding, self.stride, self.dilation,
                                            self.groups)
        return super().forward(x)
