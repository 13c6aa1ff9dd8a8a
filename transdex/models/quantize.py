"""Opt-in int8 inference: dynamic quantisation of a policy's linear layers and UNet convolutions (CPU).

At batch 1 the hand UNet's denoising steps read their weights far more than they compute on them
(docs/policies.md, "Latency"), so int8 weights (a quarter of the bytes) pay where fp32 is memory-bound.
Weights are quantised once, per output channel (symmetric, 8 bits); activations per call, per tensor
(fbgemm's dynamic quantisation: the ``torch.ops.quantized.linear_dynamic`` kernel, whose 7-bit activation
range avoids the AVX2 int16 accumulation overflow). Layers reading raw coordinates or few features
(``in_features < MIN_IN_FEATURES``: the point encoders' first layers on xyz) stay fp32, as do norms,
attention products and the UNet's strided down- and up-sampling convolutions.

torch marks its quantized tensor types deprecated (2.13); the kernels are the ones torch's own
``quantize_dynamic`` uses. How far the actions move from fp32: docs/policies.md, "int8".
"""

from __future__ import annotations

import copy
import warnings

import torch
from torch import nn

from transdex.models.unet1d import TemporalConv, temporal_columns

MIN_IN_FEATURES = 16  # narrower inputs (xyz, xyz + rgb) keep fp32: 7 bits over a cloud's extent are ~1 cm


def _packed(weight: torch.Tensor, bias: torch.Tensor | None) -> torch.Tensor:
    """(out, in) fp32 weight -> fbgemm's prepacked int8 weight, one scale per output channel."""
    weight = weight.detach().float().contiguous()
    scale = (weight.abs().amax(dim=1) / 127.0).clamp_min(1e-12).double()
    zero = torch.zeros(weight.shape[0], dtype=torch.long)
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*quantize_per_tensor, torch.quantize_per_channel.*")
        qweight = torch.quantize_per_channel(weight, scale, zero, 0, torch.qint8)
    return torch.ops.quantized.linear_prepack(qweight, None if bias is None else bias.detach().float())


def _linear(x: torch.Tensor, packed: torch.Tensor) -> torch.Tensor:
    return torch.ops.quantized.linear_dynamic(x, packed, True)  # reduce_range: fbgemm's 7-bit activations


class Int8Linear(nn.Module):
    """``nn.Linear`` with int8 weights (inference only)."""

    def __init__(self, linear: nn.Linear):
        super().__init__()
        self.in_features, self.out_features = linear.in_features, linear.out_features
        self.packed = _packed(linear.weight, linear.bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return _linear(x, self.packed)


class Int8TemporalConv(nn.Module):
    """``TemporalConv`` with int8 weights: one packed matrix per reach of taps the sequence length uses."""

    def __init__(self, conv: TemporalConv):
        super().__init__()
        self.kernel_size = conv.kernel_size
        pad = conv.kernel_size // 2
        self.packed = [
            _packed(conv.weight[:, pad - reach : pad + reach + 1].flatten(1), conv.bias)
            for reach in range(pad + 1)
        ]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        B, _, T = x.shape
        cols, reach = temporal_columns(x, self.kernel_size)
        return _linear(cols, self.packed[reach]).reshape(B, T, -1).transpose(1, 2)  # (B, C_out, T)


def quantize_int8(model: nn.Module) -> nn.Module:
    """A copy of ``model`` (on the CPU, eval mode) with its linear layers and UNet convolutions in int8."""
    if "x86" in torch.backends.quantized.supported_engines:
        torch.backends.quantized.engine = "x86"
    quantized = copy.deepcopy(model).cpu().eval()
    for parent in list(quantized.modules()):
        for name, child in parent.named_children():
            if isinstance(child, TemporalConv):
                setattr(parent, name, Int8TemporalConv(child))
            elif isinstance(child, nn.Linear) and child.in_features >= MIN_IN_FEATURES:
                setattr(parent, name, Int8Linear(child))
    return quantized
