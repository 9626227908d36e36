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

from contextlib import AbstractContextManager, nullcontext

import torch
import torch.nn.functional as F
from torch import Tensor, nn


def fp32(like: Tensor) -> AbstractContextManager:
    """Autocast switched off on ``like``'s device (a no-op where autocast does not exist)."""
    kind = like.device.type
    if torch.amp.is_autocast_available(kind):
        return torch.autocast(kind, enabled=False)
    return nullcontext()


def window_coverage(mask: Tensor, kernel_size: int, stride: int = 1) -> Tensor:
    """``sum(M) / sum(1)`` over every ``kernel_size`` window (zero padding counts as unknown),
    in fp32 whatever the autocast state. Shape (B, 1, H', W') of the convolution's output."""
    with fp32(mask):
        return F.avg_pool2d(
            mask.float(), kernel_size, stride, padding=kernel_size // 2, count_include_pad=True
        )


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

    def forward(self, x: Tensor, mask: Tensor, x_is_masked: bool = False) -> tuple[Tensor, Tensor]:
        """``x_is_masked=True`` promises that ``x`` is already 0 wherever ``mask`` is 0 and
        skips one pass over ``x`` (the U-Net uses it for inputs it has zeroed itself)."""
        _check_mask(x, mask)
        if not x_is_masked:
            x = torch.where(mask > 0, x, torch.zeros((), dtype=x.dtype, device=x.device))
        return self.renormalise(self.conv(x), mask)

    def renormalise(self, out: Tensor, mask: Tensor) -> tuple[Tensor, Tensor]:
        """``W^T (X * M)`` (``out``) -> ``out * sum(1) / sum(M) + b`` where the window holds a
        known pixel, else 0; and the new mask."""
        coverage = window_coverage(mask, self.kernel_size, self.stride)
        known = coverage > 0
        with fp32(mask):
            # sum(1)/sum(M) = 1/coverage where the window holds a known pixel; at most k*k.
            ratio = torch.where(known, 1.0 / coverage.clamp(min=1e-12), torch.zeros_like(coverage))
        out = out * ratio.to(out.dtype)
        if self.bias is not None:
            out = out + self.bias.to(out.dtype).view(1, -1, 1, 1)
        out = torch.where(known, out, torch.zeros((), dtype=out.dtype, device=out.device))
        return out, known.float()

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


class UpConcatPartialConv2d(PartialConv2d):
    """``PartialConv2d(cat(up2(deep), skip))`` (stride 1, nearest 2x upsampling), computed
    without forming the upsampled map or the concatenation.

    A ``k``-tap convolution of a nearest-upsampled map equals, in each of the four output
    phases, a small convolution of the low-resolution map whose taps are sums of the full
    kernel's; all four phases are one low-resolution convolution with 4x the output channels,
    then a pixel shuffle. The parameters are the plain layer's (one weight over the
    concatenated channels), so the model is the U-Net of Liu et al.; only the arithmetic is
    arranged so that no full-resolution tensor with ``C_up + C_skip`` channels exists (on two
    CPU cores that saved ~12 ms of the 400 x 400 forward pass).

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

    def phase_weight(self) -> Tensor:
        """The low-resolution weight (4 C_out, C_up, K, K), in pixel-shuffle channel order."""
        w = self.conv.weight[:, : self.deep_channels]
        f = self.fold.to(w.dtype)
        w = torch.einsum("ayt,bxs,octs->oabcyx", f, f, w)
        k_low = f.shape[1]
        return w.reshape(4 * self.out_channels, self.deep_channels, k_low, k_low)

    def forward(  # type: ignore[override]
        self, deep: Tensor, deep_mask: Tensor, skip: Tensor, skip_mask: Tensor
    ) -> tuple[Tensor, Tensor]:
        _check_mask(deep, deep_mask)
        _check_mask(skip, skip_mask)
        if skip.shape[-2:] != (2 * deep.shape[-2], 2 * deep.shape[-1]):
            raise ValueError(
                f"skip {tuple(skip.shape)} must be twice the size of deep {tuple(deep.shape)}"
            )
        with fp32(deep_mask):
            up_mask = F.interpolate(deep_mask.float(), scale_factor=2.0, mode="nearest")
            share = (self.deep_channels * up_mask + self.skip_channels * skip_mask.float()) / (
                self.deep_channels + self.skip_channels
            )
        w = self.phase_weight()
        up = F.pixel_shuffle(F.conv2d(deep, w, padding=w.shape[-1] // 2), 2)
        w_skip = self.conv.weight[:, self.deep_channels :]
        out = up + F.conv2d(skip, w_skip, padding=self.kernel_size // 2).to(up.dtype)
        return self.renormalise(out, share)
