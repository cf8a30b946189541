"""layers.Conv3d: the numbers of nn.Conv3d, oneDNN's kernel for one-shape fp32 inputs, autocast untouched."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from wavediff.models.nn.layers import Conv3d

pytestmark = pytest.mark.skipif(not torch.backends.mkldnn.is_available(), reason="this torch has no oneDNN")


def _pair(**kw: object) -> tuple[nn.Conv3d, Conv3d]:
    torch.manual_seed(0)
    ref = nn.Conv3d(**kw)  # type: ignore[arg-type]
    ours = Conv3d(**kw)  # type: ignore[arg-type]
    ours.load_state_dict(ref.state_dict())
    return ref, ours


def _kernels(fn: object) -> set[str]:
    with torch.profiler.profile() as prof:
        fn()  # type: ignore[operator]
    return {e.key for e in prof.key_averages()}


@pytest.mark.parametrize("kw", [dict(in_channels=8, out_channels=8, kernel_size=3, padding=1),
                                dict(in_channels=8, out_channels=16, kernel_size=1),
                                dict(in_channels=8, out_channels=8, kernel_size=3, stride=2, padding=1),
                                dict(in_channels=8, out_channels=4, kernel_size=4, stride=2, padding=1, bias=False)])
def test_same_outputs_and_gradients_as_nn_conv3d(kw: dict) -> None:
    ref, ours = _pair(**kw)
    x = torch.randn(1, 8, 9, 10, 11, requires_grad=True)
    y_ref, y = ref(x), ours(x)
    assert y.shape == y_ref.shape
    torch.testing.assert_close(y, y_ref, rtol=1e-4, atol=1e-5)
    g_ref = torch.autograd.grad(y_ref.square().sum(), [x, ref.weight])
    g = torch.autograd.grad(y.square().sum(), [x, ours.weight])
    for a, b in zip(g, g_ref, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-4)


def test_a_one_shape_fp32_input_takes_onednn_where_pytorch_falls_back() -> None:
    ref, ours = _pair(in_channels=16, out_channels=16, kernel_size=3, padding=1)
    x = torch.randn(1, 16, 12, 12, 12)  # N·C·D·H = 2304 <= 20480: PyTorch's own choice is slow_conv3d
    with torch.no_grad():
        assert "aten::slow_conv3d_forward" in _kernels(lambda: ref(x))
        kernels = _kernels(lambda: ours(x))
    assert "aten::mkldnn_convolution" in kernels and "aten::slow_conv3d_forward" not in kernels


def test_autocast_keeps_its_bfloat16_cast() -> None:
    _, ours = _pair(in_channels=4, out_channels=4, kernel_size=3, padding=1)
    with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16):
        assert ours(torch.randn(1, 4, 6, 6, 6)).dtype == torch.bfloat16
