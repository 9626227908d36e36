"""Costmap networks: PartialConv U-Net (BEV features) and LinkNet-VGG19 (voxels), with heads.

``build_model(cfg)`` builds a ``CostmapNet`` from a ``ModelConfig``; ``model(features, mask,
alpha, voxels=None)`` returns the head's named maps and ``model.var_cvar(...)`` (VaR, CVaR).
"""

from riskcvar.models.costmap_net import (
    BACKBONES,
    CostmapNet,
    ModelConfig,
    build_model,
    n_parameters,
)
from riskcvar.models.heads import HEADS, CVaRHead, GaussianHead, Head, PointHead, build_head
from riskcvar.models.inputs import FeatureNorm, InputNormConfig, VoxelNorm
from riskcvar.models.linknet import LinkNetConfig, LinkNetVoxel
from riskcvar.models.partialconv import PartialConv2d, UpConcatPartialConv2d
from riskcvar.models.unet import PConvUNet, PConvUNetConfig

__all__ = [
    "BACKBONES",
    "HEADS",
    "CVaRHead",
    "CostmapNet",
    "FeatureNorm",
    "GaussianHead",
    "Head",
    "InputNormConfig",
    "LinkNetConfig",
    "LinkNetVoxel",
    "ModelConfig",
    "PConvUNet",
    "PConvUNetConfig",
    "PartialConv2d",
    "PointHead",
    "UpConcatPartialConv2d",
    "VoxelNorm",
    "build_head",
    "build_model",
    "n_parameters",
]
