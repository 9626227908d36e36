"""The truth around the robot, straight from the world's geometry (no sensor, no drift): the
ground a foot stands on per costmap cell, and the cells where the body would hit something.

It mirrors what the mapping pipeline estimates from points, so the truth cost and the mapped
cost are the same function of comparable inputs: per cell, the elevation is the mean of the
surface samples within ``ground_band`` of the cell's lowest one (the mapping's ground points),
and a cell is blocked where the surface rises above ``body_clearance`` over that ground (a
wall, a pillar, a desk: the mapping's obstacle points between the belly and the robot's
height), where the ceiling hangs lower than the robot, or in solid rock.
"""

from __future__ import annotations

import numpy as np

from riskcvar.grid import GridSpec
from riskcvar.sim.world import SOLID_HEADROOM, World


def cell_samples(
    map_frame: np.ndarray, grid: GridSpec, subsamples: int
) -> tuple[np.ndarray, np.ndarray]:
    """World (x, y) of ``subsamples`` x ``subsamples`` points in every costmap cell, shaped
    (H, W, s*s, 2), and the map frame's origin height."""
    s = subsamples
    off = (np.arange(s) + 0.5) / s - 0.5
    ox, oy = np.meshgrid(off, off, indexing="xy")
    cx, cy = grid.centres()
    px = cx[..., None] + grid.resolution * ox.ravel()
    py = cy[..., None] + grid.resolution * oy.ravel()
    r = map_frame[:2, :2]
    wx = map_frame[0, 3] + r[0, 0] * px + r[0, 1] * py
    wy = map_frame[1, 3] + r[1, 0] * px + r[1, 1] * py
    return np.stack([wx, wy], -1), float(map_frame[2, 3])


def truth_maps(
    world: World,
    map_frame: np.ndarray,
    grid: GridSpec,
    body_clearance: float,
    robot_height: float,
    ground_band: float = 0.15,
    subsamples: int = 3,
) -> tuple[np.ndarray, np.ndarray]:
    """(elevation (H, W) in the robot frame, blocked (H, W) bool) for the gravity-aligned
    robot frame ``map_frame`` (world_T_map). Every cell is known: rock is blocked."""
    xy, z0 = cell_samples(map_frame, grid, subsamples)
    z = world.elevation(xy) - z0
    room = world.headroom(xy)
    low = z.min(axis=-1, keepdims=True)
    foot = z <= low + ground_band
    elevation = (z * foot).sum(-1) / foot.sum(-1)
    rise = z.max(axis=-1) - elevation
    rock = (room <= SOLID_HEADROOM).mean(axis=-1) > 0.5
    low_roof = np.where(room > SOLID_HEADROOM, room, np.inf).min(axis=-1) < robot_height
    blocked = rock | low_roof | (rise > body_clearance)
    return elevation.astype(np.float32), blocked
