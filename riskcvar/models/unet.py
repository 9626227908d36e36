"""The PartialConv U-Net (Liu et al. 2018) on the BEV features, the paper's main network.

Encoder: ``depth`` stride-2 partial convolutions (the paper's 7, 5, 5, 3, ... kernels), batch
norm except on the first, ReLU. Decoder: at each level, nearest upsampling of the deeper map
and of its mask, concatenation with the encoder's skip features (the input itself at the last
level), a partial convolution, batch norm and LeakyReLU(0.2) except on the last, which gives
the head's raw channels at the full grid.

The concatenated maps carry different masks; they go through one partial convolution with the
*fractional* single-channel mask ``(C_up m_up + C_skip m_skip) / (C_up + C_skip)`` (see
``riskcvar.models.partialconv``), which is exactly Liu et al.'s multi-channel ``sum(M)`` and
needs every map to be 0 in its own holes: blocks zero their outputs there after batch norm.

Any grid size works: inputs are padded (mask 0) at the bottom / right to a multiple of
``2^depth`` and the output is cropped back; nothing is resampled.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from riskcvar.channels import N_FEATURES, n_inputs
from riskcvar.models.init import xavier_init
from riskcvar.models.inputs import FeatureNorm, InputNormConfig
from riskcvar.models.partialconv import PartialConv2d, UpConcatPartialConv2d, zero_holes


@dataclass
class PConvUNetConfig:
    """Sizes of the U-Net. ``widths`` and ``kernels`` give the encoder level by level; lists
    shorter than ``depth`` repeat their last value (Liu et al.: widths 64, 128, 256, 512, 512,
    ...; kernels 7, 5, 5, 3, 3, ...). The decoder mirrors the widths."""

    depth: int = 5
    widths: list[int] = field(default_factory=lambda: [16, 32, 64, 96, 128])
    kernels: list[int] = field(default_factory=lambda: [7, 5, 5, 3])
    decoder_kernel: int = 3
    #: kernel of the last, full-resolution decoder layer (the most expensive per channel).
    final_kernel: int = 3
    batch_norm: bool = True
    #: per-level decoder kernels, level 1 (half resolution) first, a shorter list repeating its
    #: last value -- e.g. ``[1, 3]``: a 1x1 decoder at half resolution, where a 3x3 one costs
    #: the most, 3x3 below it. ``null``: ``decoder_kernel`` on every level.
    decoder_kernels: list[int] | None = None
    #: 1: the last layer works at the full grid, on the input itself as its skip. 2: it works at
    #: half resolution (skip: the first encoder level) and its output is upsampled (nearest) to
    #: the grid -- no full-resolution layer but the first convolution; costs are then constant
    #: on 2x2 cells (0.2 m on the paper's 0.1 m grid). Needs depth >= 2.
    output_stride: int = 1

    def __post_init__(self) -> None:
        if self.depth < 1:
            raise ValueError(f"pconv_unet: depth must be >= 1, got {self.depth}")
        for name in ("widths", "kernels"):
            values = list(getattr(self, name))
            if not values or len(values) > self.depth or min(values) < 1:
                raise ValueError(
                    f"pconv_unet: {name} needs 1..depth={self.depth} positive values, got {values}"
                )
        if self.output_stride not in (1, 2) or (self.output_stride == 2 and self.depth < 2):
            raise ValueError(
                f"pconv_unet: output_stride must be 1 or 2 (2 needs depth >= 2), got "
                f"{self.output_stride} with depth {self.depth}"
            )
        if self.decoder_kernels is not None:
            values = list(self.decoder_kernels)
            if not values or len(values) > max(self.depth - 1, 1) or min(values) < 1:
                raise ValueError(
                    f"pconv_unet: decoder_kernels needs 1..depth-1={self.depth - 1} positive "
                    f"values (or null), got {values}"
                )

    def level_widths(self) -> list[int]:
        return _extend(self.widths, self.depth)

    def level_kernels(self) -> list[int]:
        return _extend(self.kernels, self.depth)

    def decoder_level_kernels(self) -> list[int]:
        """Kernel of the decoder at each level 0..depth-1; the last layer (level
        ``output_stride - 1``) has ``final_kernel``, and with ``output_stride`` 2 level 0 has no
        layer (its entry is unused)."""
        inner = self.decoder_kernels or [self.decoder_kernel]
        kernels = [self.final_kernel, *_extend(inner, self.depth - 1)[: self.depth - 1]]
        kernels[self.output_stride - 1] = self.final_kernel
        return kernels


def _extend(values: list[int], n: int) -> list[int]:
    values = list(values)
    return values + [values[-1]] * (n - len(values))


class _PConvBlock(nn.Module):
    """Partial convolution, then (optional) batch norm and activation; the output stays 0
    wherever the new mask is 0 (batch norm's shift would otherwise leak into the holes).

    In eval mode batch norm is an affine map per channel and is folded into the partial
    convolution (``PartialConv2d.folded``): its output is then already 0 in the holes, and the
    activations (ReLU, LeakyReLU) keep 0 at 0, so no pass of its own is left."""

    def __init__(
        self,
        conv: PartialConv2d | UpConcatPartialConv2d,
        batch_norm: bool,
        activation: nn.Module | None,
    ) -> None:
        super().__init__()
        self.pconv = conv
        self.bn = nn.BatchNorm2d(conv.out_channels) if batch_norm else None
        self.act = activation

    def forward(self, *inputs: Tensor | bool) -> tuple[Tensor, Tensor]:
        bn = self.bn
        if bn is not None and not bn.training and bn.running_var is not None:
            h, mask = self.pconv(*inputs, affine=_bn_affine(bn))
        else:
            h, mask = self.pconv(*inputs)
            if bn is not None:
                h = bn(h)
                if self.act is not None:
                    h = self.act(h)
                return h * mask.to(h.dtype), mask
        if self.act is not None:
            h = self.act(h)  # ReLU / LeakyReLU keep the zeros of the holes
        return h, mask


def _bn_affine(bn: nn.BatchNorm2d) -> tuple[Tensor, Tensor]:
    """Eval-mode batch norm as ``(scale, shift)``: ``bn(x) = scale * x + shift`` per channel."""
    scale = torch.rsqrt(bn.running_var + bn.eps)
    if bn.weight is not None:
        scale = scale * bn.weight
    shift = -bn.running_mean * scale
    if bn.bias is not None:
        shift = shift + bn.bias
    return scale, shift


class PConvUNet(nn.Module):
    """``forward(features, mask, alpha) -> (B, out_channels, H, W)`` raw head channels.

    ``features`` (B, 10, H, W) raw (normalised inside by ``FeatureNorm``), ``mask`` (B, 1, H, W)
    with 1 known / 0 unknown, ``alpha`` (B, 1, H, W). Alpha shares the known mask.
    """

    needs_voxels = False

    def __init__(
        self,
        out_channels: int,
        cfg: PConvUNetConfig | None = None,
        norm: InputNormConfig | None = None,
        handcrafted_inputs: bool = False,
        handcrafted_components: bool = False,
    ) -> None:
        super().__init__()
        cfg = cfg or PConvUNetConfig()
        self.cfg, self.out_channels = cfg, out_channels
        n_in = n_inputs(handcrafted_inputs, handcrafted_components)
        self.norm = FeatureNorm(norm, n_in - N_FEATURES)
        widths, kernels = cfg.level_widths(), cfg.level_kernels()
        in_ch = n_in + 1  # features (+ handcrafted mu, sigma) + alpha
        chans = [in_ch, *widths]
        self.encoder = nn.ModuleList(
            _PConvBlock(
                PartialConv2d(chans[i], chans[i + 1], kernels[i], stride=2),
                batch_norm=cfg.batch_norm and i > 0,
                activation=nn.ReLU(inplace=True),
            )
            for i in range(cfg.depth)
        )
        decoder, decoder_kernels = [], cfg.decoder_level_kernels()
        first = cfg.output_stride - 1  # the level of the last layer
        for i in reversed(range(first, cfg.depth)):  # level i: up(deep) + skip chans[i]
            last = i == first
            deep = chans[i + 1]
            out = out_channels if last else chans[i]
            k = decoder_kernels[i]
            decoder.append(
                _PConvBlock(
                    UpConcatPartialConv2d(deep, chans[i], out, k),
                    batch_norm=cfg.batch_norm and not last,
                    activation=None if last else nn.LeakyReLU(0.2, inplace=True),
                )
            )
        self.decoder = nn.ModuleList(decoder)
        xavier_init(self)

    @torch.no_grad()
    def zero_output(self) -> None:
        """Zero the last layer's weights and bias: the output starts at 0 everywhere, as a
        residual head's correction must (gradients still reach that layer at once)."""
        last = self.decoder[-1].pconv
        last.weight.zero_()
        if last.bias is not None:
            last.bias.zero_()

    def forward(
        self, features: Tensor, mask: Tensor, alpha: Tensor, voxels: Tensor | None = None
    ) -> Tensor:
        if features.dim() != 4 or mask.shape != (features.shape[0], 1, *features.shape[2:]):
            raise ValueError(
                f"pconv_unet: features {tuple(features.shape)} need a (B, 1, H, W) mask of the "
                f"same B, H, W, got {tuple(mask.shape)}"
            )
        if alpha.shape != mask.shape:
            raise ValueError(f"pconv_unet: alpha {tuple(alpha.shape)} must match the mask's shape")
        self.norm.check(features)
        h_in, w_in = features.shape[-2:]
        multiple = 2**self.cfg.depth
        pad = (0, (-w_in) % multiple, 0, (-h_in) % multiple)
        known = (mask > 0.5).to(features.dtype)
        # zero the holes (and the padding) once, NaN included; every partial convolution below
        # is told so. The transform keeps 0 at 0, so it may come after the zeroing.
        alpha = alpha.to(features.dtype)
        if torch.onnx.is_in_onnx_export():
            x = zero_holes(torch.cat([*self.norm.parts(features), alpha], dim=1), known)
        else:  # one 400 x 400 buffer, transformed in place (its channel slices are views)
            x = zero_holes(torch.cat([features, alpha], dim=1), known, inplace=True)
            self.norm.apply_(x[:, : self.norm.n_channels])
        if any(pad):
            x, known = F.pad(x, pad), F.pad(known, pad)

        skips = [(x, known)]
        h, m = x, known
        for block in self.encoder:
            h, m = block(h, m, True)  # x_is_masked: every map here is 0 in its holes
            skips.append((h, m))
        skips.pop()  # the bottleneck is the decoder's first input, not a skip
        for block in self.decoder:
            skip, m_skip = skips.pop()
            h, m = block(h, m, skip, m_skip)
        if self.cfg.output_stride == 2:
            h = F.interpolate(h, scale_factor=2.0, mode="nearest")
        return h[..., :h_in, :w_in]
