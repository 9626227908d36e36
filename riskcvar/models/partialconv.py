"""Partial convolution (Liu et al. 2018): a convolution that sees only the known pixels.

``x' = W^T (X * M) * sum(1) / sum(M) + b`` where the window holds a known pixel, else 0; the
updated mask is ``sum(M) > 0``. Renormalising by the known share keeps a window's response
independent of how many of its pixels are holes, so unknown cells (zeros in the inputs) do not
blur into the known ones as they would with plain zero-padded convolutions.

Two departures from the reference code, both deliberate:

* The mask is one channel, shared by all input channels, and its arithmetic runs in fp32 with
  autocast disabled: the reference's ``sum(1) / (sum(M) + 1e-8)`` is ``9 / 1e-8`` in an empty
  window, which overflows fp16 and turns into NaN. Here the ratio is computed only where
  ``sum(M) > 0`` and is at most ``k * k``, which fits every float type.
* Nothing is cached: the reference keeps the last mask's ratio when the input size repeats, so
  a new mask of the same size silently reuses the old one.

A single-channel mask may be *fractional*: the share of ``x``'s channels known at each pixel.
This is how the U-Net decoder feeds a concatenation of features with different masks (an
upsampled deep map and a skip connection) through one partial convolution: the exact
multi-channel ``sum(M)`` of Liu et al. is ``C_in`` times the window sum of that share. The
caller then guarantees that the unknown channels of ``x`` are already 0.
"""

from __future__ import annotations

import math
from contextlib import AbstractContextManager, nullcontext

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from riskcvar.models.layers import FEW_OUTPUTS, conv2d


def fp32(like: Tensor) -> AbstractContextManager:
    """Autocast switched off on ``like``'s device (a no-op where autocast does not exist)."""
    kind = like.device.type
    if torch.amp.is_autocast_available(kind):
        return torch.autocast(kind, enabled=False)
    return nullcontext()


def window_sum(mask: Tensor, kernel_size: int, stride: int = 1) -> Tensor:
    """``sum(M)`` over every ``kernel_size`` window ('same' zero padding, which counts as
    unknown), in fp32 whatever the autocast state. Shape (B, 1, H', W') of the convolution's
    output. A box sum, separable: k shifted (strided) row slices, then k column slices; for
    0/1 or integer count masks every sum is exact (and ~8x faster in eager PyTorch than
    ``avg_pool2d`` at 400 x 400)."""
    with fp32(mask):
        m = mask.float()
        if kernel_size == 1:
            return m[..., ::stride, ::stride]
        r = kernel_size // 2
        h_out, w_out = (m.shape[-2] - 1) // stride + 1, (m.shape[-1] - 1) // stride + 1
        p = F.pad(m, (r, r, r, r))
        span = (h_out - 1) * stride + 1
        rows = p[..., 0:span:stride, :]
        for i in range(1, kernel_size):
            rows = rows + p[..., i : i + span : stride, :]
        span = (w_out - 1) * stride + 1
        total = rows[..., 0:span:stride]
        for j in range(1, kernel_size):
            total = total + rows[..., j : j + span : stride]
        return total


def zero_holes(x: Tensor, known: Tensor, inplace: bool = False) -> Tensor:
    """``x`` where the 0/1 map ``known`` is 1, else 0 -- also where a hole holds NaN or inf;
    ``inplace`` overwrites ``x`` (a tensor of the caller's own, saving a 400 x 400 pass).

    A product and a NaN replacement: ``torch.where`` on a broadcast boolean mask is ~8x slower
    (eager and onnxruntime alike: ~4 ms for 11 channels at 400 x 400 on one core). A NaN in a
    known cell reads as 0 (infinities there stay).

    An ONNX graph keeps only the product: its IsNaN + Where form took 2 of the ~12 ms of a
    small U-Net at 400 x 400 in onnxruntime. Its inputs must be finite in the holes, which
    ``riskcvar.models.onnx.run_onnx`` ensures with one cheap check."""
    y = x.mul_(known.to(x.dtype)) if inplace else x * known.to(x.dtype)
    if torch.onnx.is_in_onnx_export():
        return y
    return torch.nan_to_num_(y, nan=0.0, posinf=math.inf, neginf=-math.inf)


