"""Where the robot should plan to: positions of its recorded traverse ahead of it, and a few
beside them.

The recorded traverse is where the robot really went, so its positions are goals a planner
should reach; goals beside it (``PlanConfig.lateral_offsets``) ask the costmap about ground the
robot did not walk. A goal must lie on a cell the robot has seen (its costmap says something
there) that the truth does not forbid; whether it can be reached at all is for the oracle
planner to say (``riskcvar.plan.run``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from riskcvar.grid import GridSpec
from riskcvar.plan.config import PlanConfig


@dataclass(frozen=True)
class Goal:
    """A goal cell (row, col), its ``kind`` (``ahead`` / ``lateral``) and its straight-line
    distance from the robot (m)."""

    row: int
    col: int
    kind: str
    distance: float

    @property
    def cell(self) -> tuple[int, int]:
        return (self.row, self.col)


def traverse_ahead(manifest: pd.DataFrame, index: int, map_frame: np.ndarray) -> np.ndarray:
    """(N, 2) x, y in sample ``index``'s map frame of the true positions of the later samples
    of the same traverse (environment and world), in time order."""
    row = manifest.iloc[index]
    traverse = (manifest["environment"] == row["environment"]) & (manifest["world"] == row["world"])
    same = manifest[traverse & (manifest["time"] > row["time"])].sort_values("time")
    world = np.c_[same[["x", "y", "z"]].to_numpy(np.float64), np.ones(len(same))]
    return (world @ np.linalg.inv(map_frame).T)[:, :2]


def select_goals(
    ahead: np.ndarray, eligible: np.ndarray, grid: GridSpec, cfg: PlanConfig
) -> list[Goal]:
    """Goals from the traverse ahead ``ahead`` (N, 2; x, y in the map frame, in time order) on
    cells where ``eligible`` (H, W) holds: up to ``cfg.ahead_goals`` traverse positions at
    least ``cfg.min_goal_distance`` away, spread along it and ending with the farthest one
    before the traverse leaves the grid, then the lateral goals beside each of them."""
    ahead = np.asarray(ahead, np.float64).reshape(-1, 2)
    rows, cols, inside = grid.cell_of(ahead)
    leaves = np.flatnonzero(~inside)
    n = leaves[0] if leaves.size else len(ahead)
    dist = np.hypot(ahead[:n, 0], ahead[:n, 1])
    ok = [i for i in range(n) if dist[i] >= cfg.min_goal_distance and eligible[rows[i], cols[i]]]
    if not ok:
        return []
    pick = sorted({ok[j] for j in np.linspace(len(ok) - 1, 0, cfg.ahead_goals).round().astype(int)})
    goals: list[Goal] = []
    for i in pick:
        if (rows[i], cols[i]) not in {g.cell for g in goals}:
            goals.append(Goal(int(rows[i]), int(cols[i]), "ahead", float(dist[i])))
    cx, cy = grid.centres()
    beside = eligible & (np.hypot(cx, cy) >= cfg.min_goal_distance)
    for i in pick:
        heading = ahead[i] - (ahead[i - 1] if i > 0 else np.zeros(2))
        if np.hypot(*heading) < 1e-6:  # the robot stood still: the direction from it
            heading = ahead[i]
        heading = heading / max(np.hypot(*heading), 1e-12)
        normal = np.array([-heading[1], heading[0]])
        for offset in cfg.lateral_offsets:
            cell = snap(ahead[i] + offset * normal, beside, grid, cfg.snap_radius)
            if cell is not None and cell not in {g.cell for g in goals}:
                x, y = cell_centre(cell, grid)
                goals.append(Goal(cell[0], cell[1], "lateral", float(np.hypot(x, y))))
    return goals


def cell_centre(cell: tuple[int, int], grid: GridSpec) -> tuple[float, float]:
    """(x, y) of a cell's centre in the map frame."""
    x0, y0 = grid.origin
    return (x0 + (cell[1] + 0.5) * grid.resolution, y0 + (cell[0] + 0.5) * grid.resolution)


def snap(
    xy: np.ndarray, eligible: np.ndarray, grid: GridSpec, radius: float
) -> tuple[int, int] | None:
    """The eligible cell nearest to the point ``xy`` whose centre lies within ``radius`` (m),
    or None."""
    cx, cy = grid.centres()
    d = np.hypot(cx - xy[0], cy - xy[1])
    d = np.where(eligible & (d <= radius + 1e-9), d, np.inf)
    if not np.isfinite(d).any():
        return None
    r, c = np.unravel_index(int(np.argmin(d)), d.shape)
    return (int(r), int(c))
