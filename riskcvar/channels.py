"""What the network inputs hold, channel by channel: the contract between mapping and models.

The mapping pipeline writes raw physical values (metres, point counts); models normalise them
with a fixed, documented transform of their own, so a deployed model (ONNX included) takes
exactly what ``riskcvar.mapping`` produces. Unknown cells hold 0 in every channel.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

#: The paper's Figure input_features, in order: elevation (m, relative to the ground under the
#: robot), number of points, obstacle points (older points weigh less), five 0.1 m height bins
#: relative to the elevation (point counts), distance from the robot (m), known mask (0/1).
FEATURE_CHANNELS: tuple[str, ...] = (
    "elevation",
    "n_points",
    "obstacle",
    "hbin_0",
    "hbin_1",
    "hbin_2",
    "hbin_3",
    "hbin_4",
    "distance",
    "known",
)
N_FEATURES = len(FEATURE_CHANNELS)
#: Channels that hold (possibly age-weighted) point counts: heavy-tailed, log1p them.
COUNT_CHANNELS: tuple[int, ...] = (1, 2, 3, 4, 5, 6, 7)
ELEVATION, DISTANCE, KNOWN = 0, 8, 9
#: Inputs after the BEV features for models with ``handcrafted_inputs``: the handcrafted
#: costmap of the same cloud (``riskcvar.cost``: mean mu and std sigma, 0 where unknown). Such a
#: model learns the label distribution around the physics-based cost instead of recomputing
#: the geometry from the ten channels, at the price of running the handcrafted costmap first.
HANDCRAFTED_CHANNELS: tuple[str, ...] = ("hc_mu", "hc_sigma")
#: The handcrafted cost's five component costs (``riskcvar.cost.handcrafted.CostMap.components``,
#: this order), after mu and sigma for models with ``handcrafted_components`` too. mu alone does
#: not say which limit a cell is near; the labels redraw those limits (the robot-interaction
#: parameters), so how far they spread a cell's cost depends on which component makes it.
HANDCRAFTED_COMPONENTS: tuple[str, ...] = ("slope", "step", "roughness", "negative", "collision")


def n_inputs(handcrafted: bool, components: bool = False) -> int:
    """Input channels of a BEV model: the features, then (``handcrafted``) mu and sigma, then
    (``components``) the handcrafted component costs (``CostmapNet`` refuses components
    without mu and sigma)."""
    return (N_FEATURES + (len(HANDCRAFTED_CHANNELS) if handcrafted else 0)
            + (len(HANDCRAFTED_COMPONENTS) if components else 0))  # fmt: skip


def handcrafted_components(arrays: Mapping[str, Any], needed: bool) -> Any:
    """A sample's or batch's ``components`` when the model reads them (``needed``), else None;
    a ValueError when a dataset written before samples stored them lacks them."""
    if not needed:
        return None
    if "components" not in arrays:
        raise ValueError("the model reads the handcrafted component costs, which this "
                         "dataset's samples do not store (written before they did): generate "
                         "it again (data.overwrite=true) or train without "
                         "model.handcrafted_components")  # fmt: skip
    return arrays["components"]


def with_handcrafted(features: Any, mu: Any, sigma: Any, components: Any = None) -> Any:
    """``features`` (..., 10, H, W) with the handcrafted mu and sigma (..., 1, H, W) and, when
    given, its ``components`` (..., 5, H, W) appended as channels, NaN (unknown) as 0; numpy
    arrays or torch tensors."""
    extra = [mu, sigma] if components is None else [mu, sigma, components]
    if hasattr(features, "detach"):
        import torch

        return torch.cat([features, *(torch.nan_to_num(a) for a in extra)], dim=-3)
    parts = [np.nan_to_num(np.asarray(a, np.float32)) for a in extra]
    return np.concatenate([np.asarray(features, np.float32), *parts], axis=-3)


@dataclass(frozen=True)
class VoxelSpec:
    """The LinkNet input: ``voxel_size`` voxels over the costmap's extent, height layers from
    ``z_min`` to ``z_max`` (relative to the ground under the robot) as channels.

    Channels: the mean intensity of the points in each layer's voxel, then (with
    ``occupancy``) each layer's point count. Intensity alone, the paper's choice, cannot tell an
    empty voxel from one of dark returns (KITTI reflectance is often 0), hence the counts.
    """

    voxel_size: float = 0.5
    z_min: float = -2.0
    z_max: float = 3.0
    occupancy: bool = True

    @property
    def n_layers(self) -> int:
        return round((self.z_max - self.z_min) / self.voxel_size)

    @property
    def n_channels(self) -> int:
        return self.n_layers * (2 if self.occupancy else 1)
