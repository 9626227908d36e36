"""The probabilistic 2.5-D elevation map: per-cell fusion of ground points.

Each cell holds a Gaussian belief N(mean, var) of the ground height. A ground point i is a
measurement ``z_i = h + e_i + c`` of the cell's height h with

* independent noise ``e_i``, ``s_i^2 = sensor_sigma^2 + (range_sigma * r_i)^2``: the
  sensor's ranging noise and the beam footprint, both growing with the range r_i;
* a correlated part ``c``, ``c_i^2 = pose_sigma^2 + (r_i * tan(attitude_sigma_deg))^2 +
  (drift_sigma * age_i)^2``: the robot's position error, its roll/pitch error (a tilt lifts
  far points more) and odometry drift since the point was measured. Points share it, so
  fusing more of them does not shrink it.

With weights ``w_i = 1 / (s_i^2 + c_i^2)`` the fused cell is

    mean = sum w_i z_i / sum w_i
    var  = sum w_i^2 s_i^2 / (sum w_i)^2 + (sum w_i c_i / sum w_i)^2

which for c = 0 is exactly the result of sequential scalar Kalman updates of a static height
(the inverse-variance mean). **Outliers**: a first pass fuses all ground points; points
further than ``gate_sigma * sqrt(s_i^2 + var_1)`` from that first mean are dropped and the
cell fused again (a cell whose points would all go keeps its first-pass belief). Cells with
at least ``min_points`` fused points are known.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from riskcvar.grid import GridSpec


@dataclass(frozen=True)
class ElevationConfig:
    """Point noise model and fusion (metres, degrees, seconds); see the module docstring."""

    sensor_sigma: float = 0.03
    range_sigma: float = 0.002
    attitude_sigma_deg: float = 0.1
    drift_sigma: float = 0.0
    gate_sigma: float = 3.0
    min_points: int = 1

    def __post_init__(self) -> None:
        if self.sensor_sigma <= 0:
            raise ValueError(f"sensor_sigma must be > 0 (it bounds the weights): {self}")
        if min(self.range_sigma, self.attitude_sigma_deg, self.drift_sigma) < 0:
            raise ValueError(f"noise parameters must be >= 0: {self}")
        if self.gate_sigma <= 0 or self.min_points < 1:
            raise ValueError(f"gate_sigma must be > 0 and min_points >= 1: {self}")


@dataclass
class ElevationMap:
    """Ground height belief per cell: ``mean`` and ``var`` (H, W) float32, NaN where unknown;
    ``count`` (H, W) the number of fused points; ``known`` (H, W) bool."""

    grid: GridSpec
    mean: np.ndarray
    var: np.ndarray
    count: np.ndarray
    known: np.ndarray

    @staticmethod
    def from_heightmap(
        grid: GridSpec,
        height: np.ndarray,
        var: np.ndarray | float = 0.0,
        known: np.ndarray | None = None,
    ) -> ElevationMap:
        """A map built directly (e.g. a simulator's truth, raycast straight down): ``height``
        (H, W) with NaN or ``known`` False where there is no ground; ``var`` defaults to 0."""
        height = np.asarray(height, dtype=np.float32)
        if height.shape != grid.shape:
            raise ValueError(f"height has shape {height.shape}, the grid {grid.shape}")
        known = (
            np.isfinite(height) if known is None else np.asarray(known, bool) & np.isfinite(height)
        )
        var = np.broadcast_to(np.asarray(var, dtype=np.float32), grid.shape)
        if (var[known] < 0).any() or not np.isfinite(var[known]).all():
            raise ValueError("var must be finite and >= 0 where the map is known")
        return ElevationMap(
            grid,
            np.where(known, height, np.nan).astype(np.float32),
            np.where(known, var, np.nan).astype(np.float32),
            known.astype(np.int32),
            known,
        )


def point_variances(
    ranges: np.ndarray, age: np.ndarray | None, cfg: ElevationConfig, pose_sigma: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """(independent s_i^2, correlated c_i^2) height variances of points, float64."""
    r = ranges.astype(np.float64)
    indep = cfg.sensor_sigma**2 + (cfg.range_sigma * r) ** 2
    corr = pose_sigma**2 + (r * math.tan(math.radians(cfg.attitude_sigma_deg))) ** 2
    if age is not None and cfg.drift_sigma > 0:
        corr = corr + (cfg.drift_sigma * age.astype(np.float64)) ** 2
    return indep, corr


def _fuse(cells: np.ndarray, z: np.ndarray, indep: np.ndarray, corr: np.ndarray, n: int):
    """Per-cell sums (w, w z, w^2 s^2, w c) of the points given, and their count."""
    w = 1.0 / (indep + corr)
    sums = np.zeros((4, n))
    np.add.at(sums[0], cells, w)
    np.add.at(sums[1], cells, w * z)
    np.add.at(sums[2], cells, w * w * indep)
    np.add.at(sums[3], cells, w * np.sqrt(corr))
    return sums, np.bincount(cells, minlength=n)


def _belief(sums: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = sums[1] / sums[0]
        var = sums[2] / sums[0] ** 2 + (sums[3] / sums[0]) ** 2
    return mean, var


def fuse_ground(
    cells: np.ndarray,
    z: np.ndarray,
    ranges: np.ndarray,
    age: np.ndarray | None,
    grid: GridSpec,
    cfg: ElevationConfig,
    pose_sigma: float = 0.0,
) -> ElevationMap:
    """Fuse ground points (flat cell indices ``cells``, heights ``z``, sensor ``ranges``,
    ``age`` or None) into an elevation map; ``pose_sigma`` is the robot's position std (m)."""
    if pose_sigma < 0 or not math.isfinite(pose_sigma):
        raise ValueError(f"pose_sigma must be finite and >= 0, got {pose_sigma}")
    n = grid.size * grid.size
    z = z.astype(np.float64)
    indep, corr = point_variances(ranges, age, cfg, pose_sigma)
    sums1, count1 = _fuse(cells, z, indep, corr, n)
    mean1, _ = _belief(sums1)
    sd_indep1 = np.sqrt(sums1[2][cells]) / sums1[0][cells]  # every point's cell has w > 0
    keep = np.abs(z - mean1[cells]) <= cfg.gate_sigma * np.sqrt(indep + sd_indep1**2)
    if keep.all():
        sums, count = sums1, count1
    else:
        sums, count = _fuse(cells[keep], z[keep], indep[keep], corr[keep], n)
        lost = (count == 0) & (count1 > 0)
        sums[:, lost], count[lost] = sums1[:, lost], count1[lost]
    mean, var = _belief(sums)
    known = count >= cfg.min_points
    shape = grid.shape
    return ElevationMap(
        grid,
        np.where(known, mean, np.nan).astype(np.float32).reshape(shape),
        np.where(known, var, np.nan).astype(np.float32).reshape(shape),
        count.astype(np.int32).reshape(shape),
        known.reshape(shape),
    )
