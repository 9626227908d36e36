"""Tiny models and inputs for the model tests: small widths, small grids, fixed seeds."""

import dataclasses

import torch

from riskcvar.channels import N_FEATURES, VoxelSpec
from riskcvar.models import LinkNetConfig, ModelConfig, PConvUNetConfig, build_model

TINY_UNET = PConvUNetConfig(depth=3, widths=[4, 8], kernels=[5, 3])
TINY_LINKNET = LinkNetConfig(width_mult=0.0625, refine_channels=4)
VOXELS = VoxelSpec(z_min=-1.0, z_max=1.0)  # 4 layers, 8 channels: small and quick
#: Hydra overrides that shrink the default U-Net for end-to-end runs
TINY_MODEL = [
    "model.pconv_unet.depth=2",
    "model.pconv_unet.widths=[4,8]",
    "model.pconv_unet.kernels=[3,3]",
    "model.pconv_unet.decoder_kernels=null",
]


def tiny(backbone="pconv_unet", head="cvar", support=None, handcrafted_inputs=False, **unet):
    """A tiny model; unbounded outputs unless ``support`` is given (the heads' raw forms);
    ``unet`` overrides fields of ``TINY_UNET``."""
    cfg = ModelConfig(
        backbone,
        head,
        support=support,
        handcrafted_inputs=handcrafted_inputs,
        pconv_unet=dataclasses.replace(TINY_UNET, **unet),
        linknet_voxel=TINY_LINKNET,
    )
    torch.manual_seed(0)
    return build_model(cfg, voxels=VOXELS)


def inputs(b, h, w, hv=None, wv=None, seed=0):
    g = torch.Generator().manual_seed(seed)
    mask = (torch.rand(b, 1, h, w, generator=g) > 0.3).float()
    features = torch.rand(b, N_FEATURES, h, w, generator=g) * 5.0 * mask
    alpha = torch.rand(b, 1, h, w, generator=g)
    vox = None
    if hv is not None:
        vox = torch.rand(b, VOXELS.n_channels, hv, wv, generator=g) * 3.0
    return features, mask, alpha, vox
