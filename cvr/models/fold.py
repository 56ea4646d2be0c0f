"""Networks rewritten for inference: a nearest 2x upsampling followed by a 3x3 convolution
becomes one 2x2 convolution at the low resolution (its four output phases).

Nearest upsampling repeats each pixel 2 x 2 times, so each of the four phases (a, b) of
the 3x3 convolution's output, y[2i + a, 2j + b], reads only a 2x2 window of the low-resolution
input: row i-1 or i+1 gets one kernel row, row i the sum of the other two (and so for
columns). The four phases' 2x2 kernels, stacked, are one convolution of 4 x Cout outputs
over the low-resolution input (padding 1), whose outputs are then interleaved. Same
function, to float rounding: 4 x 2 x 2 = 16 taps for each low-resolution pixel instead of
the 4 x 3 x 3 = 36 that its four upsampled pixels cost, and no upsampled copy of the input.
Each convolution also takes the ReLU after it into oneDNN's kernel on a CPU. The Table-1
decoder (``jain2017``) does 24 % fewer multiply-adds a voxel on 64 x 64 slices (27 % on
large ones) and no upsampling at all; see bench/decode_speed.py.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

#: for phase a, which of the 3x3 kernel's rows (d = -1, 0, 1) fall on each row of the 2x2 window
_PHASE_ROWS = torch.tensor([[[1.0, 0.0, 0.0], [0.0, 1.0, 1.0]], [[1.0, 1.0, 0.0], [0.0, 0.0, 1.0]]])


def _fused_available() -> bool:
    """Whether this torch has oneDNN's convolution with a fused activation (what torch.compile's CPU backend calls)."""
    try:
        return hasattr(torch.ops.mkldnn, "_convolution_pointwise") and torch.backends.mkldnn.is_available()
    except (AttributeError, RuntimeError):
        return False


_FUSED = _fused_available()


def _activation(m: nn.Module) -> tuple[str, list[float]] | None:
    """The activation module ``m`` as oneDNN names it, with its scalars; None if it is none of those."""
    if isinstance(m, nn.ReLU):
        return "relu", []
    if isinstance(m, nn.LeakyReLU):
        return "leaky_relu", [float(m.negative_slope)]
    return None


class _Conv(nn.Module):
    """A 2D or 3D convolution (stride 1), optionally with a ReLU or leaky ReLU fused in, that
    computes in autocast's dtype as ``nn.Conv2d`` does under autocast (its weights cast once,
    not at every call), channels-last."""

    def __init__(self, weight: torch.Tensor, bias: torch.Tensor, padding: int,
                 activation: tuple[str, list[float]] | None = None):  # fmt: skip
        super().__init__()
        self.register_buffer("weight", weight.detach().float().contiguous())
        self.register_buffer("bias", bias.detach().float().contiguous())
        self.padding, self.dims = padding, weight.ndim - 2
        self.activation = activation or ("none", [])
        self.format = torch.channels_last if self.dims == 2 else torch.channels_last_3d
        self._cast: dict = {}

    def _weights(self, dtype: torch.dtype, device: torch.device):
        key = (dtype, device, self.weight.data_ptr())
        if key not in self._cast:  # (a new device or dtype, or weights loaded since)
            self._cast = {key: (self.weight.to(device, dtype).contiguous(memory_format=self.format),
                                self.bias.to(device, dtype))}  # fmt: skip
        return self._cast[key]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        dtype = x.dtype
        if torch.is_autocast_enabled(x.device.type):
            dtype = torch.get_autocast_dtype(x.device.type)
        if not dtype.is_floating_point:
            dtype = torch.float32
        x = x.to(dtype)
        w, b = self._weights(dtype, x.device)
        name, scalars = self.activation
        if _FUSED and x.device.type == "cpu" and dtype in (torch.float32, torch.bfloat16):
            ones = [1] * self.dims
            return torch.ops.mkldnn._convolution_pointwise(x, w, b, [self.padding] * self.dims, ones, ones, 1,
                                                           name, scalars, "")  # fmt: skip
        conv = F.conv2d if self.dims == 2 else F.conv3d
        with torch.autocast(x.device.type, enabled=False):
            y = conv(x, w, b, padding=self.padding)
        if name == "relu":
            return y.relu_()
        return F.leaky_relu_(y, scalars[0]) if name == "leaky_relu" else y


class Conv(_Conv):
    """``Conv2d`` or ``Conv3d`` (k^d, stride 1, padding p), then ``activation`` where given."""

    def __init__(self, conv: nn.Conv2d | nn.Conv3d, activation: tuple[str, list[float]] | None = None):
        bias = conv.bias if conv.bias is not None else torch.zeros(conv.out_channels)
        super().__init__(conv.weight, bias, conv.padding[0], activation)


class UpsampleConv(_Conv):
    """``Conv2d(3x3, padding 1)(Upsample(2, nearest)(x))`` (then ``activation`` where given),
    computed at x's resolution."""

    def __init__(self, conv: nn.Conv2d, activation: tuple[str, list[float]] | None = None):
        w = conv.weight.detach().float()  # (O, I, 3, 3)
        # K[a, b] = A_a W A_b^T for every (o, i): the 2x2 kernel of output phase (a, b)
        k = torch.einsum("ark,oikl,bsl->aboirs", _PHASE_ROWS, w, _PHASE_ROWS)
        bias = conv.bias.detach().float() if conv.bias is not None else torch.zeros(w.shape[0])
        super().__init__(k.reshape(4 * w.shape[0], w.shape[1], 2, 2), bias.repeat(4), 1, activation)
        self.out_channels = w.shape[0]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        n, _, h, w = x.shape
        c = self.out_channels
        phases = super().forward(x)  # (N, 4 C, h + 1, w + 1)
        out = torch.empty((n, c, 2 * h, 2 * w), dtype=phases.dtype, device=phases.device,
                          memory_format=torch.channels_last)  # fmt: skip
        for a in (0, 1):
            for b in (0, 1):
                out[:, :, a::2, b::2] = phases[:, (2 * a + b) * c : (2 * a + b + 1) * c, a : a + h, b : b + w]
        return out


