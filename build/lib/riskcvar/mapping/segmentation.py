"""Ground / obstacle / ceiling segmentation that holds in tunnels and caves.

A single RANSAC plane locks onto the largest planar surface, which in a tunnel is often a wall
or the ceiling. This method is grid-based instead and never fits a global plane:

1. **Height prefilter** (a cone around the robot): ground candidates are points with
   ``z <= candidate_height + tan(candidate_slope_deg) * r`` (r: horizontal distance from the
   robot). Near the robot, where a LiDAR sees the ceiling but not the floor, ceilings and the
   upper parts of walls are thus never taken for ground.
2. **Local ground surface** ``g``: the lowest candidate in each coarse cell (``ground_cell``
   metres). A cell whose lowest candidate rises above the lowest of its 3 x 3 neighbours by
   more than ``tan(candidate_slope_deg) * ground_cell * sqrt(2) + rise_tolerance`` sees only
   an object (a wall whose foot is occluded) and is rejected; rejected and empty cells take
   the value of the nearest accepted cell (0, the ground under the robot, when none is).
3. **Ceiling**: points more than ``ceiling_height`` above ``g`` (set it above the robot's
   height: what lies higher can neither be stepped on nor hit).
4. **Ground**: in each costmap cell, the points within ``ground_band`` of the cell's lowest
   non-ceiling point: the surface a foot would stand on. The tops of boxes and steps are
   ground too, so the elevation map (and the step cost) sees them; under a table the floor is
   ground and the table top an obstacle.
5. **Obstacle**: every other point. Its ``height`` above the cell's lowest point is what the
   collision cost compares with the robot's body clearance and height.
6. **Columns**: a cell holding obstacle points below the ceiling height holds a structure that
   reaches into the robot's height (a wall, a pillar, a car); its points above the ceiling
   height belong to it and are obstacles too. Ceiling keeps the points over free space.

Every per-point step is a vectorized scatter (``np.minimum.at``) or gather; the grid steps
are scipy.ndimage filters.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from riskcvar.grid import GridSpec

GROUND, OBSTACLE, CEILING = 0, 1, 2
CLASS_NAMES = ("ground", "obstacle", "ceiling")


@dataclass(frozen=True)
class SegmentationConfig:
    """Parameters of the grid-based segmentation (metres, degrees); see the module docstring."""

    candidate_height: float = 0.5
    candidate_slope_deg: float = 35.0
    ground_cell: float = 1.0
    rise_tolerance: float = 0.3
    ceiling_height: float = 1.2
    ground_band: float = 0.15

    def __post_init__(self) -> None:
        if self.ground_cell <= 0 or self.ground_band <= 0 or self.ceiling_height <= 0:
            raise ValueError(f"ground_cell, ground_band and ceiling_height must be > 0: {self}")
        if not 0 <= self.candidate_slope_deg < 90:
            raise ValueError(f"candidate_slope_deg must lie in [0, 90): {self}")


@dataclass
class Segmentation:
    """Per-point classes and heights, and the grids they came from.

    ``labels`` (N,) uint8 GROUND / OBSTACLE / CEILING; ``height`` (N,) float32, metres above
    the point's cell floor (ceiling points: above the local ground surface); ``floor`` (H, W)
    the lowest non-ceiling point per cell (NaN where none); ``ground_surface`` (H, W) the local
    ground surface estimate ``g`` at each cell.
    """

    labels: np.ndarray
    height: np.ndarray
    floor: np.ndarray
    ground_surface: np.ndarray


@dataclass
class ObstaclePoints:
    """What the collision cost needs: obstacle points as (flat cell index, height above the
    ground there, age). Build it from a segmentation, or directly (a simulator's truth) with
    ``from_xyz``."""

    grid: GridSpec
    cells: np.ndarray
    height: np.ndarray
    age: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.cells = np.asarray(self.cells, dtype=np.int64).reshape(-1)
        self.height = np.asarray(self.height, dtype=np.float32).reshape(-1)
        if len(self.cells) != len(self.height):
            raise ValueError("ObstaclePoints: cells and height differ in length")
        n = self.grid.size * self.grid.size
        if len(self.cells) and (self.cells.min() < 0 or self.cells.max() >= n):
            raise ValueError(f"ObstaclePoints: cell indices outside the {self.grid.shape} grid")

    @staticmethod
    def from_xyz(xyz: np.ndarray, ground: np.ndarray | float, grid: GridSpec) -> ObstaclePoints:
        """Obstacle points (N, 3) in the robot frame with the ground height under each (a
        scalar, an (N,) array, or an (H, W) map looked up at each point); points outside the
        grid are left out."""
        xyz = np.asarray(xyz, dtype=np.float64).reshape(-1, 3)
        row, col, inside = grid.cell_of(xyz)
        cells = row * grid.size + col
        ground = np.asarray(ground, dtype=np.float64)
        if ground.shape == grid.shape:
            ground = ground.reshape(-1)[np.where(inside, cells, 0)]
        height = xyz[:, 2] - np.broadcast_to(ground, (len(xyz),))
        return ObstaclePoints(grid, cells[inside], height[inside])

    def count(self, low: float, high: float) -> np.ndarray:
        """(H, W) number of obstacle points with ``low <= height <= high`` in each cell."""
        band = (self.height >= low) & (self.height <= high)
        n = self.grid.size * self.grid.size
        return np.bincount(self.cells[band], minlength=n).reshape(self.grid.shape)


def segment(
    xyz: np.ndarray, cells: np.ndarray, grid: GridSpec, cfg: SegmentationConfig
) -> Segmentation:
    """Classify points (N, 3) in the robot frame, all inside ``grid``; ``cells`` (N,) are their
    flat cell indices ``row * size + col``."""
    z = xyz[:, 2]
    g, coarse = _ground_surface(xyz, grid, cfg)
    gz = g[coarse]
    ceiling = (z - gz) > cfg.ceiling_height

    n_cells = grid.size * grid.size
    floor = np.full(n_cells, np.inf, dtype=np.float32)
    below = ~ceiling
    np.minimum.at(floor, cells[below], z[below])
    height = (z - floor[cells]).astype(np.float32)  # -inf in cells of ceiling points only
    labels = np.where(height <= cfg.ground_band, GROUND, OBSTACLE).astype(np.uint8)
    labels[ceiling] = CEILING
    column = np.bincount(cells[labels == OBSTACLE], minlength=n_cells) > 0
    overhead = ceiling & ~column[cells]
    labels[ceiling & ~overhead] = OBSTACLE
    height[overhead] = (z - gz)[overhead]

    floor[~np.isfinite(floor)] = np.nan
    surface = _surface_at_cells(g, grid, cfg)
    return Segmentation(labels, height, floor.reshape(grid.shape), surface)


def _coarse_shape(grid: GridSpec, cfg: SegmentationConfig) -> int:
    return max(1, math.ceil(grid.extent / cfg.ground_cell - 1e-9))


def _ground_surface(
    xyz: np.ndarray, grid: GridSpec, cfg: SegmentationConfig
) -> tuple[np.ndarray, np.ndarray]:
    """(flat coarse ground surface g, each point's coarse cell index): steps 1 and 2."""
    nc = _coarse_shape(grid, cfg)
    x0, y0 = grid.origin
    inv = np.float32(1.0 / cfg.ground_cell)
    ci = np.minimum(((xyz[:, 1] - np.float32(y0)) * inv).astype(np.int32), nc - 1)
    cj = np.minimum(((xyz[:, 0] - np.float32(x0)) * inv).astype(np.int32), nc - 1)
    coarse = ci * nc + cj  # points are inside the grid: indices >= 0
    tan = math.tan(math.radians(cfg.candidate_slope_deg))
    rise = xyz[:, 2] - np.float32(cfg.candidate_height)  # the cone, without a square root:
    cand = (rise <= 0) | (rise * rise <= np.float32(tan * tan) * (xyz[:, 0] ** 2 + xyz[:, 1] ** 2))

    low = np.full(nc * nc, np.inf, dtype=np.float32)
    np.minimum.at(low, coarse[cand], xyz[cand, 2])
    low = low.reshape(nc, nc)
    neighbours = ndimage.minimum_filter(low, size=3, mode="nearest")
    max_rise = tan * cfg.ground_cell * math.sqrt(2.0) + cfg.rise_tolerance
    with np.errstate(invalid="ignore"):  # inf - inf in empty neighbourhoods
        accepted = np.isfinite(low) & (low - neighbours <= max_rise)
    if not accepted.any():
        return np.zeros(nc * nc, dtype=np.float32), coarse
    if not accepted.all():
        idx = ndimage.distance_transform_edt(~accepted, return_distances=False, return_indices=True)
        low = low[idx[0], idx[1]]
    return low.reshape(-1), coarse


def _surface_at_cells(g: np.ndarray, grid: GridSpec, cfg: SegmentationConfig) -> np.ndarray:
    """The coarse surface looked up at every costmap cell centre (for pictures and users)."""
    nc = _coarse_shape(grid, cfg)
    x, y = grid.centres()
    x0, y0 = grid.origin
    ci = np.clip(((y - y0) / cfg.ground_cell).astype(np.int64), 0, nc - 1)
    cj = np.clip(((x - x0) / cfg.ground_cell).astype(np.int64), 0, nc - 1)
    return g.reshape(nc, nc)[ci, cj].astype(np.float32)
