"""``CostmapNet``: a backbone and a head, combined by name from one config dataclass.

``model(features, mask, alpha, voxels=None)`` returns the head's named (B, 1, H, W) maps at
the costmap grid (``cvar``: var, cvar_excess; ``point``: pred; ``gaussian``: mu, log_var),
the dict the losses of ``riskcvar.losses`` read; ``model.var_cvar(...)`` gives (VaR, CVaR) at
the alpha image for every head. Raw maps are cast to fp32 before the head, so losses and
risk measures never run in a reduced autocast precision (the Huber knot h = 1e-3 is finer
than bf16's resolution near 1).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
from torch import Tensor, nn

from riskcvar.channels import HANDCRAFTED_CHANNELS, N_FEATURES, VoxelSpec
from riskcvar.models.heads import Head, build_head
from riskcvar.models.inputs import InputNormConfig
from riskcvar.models.linknet import LinkNetConfig, LinkNetVoxel
from riskcvar.models.unet import PConvUNet, PConvUNetConfig
from riskcvar.risk import project_onto_support

BACKBONES = ("pconv_unet", "linknet_voxel")


@dataclass
class ModelConfig:
    """``backbone``: ``pconv_unet`` | ``linknet_voxel``, configured by the section of the same
    name (the other is ignored); ``head``: ``cvar`` | ``cvar_residual`` |
    ``cvar_residual_certain`` (the two need ``handcrafted_inputs``) | ``point`` | ``gaussian``."""

    backbone: str = "pconv_unet"
    head: str = "cvar"
    #: ``[low, high]``: ``var_cvar`` projects VaR and CVaR onto the costs' range, which can
    #: only bring a prediction closer to any cost in it (VaR / CVaR R2 rise) -- but it piles
    #: predictions onto the atoms at 0 and 1, where the paper's implied alpha counts every
    #: tie as "below"; ``implied_alpha_rand`` breaks those ties at random and scores them
    #: fairly. The configs under conf/model set [0, 1]; ``None`` leaves outputs unbounded.
    support: list[float] | None = None
    #: ``var_cvar`` puts a VaR within this of the support's ends (the costs' atoms at 0 and 1)
    #: on them, CVaR kept >= VaR (``riskcvar.risk.project_onto_support``); 0: off. The test
    #: scores the handcrafted baseline with the same snap.
    atom_snap: float = 0.0
    #: read the handcrafted costmap's mu and sigma beside the ten BEV features
    #: (``riskcvar.channels.HANDCRAFTED_CHANNELS``; pconv_unet only)
    handcrafted_inputs: bool = False
    #: also read the handcrafted cost's five component costs after mu and sigma
    #: (``riskcvar.channels.HANDCRAFTED_COMPONENTS``; needs ``handcrafted_inputs``)
    handcrafted_components: bool = False
    norm: InputNormConfig = field(default_factory=InputNormConfig)
    pconv_unet: PConvUNetConfig = field(default_factory=PConvUNetConfig)
    linknet_voxel: LinkNetConfig = field(default_factory=LinkNetConfig)


class CostmapNet(nn.Module):
    """Backbone (raw channels on the costmap grid) + head (named maps, VaR / CVaR)."""

    def __init__(
        self,
        backbone: nn.Module,
        head: Head,
        support: tuple[float, float] | None = None,
        handcrafted_inputs: bool = False,
        atom_snap: float = 0.0,
        handcrafted_components: bool = False,
    ) -> None:
        super().__init__()
        if getattr(backbone, "out_channels", None) != head.n_outputs:
            raise ValueError(
                f"backbone gives {getattr(backbone, 'out_channels', '?')} channels, "
                f"head {type(head).__name__} needs {head.n_outputs}"
            )
        if head.residual and not handcrafted_inputs:
            raise ValueError(f"{type(head).__name__} reads the handcrafted mu and sigma: the "
                             "model needs handcrafted_inputs")  # fmt: skip
        self.backbone, self.head = backbone, head
        if support is not None and not support[0] < support[1]:
            raise ValueError(f"support must be [low, high] with low < high, got {support}")
        self.support = None if support is None else (float(support[0]), float(support[1]))
        if not 0 <= atom_snap < 0.5:
            raise ValueError(f"atom_snap must be in [0, 0.5), got {atom_snap}")
        self.atom_snap = float(atom_snap)
        #: callers append the handcrafted mu and sigma to the features
        #: (``riskcvar.channels.with_handcrafted``)
        self.handcrafted_inputs = bool(handcrafted_inputs)
        #: ... and the handcrafted component costs after them
        self.handcrafted_components = bool(handcrafted_components)
        if self.handcrafted_components and not self.handcrafted_inputs:
            raise ValueError("handcrafted_components needs handcrafted_inputs")

    @property
    def needs_voxels(self) -> bool:
        return bool(getattr(self.backbone, "needs_voxels", False))

    def forward(
        self, features: Tensor, mask: Tensor, alpha: Tensor, voxels: Tensor | None = None
    ) -> dict[str, Tensor]:
        if self.needs_voxels and voxels is None:
            raise ValueError(f"{type(self.backbone).__name__} needs the voxel grid (voxels=None)")
        raw = self.backbone(features, mask, alpha, voxels).float()
        if self.head.residual:
            return self.head(raw, self.handcrafted_prior(features, mask, alpha))
        return self.head(raw)

    def handcrafted_prior(
        self, features: Tensor, mask: Tensor, alpha: Tensor
    ) -> tuple[Tensor, Tensor, Tensor]:
        """The handcrafted (mu, sigma) a model with ``handcrafted_inputs`` reads (the channels
        after the BEV features), 0 in the holes as the backbone sees them, and alpha."""
        known = mask > 0.5
        hc = features[:, N_FEATURES : N_FEATURES + len(HANDCRAFTED_CHANNELS)]
        hc = torch.where(known, hc, torch.zeros((), dtype=hc.dtype, device=hc.device))
        return hc[:, :1], hc[:, 1:2], alpha

    def var_cvar(
        self, features: Tensor, mask: Tensor, alpha: Tensor, voxels: Tensor | None = None
    ) -> tuple[Tensor, Tensor]:
        """(VaR, CVaR), each (B, 1, H, W), at the alpha image (one forward pass), projected
        onto the cost support when the model has one (and its atoms, ``atom_snap``)."""
        var, cvar = self.head.var_cvar(self(features, mask, alpha, voxels), alpha)
        return project_onto_support(var, cvar, self.support, self.atom_snap)


def build_model(cfg: ModelConfig | None = None, voxels: VoxelSpec | None = None) -> CostmapNet:
    """The model ``cfg`` describes (backbones start Xavier-initialised; LinkNet then loads
    ImageNet VGG19 weights when ``linknet_voxel.pretrained`` names a file). ``voxels`` is the
    data's voxel spec."""
    cfg = cfg or ModelConfig()
    head = build_head(cfg.head, cfg.support)
    if head.residual and not cfg.handcrafted_inputs:
        raise ValueError(f"head {cfg.head!r} starts at the handcrafted pair: it needs "
                         "handcrafted_inputs: true (the mu and sigma it reads)")  # fmt: skip
    if cfg.backbone == "pconv_unet":
        backbone: nn.Module = PConvUNet(head.n_outputs, cfg.pconv_unet, cfg.norm,
                                        cfg.handcrafted_inputs,
                                        cfg.handcrafted_components)  # fmt: skip
    elif cfg.handcrafted_inputs:
        raise ValueError("handcrafted_inputs needs backbone pconv_unet (LinkNet reads voxels)")
    elif cfg.backbone == "linknet_voxel":
        backbone = LinkNetVoxel(head.n_outputs, cfg.linknet_voxel, cfg.norm, voxels)
    else:
        raise ValueError(f"unknown backbone {cfg.backbone!r}; expected one of {BACKBONES}")
    if isinstance(backbone, LinkNetVoxel) and cfg.linknet_voxel.pretrained:
        backbone.load_vgg19(cfg.linknet_voxel.pretrained)
    if head.residual:  # the correction starts at 0: the model starts as the prior
        backbone.zero_output()
    return CostmapNet(backbone, head, cfg.support, cfg.handcrafted_inputs, cfg.atom_snap,
                      cfg.handcrafted_components)  # fmt: skip


def n_parameters(model: nn.Module) -> int:
    """Number of trainable parameters."""
    return sum(p.numel() for p in model.parameters() if p.requires_grad)
