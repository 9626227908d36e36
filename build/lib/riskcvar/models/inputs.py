"""The fixed transform from the mapping pipeline's raw physical inputs to network scale.

It lives inside the model so that a trained (or exported ONNX) model takes exactly what
``riskcvar.mapping`` writes: features in metres and point counts, voxels in intensity units
and counts. The transform has no learned or data-dependent part, so it cannot drift from the
training statistics:

* point counts (``COUNT_CHANNELS``, voxel counts): ``log1p(max(n, 0))`` -- counts are
  heavy-tailed (a wall cell holds hundreds of points, the far floor a handful);
* elevation: ``elevation / elevation_scale`` (metres relative to the ground under the robot);
* distance from the robot: ``distance / distance_scale``;
* voxel mean intensity: ``intensity / intensity_scale`` (1 for reflectance in [0, 1], as in
  KITTI; 255 for raw 8-bit VLP-16 intensities);
* the known channel is left as it is (0 / 1).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor, nn

from riskcvar.channels import COUNT_CHANNELS, DISTANCE, ELEVATION, N_FEATURES, VoxelSpec


@dataclass
class InputNormConfig:
    """Scales of the fixed input transform (see the module docstring)."""

    elevation_scale: float = 1.0
    distance_scale: float = 20.0
    intensity_scale: float = 1.0

    def __post_init__(self) -> None:
        for name in ("elevation_scale", "distance_scale", "intensity_scale"):
            if getattr(self, name) <= 0:
                raise ValueError(f"input norm: {name} must be > 0, got {getattr(self, name)}")


class _ChannelTransform(nn.Module):
    """``log1p(max(x, 0))`` on count channels, ``x * scale`` on the others; (B, C, H, W).

    Computed run by run of consecutive channels of one kind (slices, no select over all
    channels): the logarithm only where it is needed, no product where the scale is 1."""

    def __init__(self, is_count: list[bool], scale: list[float], what: str) -> None:
        super().__init__()
        self.what = what
        self.register_buffer("scale", torch.tensor(scale).view(1, -1, 1, 1), False)
        #: (first, stop, kind) of every run of consecutive channels of one kind
        self.runs: list[tuple[int, int, str]] = []
        for c, (count, s) in enumerate(zip(is_count, scale, strict=True)):
            kind = "count" if count else ("same" if s == 1.0 else "scaled")
            if self.runs and self.runs[-1][2] == kind:
                self.runs[-1] = (self.runs[-1][0], c + 1, kind)
            else:
                self.runs.append((c, c + 1, kind))

    @property
    def n_channels(self) -> int:
        return self.scale.shape[1]

    def parts(self, x: Tensor) -> list[Tensor]:
        """The transformed channels as consecutive pieces, to concatenate (with more maps)."""
        self.check(x)
        parts = []
        for first, stop, kind in self.runs:
            part = x[:, first:stop]
            if kind == "count":
                part = torch.clamp(part, min=0.0).log1p_()
            elif kind == "scaled":
                part = part * self.scale[:, first:stop].to(x.dtype)
            parts.append(part)
        return parts

    def forward(self, x: Tensor) -> Tensor:
        return torch.cat(self.parts(x), dim=1)

    def apply_(self, x: Tensor) -> Tensor:
        """The transform in place on ``x`` (B, C, H, W), a tensor of the caller's own (eager
        only: in ONNX, writes into channel slices become scatters)."""
        self.check(x)
        for first, stop, kind in self.runs:
            if kind == "count":
                x[:, first:stop].clamp_(min=0.0).log1p_()
            elif kind == "scaled":
                x[:, first:stop].mul_(self.scale[:, first:stop].to(x.dtype))
        return x

    def check(self, x: Tensor) -> None:
        """A ValueError unless ``x`` is (B, n_channels, H, W)."""
        if x.dim() != 4 or x.shape[1] != self.n_channels:
            raise ValueError(
                f"{self.what}: expected (B, {self.n_channels}, H, W), got {tuple(x.shape)}"
            )


class FeatureNorm(_ChannelTransform):
    """The (B, 10, H, W) BEV features of ``riskcvar.channels.FEATURE_CHANNELS``."""

    def __init__(self, cfg: InputNormConfig | None = None) -> None:
        cfg = cfg or InputNormConfig()
        scale = [1.0] * N_FEATURES  # counts: unscaled log1p; known: 0 / 1 as it is
        scale[ELEVATION] = 1.0 / cfg.elevation_scale
        scale[DISTANCE] = 1.0 / cfg.distance_scale
        is_count = [c in COUNT_CHANNELS for c in range(N_FEATURES)]
        super().__init__(is_count, scale, "features")


class VoxelNorm(_ChannelTransform):
    """The (B, VoxelSpec.n_channels, Hv, Wv) voxel grid: intensities, then (occupancy) counts."""

    def __init__(self, spec: VoxelSpec, cfg: InputNormConfig | None = None) -> None:
        cfg = cfg or InputNormConfig()
        n = spec.n_layers
        counts = spec.n_channels - n
        is_count = [False] * n + [True] * counts
        scale = [1.0 / cfg.intensity_scale] * spec.n_channels
        super().__init__(is_count, scale, "voxels")
