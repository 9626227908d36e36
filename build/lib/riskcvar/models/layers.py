"""Small layers and kernels shared by the backbones, arranged for speed on CPU.

oneDNN (eager PyTorch) and onnxruntime both lay convolutions out in blocks of 8 or 16 output
channels, so a convolution with one or two outputs at the full 400 x 400 grid costs as much as
one with sixteen. Those, and 1x1 convolutions (a plain matrix product over the channels), are
computed here as matrix products instead; both are exactly ``F.conv2d`` up to float rounding.

Where the two runtimes want different arithmetic (in-place strided adds are fast in eager and
become scatter nodes in ONNX), ``torch.onnx.is_in_onnx_export()`` picks the form: the result is
the same, only its arrangement differs.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

#: Below this many output channels a convolution is computed as matrix products (``conv2d``).
FEW_OUTPUTS = 8


def channel_matmul(w: Tensor, x: Tensor) -> Tensor:
    """``w @ x`` for a matrix ``w`` (M, C) and a batch ``x`` (B, C, N) -> (B, M, N), as a
    batched product. Not ``torch.matmul(w, x)``: for a ``w`` that requires grad (a parameter,
    even under ``no_grad``) it folds the batch into a tall (B N, C) x (C, M) product and copies
    the transposed result back, ~10x slower for few channels (11 -> 2 at 400 x 400: 4.4 ms
    against 0.3 ms). ONNX keeps the broadcasting MatMul (its batch axis stays dynamic)."""
    if torch.onnx.is_in_onnx_export():
        return torch.matmul(w.to(x.dtype), x)
    return torch.bmm(w.to(x.dtype).expand(x.shape[0], -1, -1), x)


def pointwise(x: Tensor, weight: Tensor, bias: Tensor | None = None) -> Tensor:
    """``F.conv2d(x, weight, bias)`` for a 1x1 ``weight`` (C_out, C_in, 1, 1), as a matrix
    product over the channels (onnxruntime's 1x1 convolution of 11 -> 2 channels at 400 x 400
    takes ~6x the product's time)."""
    c_out, c_in = weight.shape[:2]
    y = channel_matmul(weight.reshape(c_out, c_in), x.flatten(2))
    if bias is not None:
        y = y + bias.to(y.dtype).view(1, -1, 1)
    return y.unflatten(2, x.shape[2:])


def conv2d(x: Tensor, weight: Tensor) -> Tensor:
    """``F.conv2d(x, weight, padding=k // 2)`` (stride 1, odd square kernel, no bias).

    With fewer than ``FEW_OUTPUTS`` output channels: one matrix product gives every tap's
    contribution at every pixel, ``z[t] = W[:, :, t]^T x`` (k*k*C_out rows), and the output is
    the sum of the k*k maps, each shifted by its tap's offset (the zero padding is the part of
    a shifted map that falls off the grid). 11 -> 2 channels, 3x3 at 400 x 400 on one core:
    ~1.7 ms against oneDNN's ~5 ms."""
    c_out, c_in, k, _ = weight.shape
    if c_out >= FEW_OUTPUTS:
        return F.conv2d(x, weight.to(x.dtype), padding=k // 2)
    if k == 1:
        return pointwise(x, weight)
    w = weight.to(x.dtype).permute(2, 3, 0, 1).reshape(k * k * c_out, c_in)
    if torch.onnx.is_in_onnx_export():
        return _shifted_sum_flat(x, w, k, c_out)
    return _shifted_sum_inplace(x, w, k, c_out)


def _shifted_sum_inplace(x: Tensor, w: Tensor, k: int, c_out: int) -> Tensor:
    """Eager form: the centre tap's map, plus each other tap's map added in place onto the
    part of the grid it reaches."""
    b, _, h, wd = x.shape
    r = k // 2
    z = channel_matmul(w, x.flatten(2)).view(b, k, k, c_out, h, wd)
    out = z[:, r, r].clone()
    for dy in range(-r, r + 1):
        for dx in range(-r, r + 1):
            if dy or dx:
                # out[i, j] += z[dy, dx][i + dy, j + dx] wherever (i + dy, j + dx) is on the grid
                rows, cols = _overlap(dy, h), _overlap(dx, wd)
                out[..., rows[0], cols[0]] += z[:, dy + r, dx + r, :, rows[1], cols[1]]
    return out


def _overlap(d: int, n: int) -> tuple[slice, slice]:
    """(destination, source) index ranges of a shift by ``d`` along an axis of ``n``:
    ``out[i] += z[i + d]`` wherever ``i + d`` is in range."""
    return slice(max(0, -d), n - max(0, d)), slice(max(0, d), n + min(0, d))


def _shifted_sum_flat(x: Tensor, w: Tensor, k: int, c_out: int) -> Tensor:
    """ONNX form (slices and adds, no scatter): on the zero-padded grid flattened row by row,
    a tap's shift is a constant offset, so each tap is one contiguous slice; the columns that
    wrap around are cropped at the end."""
    b, _, h, wd = x.shape
    r = k // 2
    wp = wd + 2 * r
    xp = F.pad(x, (r, r, r, r + 1)).flatten(2)  # one spare row keeps the last slice in range
    z = channel_matmul(w, xp)  # (B, k*k*C_out, (H + 2r + 1) * Wp)
    n = h * wp
    out = None
    for dy in range(k):
        for dx in range(k):
            t, off = (dy * k + dx) * c_out, dy * wp + dx
            part = z[:, t : t + c_out, off : off + n]
            out = part if out is None else out + part
    return out.view(b, c_out, h, wp)[..., :wd]


class PointwiseConv2d(nn.Conv2d):
    """A 1x1 convolution computed as a matrix product over the channels (``pointwise``).

    Same parameters and result as ``nn.Conv2d(c_in, c_out, 1)``; on CPU oneDNN's NCHW 1x1
    kernels are several times slower than the product for few channels at a large grid
    (17 -> 16 channels at 400 x 400: ~5 ms against ~1.8 ms on two cores).
    """

    def __init__(self, in_channels: int, out_channels: int, bias: bool = True) -> None:
        super().__init__(in_channels, out_channels, 1, bias=bias)

    def forward(self, x: Tensor) -> Tensor:
        return pointwise(x, self.weight, self.bias)
