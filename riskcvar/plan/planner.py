"""Minimum-cost paths on a costmap grid, with scikit-image's ``graph.MCP_Geometric``.

A costmap becomes per-metre cell costs ``eps + cost`` (``plan_costs``): forbidden cells (cost
at or above the lethal threshold, and unknown cells unless they get a fixed cost) are +inf,
which MCP never enters. MCP_Geometric moves between the 8 neighbours of a cell and charges a
move half the cost of each end per unit of length (a diagonal is sqrt 2 long), so a path's cost
is the line integral of the cell costs. One search from the robot's cell reaches every goal
(``plan``); a goal it cannot reach gets no path. Arrays are ``[row, col] = [y, x]``
(``riskcvar.grid``); a path is an (N, 2) array of (row, col) from the start to the goal.
"""

from __future__ import annotations

import math

import numpy as np
from scipy import ndimage
from skimage.graph import MCP_Geometric

from riskcvar.plan.config import PlanConfig


def disk(radius_cells: float) -> np.ndarray:
    """Boolean disk of cells whose centres lie within ``radius_cells`` of the middle one."""
    k = math.floor(radius_cells + 1e-9)
    yy, xx = np.mgrid[-k : k + 1, -k : k + 1]
    return yy**2 + xx**2 <= radius_cells**2 + 1e-9


def dilate(cost: np.ndarray, radius_cells: float) -> np.ndarray:
    """Each known cell's cost raised to the largest known cost within ``radius_cells`` (a
    robot of that radius centred there touches all of them); unknown (NaN) cells stay unknown
    and lend nothing to their neighbours."""
    if radius_cells <= 0:
        return cost
    known = np.isfinite(cost)
    filled = np.where(known, cost, -np.inf)
    out = ndimage.maximum_filter(filled, footprint=disk(radius_cells), mode="constant",
                                 cval=-np.inf)  # fmt: skip
    return np.where(known, out, cost)


def plan_costs(
    cost: np.ndarray, known: np.ndarray, cfg: PlanConfig, resolution: float
) -> np.ndarray:
    """Per-metre cell costs for MCP: ``eps + max(cost, 0)`` on known cells, +inf where
    forbidden (cost >= ``cfg.lethal``; unknown cells unless ``cfg.unknown`` gives their cost).
    ``cost`` (H, W) may hold NaN on unknown cells; ``known`` (H, W) says which cells are."""
    cost = np.asarray(cost, np.float64)
    known = np.asarray(known, bool) & np.isfinite(cost)
    cost = dilate(np.where(known, cost, np.nan), cfg.footprint_radius / resolution)
    out = np.full(cost.shape, np.inf)
    free = known & (cost < cfg.lethal)
    out[free] = cfg.eps + np.maximum(cost[free], 0.0)
    if cfg.unknown is not None:
        out[~known] = cfg.eps + cfg.unknown
    return out


def plan(
    costs: np.ndarray, start: tuple[int, int], goals: list[tuple[int, int]]
) -> list[np.ndarray | None]:
    """The minimum-cost path from ``start`` to each goal over ``plan_costs`` output, or None
    where a goal is unreachable. The robot's own cell is never forbidden: it stands there."""
    costs = np.array(costs, np.float64)
    if not np.isfinite(costs[start]):
        finite = costs[np.isfinite(costs)]
        costs[start] = finite.max() if finite.size else 1.0
    if not goals:
        return []
    mcp = MCP_Geometric(costs, fully_connected=True)
    cumulative, _ = mcp.find_costs([start], ends=list(goals), find_all_ends=True)
    out: list[np.ndarray | None] = []
    for goal in goals:
        if not np.isfinite(cumulative[goal]):
            out.append(None)
            continue
        out.append(np.asarray(mcp.traceback(goal), np.int64).reshape(-1, 2))
    return out


def path_length(path: np.ndarray, resolution: float) -> float:
    """Length of a cell path in metres (axial steps ``resolution``, diagonal ones sqrt 2 x)."""
    if len(path) < 2:
        return 0.0
    return float(np.hypot(*np.diff(path, axis=0).T).sum() * resolution)
