"""Tiny models and inputs for the model tests: small widths, small grids, fixed seeds."""

import dataclasses
from pathlib import Path

import lightning as L
import torch

from riskcvar.channels import N_FEATURES, VoxelSpec
from riskcvar.config import to_dict
from riskcvar.cost import CostConfig
from riskcvar.mapping import MappingConfig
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


def tiny(
    backbone="pconv_unet", head="cvar", support=None, handcrafted_inputs=False, atom_snap=0.0,
    handcrafted_components=False, **unet,
):  # fmt: skip
    """A tiny model; unbounded outputs unless ``support`` is given (the heads' raw forms);
    ``unet`` overrides fields of ``TINY_UNET``."""
    cfg = ModelConfig(
        backbone,
        head,
        support=support,
        atom_snap=atom_snap,
        handcrafted_inputs=handcrafted_inputs,
        handcrafted_components=handcrafted_components,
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


def saved_checkpoint(
    path: Path, model: dict, mapping: MappingConfig, cost: CostConfig | None = None
) -> Path:
    """An untrained CostmapModule saved by a Trainer (the checkpoint format of training),
    recording ``mapping`` and (when given) the robot's ``cost``."""
    from riskcvar.training.module import CostmapModule

    torch.manual_seed(0)
    gaussian = model.get("head") == "gaussian"
    loss = {"_target_": f"riskcvar.losses.{'GaussianNLLLoss' if gaussian else 'CVaRLoss'}"}
    module = CostmapModule(
        model=model,
        loss=loss,
        voxels=to_dict(mapping.voxels),
        mapping=to_dict(mapping),
        cost=None if cost is None else to_dict(cost),
    )
    trainer = L.Trainer(
        logger=False, enable_checkpointing=False, enable_progress_bar=False,
        enable_model_summary=False,
    )  # fmt: skip
    trainer.strategy.connect(module)
    trainer.save_checkpoint(path)
    return path