#: ``(scale, shift)`` per output channel: an affine map folded into a partial convolution
#: (batch norm in eval mode), applied to the known pixels of its output.
Affine = tuple[Tensor, Tensor]


class PartialConv2d(nn.Module):
    """A partial convolution with 'same' padding (``kernel_size // 2``, odd kernels) and stride.

    ``forward(x, mask) -> (x', mask')`` with ``x`` (B, C_in, H, W), ``mask`` (B, 1, H, W) in
    [0, 1] (1 known, 0 unknown; fractional values as in the module docstring) and ``mask'``
    (B, 1, H', W') in {0, 1}, fp32. ``x'`` is 0 wherever ``mask'`` is 0.
    """

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        kernel_size: int,
        stride: int = 1,
        bias: bool = True,
    ) -> None:
        super().__init__()
        if kernel_size < 1 or kernel_size % 2 == 0:
            raise ValueError(f"PartialConv2d needs an odd kernel_size >= 1, got {kernel_size}")
        if stride < 1:
            raise ValueError(f"PartialConv2d needs stride >= 1, got {stride}")
        self.in_channels, self.out_channels = in_channels, out_channels
        self.kernel_size, self.stride = kernel_size, stride
        self.conv = nn.Conv2d(
            in_channels, out_channels, kernel_size, stride, padding=kernel_size // 2, bias=False
        )
        # The bias is added after the renormalisation (it must not be scaled by sum(1)/sum(M)).
        self.bias = nn.Parameter(torch.zeros(out_channels)) if bias else None

    @property
    def weight(self) -> Tensor:
        return self.conv.weight

    def folded(self, affine: Affine | None = None) -> tuple[Tensor, Tensor | None]:
        """Weight and bias of ``scale * pconv(x) + shift``: the scale goes into the weight (it
        commutes with the renormalisation), ``bias * scale + shift`` is the new bias."""
        weight, bias = self.conv.weight, self.bias
        if affine is None:
            return weight, bias
        scale, shift = affine
        weight = weight * scale.to(weight.dtype).view(-1, 1, 1, 1)
        return weight, shift if bias is None else bias * scale + shift

    def forward(
        self, x: Tensor, mask: Tensor, x_is_masked: bool = False, affine: Affine | None = None
    ) -> tuple[Tensor, Tensor]:
        """``x_is_masked=True`` promises that ``x`` is already 0 wherever ``mask`` is 0 and
        skips one pass over ``x`` (the U-Net uses it for inputs it has zeroed itself).
        ``affine`` gives ``scale * x' + shift`` on the known pixels (0 elsewhere)."""
        _check_mask(x, mask)
        if not x_is_masked:
            with fp32(mask):
                x = zero_holes(x, (mask > 0).float())
        weight, bias = self.folded(affine)
        if self.stride == 1:
            out = conv2d(x, weight)
        else:
            out = F.conv2d(x, weight, None, self.stride, self.kernel_size // 2)
        return self.renormalise(out, mask, bias=bias)

    def renormalise(
        self, out: Tensor, mask: Tensor, full: float = 1.0, bias: Tensor | None = None
    ) -> tuple[Tensor, Tensor]:
        """``W^T (X * M)`` (``out``) -> ``out * sum(1) / sum(M) + b`` where the window holds a
        known pixel, else 0; and the new mask. ``full`` is the value of ``mask`` at a fully
        known pixel (1, or a channel count); ``bias`` replaces the layer's own (``folded``).

        ``out`` is 0 in windows without a known pixel (its input is 0 in its holes), so the
        products by ``ratio`` (0 there) and by the new mask keep it 0 without a select."""
        bias = self.bias if bias is None else bias
        total = window_sum(mask, self.kernel_size, self.stride)
        with fp32(mask):
            known = (total > 0).float()
            # sum(1)/sum(M) = k*k full / total where the window holds a known pixel; at most
            # k*k full / min(mask > 0), which fits every float type.
            ratio = known * (self.kernel_size**2 * full) / total.clamp(min=1e-12)
        out = out * ratio.to(out.dtype)
        if bias is not None:
            out = torch.addcmul(out, bias.to(out.dtype).view(1, -1, 1, 1), known.to(out.dtype))
        return out, known

    def extra_repr(self) -> str:
        return (
            f"{self.in_channels}, {self.out_channels}, kernel_size={self.kernel_size}, "
            f"stride={self.stride}, bias={self.bias is not None}"
        )


def _check_mask(x: Tensor, mask: Tensor) -> None:
    if mask.dim() != 4 or mask.shape[1] != 1:
        raise ValueError(f"partial convolution needs a (B, 1, H, W) mask, got {tuple(mask.shape)}")
    if x.dim() != 4 or x.shape[0] != mask.shape[0] or x.shape[2:] != mask.shape[2:]:
        raise ValueError(
            f"input {tuple(x.shape)} and mask {tuple(mask.shape)} differ in batch or size"
        )


def _fold_matrix(kernel_size: int) -> Tensor:
    """(2, K, k) 0/1 matrix: which full-resolution taps ``t`` of a ``k``-tap kernel read low-
    resolution offset ``o`` (index ``o + K // 2``) for output phase ``a`` after nearest 2x
    upsampling: full-resolution row ``2i + a + t`` is low-resolution row ``i + (a + t) // 2``."""
    r = kernel_size // 2
    half = (r + 1) // 2
    fold = torch.zeros(2, 2 * half + 1, kernel_size)
    for a in (0, 1):
        for t in range(-r, r + 1):
            fold[a, (a + t) // 2 + half, t + r] = 1.0
    return fold


def _transposed_matrix(kernel_size: int) -> Tensor:
    """(k + 1, k) 0/1 matrix: which taps ``t`` of a ``k``-tap kernel (radius r) after nearest 2x
    upsampling fall on tap ``u`` of the equivalent stride-2 transposed convolution (padding
    r): full-resolution row ``Y = 2i - r + u`` reads ``up(d)[Y + t - r]``, low-resolution row
    ``i`` exactly when ``t`` is ``2r - u`` or ``2r - u + 1``."""
    r = kernel_size // 2
    m = torch.zeros(kernel_size + 1, kernel_size)
    for u in range(kernel_size + 1):
        for t in (2 * r - u, 2 * r - u + 1):
            if 0 <= t < kernel_size:
                m[u, t] = 1.0
    return m


class UpConcatPartialConv2d(PartialConv2d):
    """``PartialConv2d(cat(up2(deep), skip))`` (stride 1, nearest 2x upsampling), computed
    without forming the upsampled map or the concatenation.

    A ``k``-tap convolution of a nearest-upsampled map is a stride-2 transposed convolution
    of the low-resolution map with ``k + 1`` taps that are sums of the full kernel's
    (``transposed_weight``; (k + 1)^2 instead of 4 k^2 multiply-adds per low-resolution pixel).
    Equivalently, in each of the four output phases it is a small convolution of the
    low-resolution map: all four phases are one low-resolution convolution with 4x the output
    channels, then a pixel shuffle (``phase_weight``), which oneDNN runs faster for few output
    channels. The parameters are the plain layer's (one weight over the concatenated
    channels), so the model is the U-Net of Liu et al.; only the arithmetic is arranged so
    that no full-resolution tensor with ``C_up + C_skip`` channels exists (on two CPU cores
    that saved ~12 ms of the 400 x 400 forward pass).

    ``forward(deep, deep_mask, skip, skip_mask)``: ``deep`` (B, C_up, h, w), ``skip``
    (B, C_skip, 2h, 2w), each 0 wherever its mask is 0 (the caller guarantees it). The mask of
    the concatenation is the share ``(C_up up2(m_deep) + C_skip m_skip) / (C_up + C_skip)``.
    """

    def __init__(
        self,
        deep_channels: int,
        skip_channels: int,
        out_channels: int,
        kernel_size: int,
        bias: bool = True,
    ) -> None:
        super().__init__(deep_channels + skip_channels, out_channels, kernel_size, 1, bias)
        self.deep_channels, self.skip_channels = deep_channels, skip_channels
        self.register_buffer("fold", _fold_matrix(kernel_size), persistent=False)
        self.register_buffer("taps_t", _transposed_matrix(kernel_size), persistent=False)

    def transposed_weight(self, weight: Tensor) -> Tensor:
        """The stride-2 transposed convolution's weight (C_up, C_out, k + 1, k + 1), padding
        ``k // 2``, of ``weight`` (the layer's, batch norm folded in or not)."""
        w = weight[:, : self.deep_channels]
        m = self.taps_t.to(w.dtype)
        return torch.einsum("ut,vs,octs->couv", m, m, w)

    def phase_weight(self, weight: Tensor) -> Tensor:
        """The low-resolution weight (4 C_out, C_up, K, K), in pixel-shuffle channel order, of
        ``weight`` (the layer's, batch norm folded in or not)."""
        w = weight[:, : self.deep_channels]
        f = self.fold.to(w.dtype)
        w = torch.einsum("ayt,bxs,octs->oabcyx", f, f, w)
        k_low = f.shape[1]
        return w.reshape(4 * self.out_channels, self.deep_channels, k_low, k_low)

    def forward(  # type: ignore[override]
        self,
        deep: Tensor,
        deep_mask: Tensor,
        skip: Tensor,
        skip_mask: Tensor,
        affine: Affine | None = None,
    ) -> tuple[Tensor, Tensor]:
        _check_mask(deep, deep_mask)
        _check_mask(skip, skip_mask)
        if skip.shape[-2:] != (2 * deep.shape[-2], 2 * deep.shape[-1]):
            raise ValueError(
                f"skip {tuple(skip.shape)} must be twice the size of deep {tuple(deep.shape)}"
            )
        with fp32(deep_mask):
            # known channels per pixel of the concatenation: integer counts, exact box sums
            up_mask = F.interpolate(deep_mask.float(), scale_factor=2.0, mode="nearest")
            count = self.deep_channels * up_mask + self.skip_channels * skip_mask.float()
        weight, bias = self.folded(affine)
        out = conv2d(skip, weight[:, self.deep_channels :])
        # onnxruntime: the transposed convolution beats the alternatives everywhere; oneDNN:
        # for k = 1 the upsampled 1x1 product, for few outputs the phase convolution
        if torch.onnx.is_in_onnx_export() or (
            self.kernel_size > 1 and self.out_channels >= FEW_OUTPUTS
        ):
            up = F.conv_transpose2d(deep, self.transposed_weight(weight), stride=2,
                                    padding=self.kernel_size // 2)  # fmt: skip
            out = out + up.to(out.dtype)
        elif self.kernel_size == 1:  # the four phases are one: a 1x1 convolution, upsampled
            out = add_upsampled(out, conv2d(deep, weight[:, : self.deep_channels]))
        else:
            w = self.phase_weight(weight)
            out = add_pixel_shuffled(out, F.conv2d(deep, w, padding=w.shape[-1] // 2))
        return self.renormalise(out, count, self.deep_channels + self.skip_channels, bias)


def add_upsampled(x: Tensor, low: Tensor) -> Tensor:
    """``x + up2(low)`` (nearest; x (B, C, 2h, 2w), low (B, C, h, w))."""
    return x + F.interpolate(low, scale_factor=2.0, mode="nearest").to(x.dtype)


def add_pixel_shuffled(x: Tensor, phases: Tensor) -> Tensor:
    """``x + pixel_shuffle(phases, 2)`` (x (B, C, 2h, 2w), phases (B, 4C, h, w)); in eager
    PyTorch in one pass: the shuffle is a permuted view of ``phases`` read by the addition."""
    if torch.onnx.is_in_onnx_export():  # onnxruntime's DepthToSpace beats its 6-D Transpose
        return x + F.pixel_shuffle(phases, 2).to(x.dtype)
    b, c, h2, w2 = x.shape
    h, w = h2 // 2, w2 // 2
    shuffled = phases.reshape(b, c, 2, 2, h, w).permute(0, 1, 4, 2, 5, 3)
    return (x.reshape(b, c, h, 2, w, 2) + shuffled.to(x.dtype)).reshape(b, c, h2, w2)
