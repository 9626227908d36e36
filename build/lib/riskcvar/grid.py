"""The robot-centred costmap grid shared by mapping, costs, simulation, models and deployment.

Frame: gravity-aligned, centred on the robot (x forward, y left, z up, z = 0 at the ground
under the robot's feet). Arrays are indexed ``[row, col] = [y, x]``: ``col`` grows with x, ``row``
with y, so ``imshow(a, origin="lower")`` draws x to the right and y up. The robot sits at the
grid's centre. A (C, H, W) stack has H rows (y) and W columns (x).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class GridSpec:
    """``size`` cells per side (square), ``resolution`` metres per cell."""

    size: int = 160
    resolution: float = 0.25

    def __post_init__(self) -> None:
        if self.size <= 0 or self.resolution <= 0:
            raise ValueError(f"grid needs size > 0 and resolution > 0, got {self}")

    @property
    def shape(self) -> tuple[int, int]:
        return (self.size, self.size)

    @property
    def extent(self) -> float:
        """Side length in metres."""
        return self.size * self.resolution

    @property
    def origin(self) -> tuple[float, float]:
        """(x, y) of the lower-left corner of cell [0, 0] in the robot frame."""
        half = 0.5 * self.extent
        return (-half, -half)

    def cell_of(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(row, col, inside) for points (N, >=2): the cell of each point and whether it is in."""
        x0, y0 = self.origin
        col = np.floor((xy[:, 0] - x0) / self.resolution).astype(np.int64)
        row = np.floor((xy[:, 1] - y0) / self.resolution).astype(np.int64)
        inside = (row >= 0) & (row < self.size) & (col >= 0) & (col < self.size)
        return row, col, inside

    def centres(self) -> tuple[np.ndarray, np.ndarray]:
        """(x, y) of every cell centre, each (H, W)."""
        x0, _ = self.origin
        c = x0 + (np.arange(self.size) + 0.5) * self.resolution
        return np.meshgrid(c, c, indexing="xy")
