"""One entry point from a robot-frame point cloud to every map product.

``build_map`` orchestrates the kernels (segmentation, elevation fusion, features, voxels; each
in its own module, elevation_mapping_cupy style) and is what simulation, training data and
deployment all call, on simulated and on real scans alike. The cost follows from its products:
``riskcvar.cost.costmap(products.elevation, products.obstacles, cost_cfg)``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from riskcvar.channels import VoxelSpec
from riskcvar.grid import GridSpec
from riskcvar.io.bounds import check_cloud
from riskcvar.io.pointcloud import PointCloud, norms, sanitize
from riskcvar.mapping.elevation import ElevationConfig, ElevationMap, fuse_ground
from riskcvar.mapping.features import FeatureConfig, bev_features, voxel_grid, voxel_shape
from riskcvar.mapping.segmentation import (
    GROUND,
    OBSTACLE,
    ObstaclePoints,
    Segmentation,
    SegmentationConfig,
    segment,
)


@dataclass(frozen=True)
class MappingConfig:
    """Everything the mapping does, by part; ``conf/mapping/*.yaml`` hold what differs.

    The default grid is 160 x 160 cells of 0.25 m (40 m); the paper's is 400 x 400 at 0.1 m
    (``grid: {size: 400, resolution: 0.1}``), the same 40 m.
    """

    grid: GridSpec = field(default_factory=GridSpec)
    segmentation: SegmentationConfig = field(default_factory=SegmentationConfig)
    elevation: ElevationConfig = field(default_factory=ElevationConfig)
    features: FeatureConfig = field(default_factory=FeatureConfig)
    voxels: VoxelSpec = field(default_factory=VoxelSpec)
    #: the robot's position uncertainty (m) that the elevation variance carries; the training
    #: data's maps and a deployed model's must carry the same
    pose_sigma: float = 0.05

    def __post_init__(self) -> None:
        if not (math.isfinite(self.pose_sigma) and self.pose_sigma >= 0):
            raise ValueError(f"mapping.pose_sigma must be finite and >= 0, got {self.pose_sigma}")
        voxel_shape(self.grid, self.voxels)  # the voxel grid must tile the costmap's extent


@dataclass
class MapProducts:
    """What ``build_map`` makes of a cloud.

    ``cloud``: the points inside the grid (robot frame), which every per-point array follows;
    ``cells`` (N,) their flat cell index ``row * size + col``; ``segmentation`` per-point labels
    and heights; ``elevation`` the 2.5-D map; ``obstacles`` the collision cost's input;
    ``features`` (10, H, W) and ``voxels`` (C, n, n) float32, None when not asked for.
    """

    grid: GridSpec
    cloud: PointCloud
    cells: np.ndarray
    segmentation: Segmentation
    elevation: ElevationMap
    obstacles: ObstaclePoints
    features: np.ndarray | None = None
    voxels: np.ndarray | None = None

    @property
    def labels(self) -> np.ndarray:
        return self.segmentation.labels


def build_map(
    cloud: PointCloud,
    cfg: MappingConfig,
    pose_sigma: float | None = None,
    *,
    features: bool = True,
    voxels: bool = True,
    timings: dict[str, float] | None = None,
) -> MapProducts:
    """Segment, fuse and featurise a cloud in the robot frame (``riskcvar.io.pointcloud``).

    ``pose_sigma`` (m) is the robot's position uncertainty, which the elevation variance
    carries (None: the config's ``pose_sigma``). Points outside the grid are left out; NaN /
    inf points are dropped with a warning, and so are points outside the physical bounds
    (``riskcvar.io.bounds.check_cloud``, unless the cloud is already ``checked``): a cloud
    that is mostly such points is an ``InputError``, as it is for the commands.
    ``features=False`` / ``voxels=False`` skip what a caller (a label realisation) does not need.
    An empty cloud gives an all-unknown map. ``timings``, when given, receives each stage's
    wall time in seconds (prepare, segmentation, elevation, features, voxels) and, under
    ``<stage>_cpu``, its CPU time.
    """
    clock = _Clock(timings)
    grid = cfg.grid
    cloud = check_cloud(sanitize(cloud, source="build_map"), source="build_map")
    row, col, inside = grid.cell_of(cloud.xyz)
    if not inside.all():
        keep = np.flatnonzero(inside)
        cloud = cloud.select(keep)
        row, col = row[keep], col[keep]
    cells = row * grid.size + col
    xyz = cloud.xyz
    clock.lap("prepare")
    seg = segment(xyz, cells, grid, cfg.segmentation)
    clock.lap("segmentation")

    ground = seg.labels == GROUND
    ranges = cloud.ranges if cloud.ranges is not None else norms(xyz)
    age = cloud.age
    elevation = fuse_ground(
        cells[ground],
        xyz[ground, 2],
        ranges[ground],
        None if age is None else age[ground],
        grid,
        cfg.elevation,
        cfg.pose_sigma if pose_sigma is None else pose_sigma,
    )
    obstacle = seg.labels == OBSTACLE
    obstacles = ObstaclePoints(
        grid, cells[obstacle], seg.height[obstacle], None if age is None else age[obstacle]
    )
    clock.lap("elevation")
    bev = bev_features(xyz, cells, seg.labels, age, elevation, cfg.features) if features else None
    clock.lap("features")
    vox = voxel_grid(xyz, cloud.intensity, grid, cfg.voxels) if voxels else None
    clock.lap("voxels")
    return MapProducts(grid, cloud, cells, seg, elevation, obstacles, bev, vox)


class _Clock:
    """Stage wall times (``name``) and CPU times (``name_cpu``) into a dict, or nowhere. On a
    shared machine the CPU time is the steadier figure."""

    def __init__(self, out: dict[str, float] | None) -> None:
        self.out, self.last = out, (time.perf_counter(), time.process_time())

    def lap(self, name: str) -> None:
        if self.out is not None:
            now = (time.perf_counter(), time.process_time())
            self.out[name] = now[0] - self.last[0]
            self.out[f"{name}_cpu"] = now[1] - self.last[1]
            self.last = now
