"""Network inputs: the paper's (10, H, W) BEV features and the LinkNet voxel grid.

Both follow the contract in ``riskcvar.channels``: raw physical units (metres, point counts),
the models normalise. BEV channels, in ``FEATURE_CHANNELS`` order:

* ``elevation``: the elevation map's mean (m);
* ``n_points``: every point in the cell's column (ceiling points included: a low ceiling is
  information);
* ``obstacle``: obstacle points weighted ``exp(-age / obstacle_decay_s)`` (older points
  weaker, the paper's "older points have a lower intensity"; weight 1 without ages);
* ``hbin_0`` .. ``hbin_4``: points with ``z - elevation`` in
  ``[hbin_start + k * hbin_size, hbin_start + (k + 1) * hbin_size)``: 0.1 m bins starting
  just below the ground, so the ground's own points (with their noise) land in bin 0;
* ``distance``: the cell centre's distance from the robot (m);
* ``known``: the elevation map's known mask (0/1).

Unknown cells are 0 in every channel.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from riskcvar.channels import FEATURE_CHANNELS, N_FEATURES, VoxelSpec
from riskcvar.grid import GridSpec
from riskcvar.mapping.elevation import ElevationMap
from riskcvar.mapping.segmentation import OBSTACLE

N_HBINS = sum(name.startswith("hbin_") for name in FEATURE_CHANNELS)
_CH = {name: i for i, name in enumerate(FEATURE_CHANNELS)}


@dataclass(frozen=True)
class FeatureConfig:
    """Height bins relative to the elevation (m) and the obstacle age decay (s; 0: none)."""

    hbin_start: float = -0.05
    hbin_size: float = 0.1
    obstacle_decay_s: float = 10.0

    def __post_init__(self) -> None:
        if self.hbin_size <= 0 or self.obstacle_decay_s < 0:
            raise ValueError(f"hbin_size must be > 0 and obstacle_decay_s >= 0: {self}")


def bev_features(
    xyz: np.ndarray,
    cells: np.ndarray,
    labels: np.ndarray,
    age: np.ndarray | None,
    elevation: ElevationMap,
    cfg: FeatureConfig,
) -> np.ndarray:
    """(N_FEATURES, H, W) float32 features of points (N, 3) in flat cells ``cells``."""
    grid = elevation.grid
    n = grid.size * grid.size
    out = np.zeros((N_FEATURES, n), dtype=np.float32)
    known = elevation.known.reshape(-1)
    mean = np.where(known, elevation.mean.reshape(-1), 0.0).astype(np.float32)
    out[_CH["elevation"]] = mean
    out[_CH["n_points"]] = np.bincount(cells, minlength=n)

    obstacle = labels == OBSTACLE
    if age is not None and cfg.obstacle_decay_s > 0:
        weight = np.exp(-age[obstacle] / np.float32(cfg.obstacle_decay_s)).astype(np.float32)
        np.add.at(out[_CH["obstacle"]], cells[obstacle], weight)
    else:
        out[_CH["obstacle"]] = np.bincount(cells[obstacle], minlength=n)

    k = np.floor((xyz[:, 2] - mean[cells] - cfg.hbin_start) / cfg.hbin_size)
    inbin = known[cells] & (k >= 0) & (k < N_HBINS)
    hbins = np.bincount(k[inbin].astype(np.int64) * n + cells[inbin], minlength=N_HBINS * n)
    first = _CH["hbin_0"]
    out[first : first + N_HBINS] = hbins.reshape(N_HBINS, n)

    x, y = grid.centres()
    out[_CH["distance"]] = np.hypot(x, y).reshape(-1)
    out[_CH["known"]] = known
    out *= known
    return out.reshape(N_FEATURES, *grid.shape)


def voxel_shape(grid: GridSpec, spec: VoxelSpec) -> tuple[int, int, int]:
    """(n_channels, n, n): ``n = extent / voxel_size`` voxels over the costmap's extent."""
    n = grid.extent / spec.voxel_size
    if abs(n - round(n)) > 1e-6 or round(n) < 1:
        raise ValueError(
            f"the grid's extent {grid.extent} m is not a whole number of {spec.voxel_size} m "
            "voxels: change voxels.voxel_size or the grid"
        )
    if spec.n_layers < 1:
        raise ValueError(f"voxel layers need z_max > z_min + voxel_size: {spec}")
    return (spec.n_channels, round(n), round(n))


def voxel_grid(
    xyz: np.ndarray, intensity: np.ndarray | None, grid: GridSpec, spec: VoxelSpec
) -> np.ndarray:
    """The LinkNet input (``VoxelSpec.n_channels``, n, n) float32, aligned with the costmap
    grid (same origin, ``[row, col] = [y, x]``): per height layer (z from ``z_min`` in the
    robot frame) the mean intensity of the voxel's points that have one (0 when none: empty,
    no intensities, or NaN ones only), then, with ``spec.occupancy``, each layer's point
    count."""
    _, n, _ = voxel_shape(grid, spec)
    layers = spec.n_layers
    x0, y0 = grid.origin
    col = np.floor((xyz[:, 0] - x0) / spec.voxel_size).astype(np.int64)
    row = np.floor((xyz[:, 1] - y0) / spec.voxel_size).astype(np.int64)
    lay = np.floor((xyz[:, 2] - spec.z_min) / spec.voxel_size).astype(np.int64)
    ok = (row >= 0) & (row < n) & (col >= 0) & (col < n) & (lay >= 0) & (lay < layers)
    flat = (lay[ok] * n + row[ok]) * n + col[ok]
    count = np.bincount(flat, minlength=layers * n * n).astype(np.float32)
    mean_int = np.zeros(layers * n * n, dtype=np.float32)
    if intensity is not None:
        value = intensity[ok].astype(np.float32)
        measured = np.isfinite(value)
        if measured.all():
            np.add.at(mean_int, flat, value)
            np.divide(mean_int, count, out=mean_int, where=count > 0)
        else:  # NaN: not reported by the sensor, not counted in the mean
            np.add.at(mean_int, flat[measured], value[measured])
            n_measured = np.bincount(flat[measured], minlength=layers * n * n)
            np.divide(mean_int, n_measured, out=mean_int, where=n_measured > 0)
    parts = [mean_int, count] if spec.occupancy else [mean_int]
    return np.concatenate(parts).reshape(spec.n_channels, n, n)
