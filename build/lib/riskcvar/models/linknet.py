"""LinkNet (Chaurasia & Culurciello 2017) with a VGG19 encoder on the voxel grid, the paper's
second network.

* Input: the (B, VoxelSpec.n_channels, Hv, Wv) voxel grid (0.5 m voxels over the costmap's
  extent, height layers as channels), normalised by ``VoxelNorm``, and the alpha image
  average-pooled to the voxel grid.
* Encoder: VGG19's ``features`` (16 3x3 convolutions in 5 blocks, max pooling between them),
  laid out exactly as torchvision's so that an ImageNet state dict loads by its keys, widths
  scaled by ``width_mult``. The skips are each block's output before its pooling (scales 1,
  1/2, ..., 1/16 of the voxel grid); VGG's last pooling is unused.
* Decoder: LinkNet blocks ``1x1 conv (C -> C/4), 3x3 stride-2 transposed conv, 1x1 conv
  (C/4 -> C_skip)``, each with batch norm and ReLU, and the skip *added*.
* Costmap: the decoder's voxel-grid map is bilinearly resampled onto the costmap grid (voxel
  centres land on the cell centres they cover; the factor is 0.5 m / resolution, e.g. 2 at
  0.25 m, 5 at 0.1 m), concatenated with the full-resolution alpha image (so per-pixel alpha
  matters, not only its voxel average), then a ``refine_kernel`` conv (1 by default), batch
  norm, ReLU and a 1x1 conv give the head's raw channels.

The voxel grid is padded with zeros to a multiple of 16 and cropped back before resampling.
The network reads no BEV features and no known mask; the loss still counts known cells only.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from riskcvar.channels import VoxelSpec
from riskcvar.models.init import xavier_init
from riskcvar.models.inputs import InputNormConfig, VoxelNorm
from riskcvar.models.layers import PointwiseConv2d

#: torchvision's VGG19 ("E"): output widths of the 16 convolutions, "M" = 2x2 max pooling.
VGG19_LAYOUT: tuple[int | str, ...] = (
    64, 64, "M", 128, 128, "M", 256, 256, 256, 256, "M",
    512, 512, 512, 512, "M", 512, 512, 512, 512, "M",
)  # fmt: skip
#: The voxel grid is padded to a multiple of this (4 poolings before the deepest skip).
VOXEL_MULTIPLE = 16


@dataclass
class LinkNetConfig:
    """``width_mult`` scales VGG19's widths (1 = the real VGG19, needed for ImageNet weights);
    ``pretrained``: path of a torchvision-style VGG19 state dict (keys ``features.N.weight``;
    ``vgg19`` without, ``vgg19_bn`` with ``batch_norm``); nothing is ever downloaded."""

    width_mult: float = 0.25
    batch_norm: bool = True
    refine_channels: int = 16
    #: kernel of the full-resolution layer on [upsampled decoder map, alpha]; 1 (a per-pixel
    #: MLP) costs a ninth of 3 there, where the map is a smooth bilinear upsampling anyway.
    refine_kernel: int = 1
    pretrained: str | None = None

    def __post_init__(self) -> None:
        if self.width_mult <= 0:
            raise ValueError(f"linknet: width_mult must be > 0, got {self.width_mult}")
        if self.refine_channels < 1:
            raise ValueError(f"linknet: refine_channels must be >= 1, got {self.refine_channels}")
        if self.refine_kernel < 1 or self.refine_kernel % 2 == 0:
            raise ValueError(f"linknet: refine_kernel must be odd, got {self.refine_kernel}")


def vgg19_features(
    in_channels: int, width_mult: float = 1.0, batch_norm: bool = False
) -> nn.Sequential:
    """VGG19's ``features`` in torchvision's layout (indices, and so state-dict keys, match)."""
    layers: list[nn.Module] = []
    c_in = in_channels
    for v in VGG19_LAYOUT:
        if v == "M":
            layers.append(nn.MaxPool2d(2, 2))
            continue
        c_out = _scaled(int(v), width_mult)
        layers.append(nn.Conv2d(c_in, c_out, 3, padding=1))
        if batch_norm:
            layers.append(nn.BatchNorm2d(c_out))
        layers.append(nn.ReLU(inplace=True))
        c_in = c_out
    return nn.Sequential(*layers)


def _scaled(width: int, mult: float) -> int:
    return max(4, round(width * mult))


class LinkNetDecoderBlock(nn.Sequential):
    """1x1 conv (C -> C/4), 3x3 stride-2 transposed conv (2x size), 1x1 conv (C/4 -> out)."""

    def __init__(self, in_channels: int, out_channels: int) -> None:
        mid = max(4, in_channels // 4)
        super().__init__(
            PointwiseConv2d(in_channels, mid, bias=False),
            nn.BatchNorm2d(mid),
            nn.ReLU(inplace=True),
            nn.ConvTranspose2d(mid, mid, 3, stride=2, padding=1, output_padding=1, bias=False),
            nn.BatchNorm2d(mid),
            nn.ReLU(inplace=True),
            PointwiseConv2d(mid, out_channels, bias=False),
            nn.BatchNorm2d(out_channels),
            nn.ReLU(inplace=True),
        )


class LinkNetVoxel(nn.Module):
    """``forward(features, mask, alpha, voxels) -> (B, out_channels, H, W)`` raw head channels
    on the costmap grid of ``alpha`` (features and mask are not read).

    ``voxels`` is the data's ``VoxelSpec`` (it fixes the input channels); it belongs to the
    dataset, not to the model's hyperparameters, so it is an argument, not a config field.
    """

    needs_voxels = True

    def __init__(
        self,
        out_channels: int,
        cfg: LinkNetConfig | None = None,
        norm: InputNormConfig | None = None,
        voxels: VoxelSpec | None = None,
    ) -> None:
        super().__init__()
        cfg = cfg or LinkNetConfig()
        self.cfg, self.out_channels = cfg, out_channels
        self.voxel_spec = voxels or VoxelSpec()
        self.norm = VoxelNorm(self.voxel_spec, norm)
        self.in_channels = self.voxel_spec.n_channels + 1  # voxel channels + pooled alpha
        self.features = vgg19_features(self.in_channels, cfg.width_mult, cfg.batch_norm)
        pools = [i for i, m in enumerate(self.features) if isinstance(m, nn.MaxPool2d)]
        # block k: the layers after pooling k-1 (the pooling included) up to pooling k
        self._bounds = list(zip([0, *pools[:-1]], pools, strict=True))
        widths = [_scaled(int(v), cfg.width_mult) for v in VGG19_LAYOUT if v != "M"]
        skip_widths = [widths[1], widths[3], widths[7], widths[11], widths[15]]
        self.decoder = nn.ModuleList(
            LinkNetDecoderBlock(skip_widths[k + 1], skip_widths[k])
            for k in reversed(range(len(skip_widths) - 1))
        )
        c = skip_widths[0]
        k, refine = cfg.refine_kernel, cfg.refine_channels
        self.refine = nn.Sequential(
            PointwiseConv2d(c + 1, refine, bias=not cfg.batch_norm)
            if k == 1
            else nn.Conv2d(c + 1, refine, k, padding=k // 2, bias=not cfg.batch_norm),
            nn.BatchNorm2d(refine) if cfg.batch_norm else nn.Identity(),
            nn.ReLU(inplace=True),
            PointwiseConv2d(refine, out_channels),
        )
        xavier_init(self)

    def encode(self, x: Tensor) -> list[Tensor]:
        """The five skips, shallow to deep."""
        skips = []
        for start, stop in self._bounds:
            for layer in self.features[start:stop]:
                x = layer(x)
            skips.append(x)
        return skips

    def forward(
        self, features: Tensor | None, mask: Tensor | None, alpha: Tensor, voxels: Tensor | None
    ) -> Tensor:
        if voxels is None:
            raise ValueError("linknet_voxel needs the voxel grid (voxels=None given)")
        if voxels.dim() != 4 or alpha.dim() != 4 or alpha.shape[1] != 1:
            raise ValueError(
                f"linknet_voxel: voxels {tuple(voxels.shape)} and alpha {tuple(alpha.shape)} "
                "must be (B, C, Hv, Wv) and (B, 1, H, W)"
            )
        if voxels.shape[0] != alpha.shape[0]:
            raise ValueError("linknet_voxel: voxels and alpha differ in batch size")
        (h, w), (hv, wv) = alpha.shape[-2:], voxels.shape[-2:]
        if h < hv or w < wv:
            raise ValueError(f"linknet_voxel: costmap grid {(h, w)} coarser than voxels {(hv, wv)}")
        alpha = alpha.to(voxels.dtype)
        if h % hv == 0 and w % wv == 0:  # int(): pooling windows are constants in an export
            alpha_v = F.avg_pool2d(alpha, (int(h // hv), int(w // wv)))
        else:
            alpha_v = F.adaptive_avg_pool2d(alpha, (hv, wv))
        x = torch.cat([*self.norm.parts(voxels), alpha_v], dim=1)  # one concatenation
        x = F.pad(x, (0, (-wv) % VOXEL_MULTIPLE, 0, (-hv) % VOXEL_MULTIPLE))
        skips = self.encode(x)
        d = skips.pop()
        for block in self.decoder:
            d = block(d) + skips.pop()
        d = d[..., :hv, :wv]
        d = F.interpolate(d, size=(h, w), mode="bilinear", align_corners=False)
        return self.refine(torch.cat([d, alpha.to(d.dtype)], dim=1))

    def load_vgg19(self, path: str | Path) -> None:
        """Load ImageNet VGG19 weights (torchvision-style ``features.N.*`` keys) from ``path``.

        The first convolution's RGB filters become their channel mean, copied to every input
        channel and scaled by ``3 / C_in``, so a uniform input drives it as a grey image would.
        """
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"VGG19 weights file not found: {path}")
        state = torch.load(path, map_location="cpu", weights_only=True)
        if isinstance(state, dict) and isinstance(state.get("state_dict"), dict):
            state = state["state_dict"]
        if not isinstance(state, dict):
            raise ValueError(f"{path}: expected a state dict, got {type(state).__name__}")
        feats = {k[len("features.") :]: v for k, v in state.items() if k.startswith("features.")}
        own = self.features.state_dict()
        if set(feats) != set(own):
            kind = "vgg19_bn" if any(k.endswith("running_mean") for k in feats) else "vgg19"
            raise ValueError(
                f"{path}: its features.* keys do not match this encoder (the file looks like "
                f"{kind}; set linknet.batch_norm to {kind == 'vgg19_bn'})"
            )
        first = next(k for k in own if k.endswith("weight"))  # features.0.weight
        w0 = feats[first]
        if w0.dim() == 4 and w0.shape[1] != self.in_channels:
            feats[first] = w0.mean(1, keepdim=True).repeat(1, self.in_channels, 1, 1) * (
                w0.shape[1] / self.in_channels
            )
        for k, v in feats.items():
            if v.shape != own[k].shape:
                raise ValueError(
                    f"{path}: features.{k} has shape {tuple(v.shape)}, this encoder "
                    f"{tuple(own[k].shape)} (ImageNet weights need linknet.width_mult: 1)"
                )
        self.features.load_state_dict(feats)