def _is_nearest_2x(m: nn.Module) -> bool:
    return (isinstance(m, nn.Upsample) and m.mode == "nearest" and m.size is None
            and m.scale_factor in (2, 2.0, (2, 2), (2.0, 2.0)))  # fmt: skip


def _is_plain(m: nn.Module, kernel: int | None = None) -> bool:
    """A convolution :class:`_Conv` computes: stride 1, equal kernel sides and paddings, no groups."""
    if not isinstance(m, (nn.Conv2d, nn.Conv3d)):
        return False
    ones = (1,) * (m.weight.ndim - 2)
    return (len(set(m.kernel_size)) == 1 and m.stride == ones and m.dilation == ones and m.groups == 1
            and not isinstance(m.padding, str) and len(set(m.padding)) == 1 and m.padding_mode == "zeros"
            and kernel in (None, m.kernel_size[0]) and (kernel is None or isinstance(m, nn.Conv2d)))  # fmt: skip


def for_inference(net: nn.Module) -> nn.Module:
    """``net`` rewritten for inference, the same function to float rounding: in a Sequential,
    each (nearest 2x Upsample, 3x3 Conv2d) pair becomes one :class:`UpsampleConv`, and each
    plain 2D or 3D convolution takes the ReLU or leaky ReLU after it into itself (fused in
    oneDNN on a CPU). Any other network is returned as it is. The weights are copied: the
    result is for inference, not for training."""
    if not isinstance(net, nn.Sequential):
        return net
    mods, out, i = list(net), [], 0
    while i < len(mods):
        if i + 1 < len(mods) and _is_nearest_2x(mods[i]) and _is_plain(mods[i + 1], 3):
            make, conv, i = UpsampleConv, mods[i + 1], i + 2
        elif _is_plain(mods[i]):
            make, conv, i = Conv, mods[i], i + 1
        else:
            out.append(mods[i])
            i += 1
            continue
        activation = _activation(mods[i]) if i < len(mods) else None
        out.append(make(conv, activation))
        i += int(activation is not None)
    return nn.Sequential(*out).to(next(net.parameters()).device).eval()


def multiply_adds(net: nn.Module, x: torch.Tensor) -> int:
    """The multiply-adds of the convolutions of ``net`` on input ``x`` (stride 1, as cvr's are)."""
    total = 0

    def count(m, inputs, _):
        nonlocal total
        o, i, k = m.weight.shape[:3]
        p = m.padding if isinstance(m.padding, int) else m.padding[0]
        outputs = math.prod(n + 2 * p - k + 1 for n in inputs[0].shape[2:])
        total += inputs[0].shape[0] * o * outputs * i * k ** (m.weight.ndim - 2)

    hooks = [m.register_forward_hook(count) for m in net.modules() if isinstance(m, (nn.Conv2d, nn.Conv3d, _Conv))]
    try:
        with torch.inference_mode():
            net(x)
    finally:
        for h in hooks:
            h.remove()
    return total
