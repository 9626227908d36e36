"""Joint geometric augmentation of inputs, mask and labels (paper: rotation, translation,
scaling, shearing, flipping).

One random affine map per sample warps every map of that sample -- features, mask, label
draws, truth, mu/sigma and the coarser voxel grid alike (they share a metric extent, and
``grid_sample``'s normalised coordinates are extent-relative) -- by nearest-neighbour
sampling, so values are never blended across a cost edge or between known and unknown cells.
Cells warped in from outside the grid get mask 0: the mask stays honest.

Rotations and flips are exact symmetries of the costmap problem (costs do not depend on the
heading in which a world is seen, nor on its handedness). Translation moves the robot off
the centre together with the distance channel, which stays consistent. Scaling and shearing
stretch xy but not z, so slopes change while labels do not: keep them small (the defaults
+-10 % and +-5 deg), as a regulariser.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import torch
import torch.nn.functional as F


@dataclass
class AugmentConfig:
    """Ranges of the random affine map; ``enabled: false`` turns augmentation off."""

    enabled: bool = True
    rotation_deg: float = 180.0
    translate: float = 0.1  # fraction of the half-extent
    scale_min: float = 0.9
    scale_max: float = 1.1
    shear_deg: float = 5.0
    flip: bool = True


def random_affine(
    cfg: AugmentConfig,
    batch: int,
    generator: torch.Generator | None = None,
    device: torch.device | str | None = None,
) -> torch.Tensor:
    """(B, 2, 3) affine matrices mapping output to input normalised coordinates."""

    def uniform(lo: float, hi: float) -> torch.Tensor:
        return lo + (hi - lo) * torch.rand(batch, generator=generator, dtype=torch.float64)

    rot = uniform(-cfg.rotation_deg, cfg.rotation_deg)
    shear = uniform(-cfg.shear_deg, cfg.shear_deg)
    scale = uniform(cfg.scale_min, cfg.scale_max)
    flip = torch.zeros(batch, dtype=torch.bool)
    if cfg.flip:
        flip = torch.rand(batch, generator=generator) < 0.5
    tx, ty = uniform(-cfg.translate, cfg.translate), uniform(-cfg.translate, cfg.translate)
    return affine_matrix(rot, shear, scale, flip, tx, ty).to(device)


def affine_matrix(
    rotation_deg: torch.Tensor,
    shear_deg: torch.Tensor,
    scale: torch.Tensor,
    flip: torch.Tensor,
    tx: torch.Tensor,
    ty: torch.Tensor,
) -> torch.Tensor:
    """(B, 2, 3) ``grid_sample`` matrices from per-sample parameters (output -> input coords):
    ``rotation @ shear @ mirror / scale`` plus a translation in normalised units."""
    rot, shear = rotation_deg.double() * math.pi / 180.0, shear_deg.double() * math.pi / 180.0
    cos, sin = torch.cos(rot), torch.sin(rot)
    rotation = torch.stack([torch.stack([cos, -sin], -1), torch.stack([sin, cos], -1)], -2)
    ones, zeros = torch.ones_like(shear), torch.zeros_like(shear)
    shearing = torch.stack([torch.stack([ones, torch.tan(shear)], -1),
                            torch.stack([zeros, ones], -1)], -2)  # fmt: skip
    mirror = torch.diag_embed(torch.stack([torch.where(flip, -1.0, 1.0).double(), ones], -1))
    linear = rotation @ shearing @ mirror / scale.double()[:, None, None]
    shift = torch.stack([tx.double(), ty.double()], -1)[:, :, None]
    return torch.cat([linear, shift], dim=-1).float()


def warp(theta: torch.Tensor, maps: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """Apply per-sample affine maps to (B, C, H, W) tensors of any H, W (nearest, zeros out)."""
    out = {}
    for key, x in maps.items():
        if x.dim() != 4 or x.shape[0] != theta.shape[0]:
            raise ValueError(f"{key}: expected (B, C, H, W) with B={theta.shape[0]}, got "
                             f"{tuple(x.shape)}")  # fmt: skip
        grid = F.affine_grid(theta.to(x.dtype), list(x.shape), align_corners=False)
        out[key] = F.grid_sample(x, grid, mode="nearest", padding_mode="zeros",
                                 align_corners=False)  # fmt: skip
    return out
