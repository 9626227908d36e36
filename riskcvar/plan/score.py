"""A planned path judged by what the simulator alone knows: the truth and the K label draws.

* **failure**: the path enters a cell the truth makes lethal (cost >= ``PlanConfig.lethal``),
  or one within ``footprint_radius`` of such a cell (``lethal_zone``); the robot's own cell,
  where it already stands, does not count. With riskcvar's truth cost, every cell within the
  robot's inscribed radius of a truth obstacle is already lethal (its collision component),
  so ``footprint_radius = 0`` counts those too. A diagonal step between two lethal cells
  touches neither (only their shared corner), as the planner's 8-neighbour moves allow;
* **length** (m), to be set against the oracle's path to the same goal;
* the truth's max and summed cost along the path (the sum is the line integral, in cost x m,
  that MCP_Geometric minimises);
* **realised risk**: the CVaR at ``risk_alpha`` over the K draws of the path's max and summed
  cost -- how bad the path is in the worlds the robot could be in. Cells a draw did not see
  are left out of that draw.
"""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np
from scipy import ndimage

from riskcvar.plan.config import PlanConfig
from riskcvar.plan.planner import disk, path_length
from riskcvar.risk import empirical_cvar


def lethal_zone(truth: np.ndarray, cfg: PlanConfig, resolution: float) -> np.ndarray:
    """(H, W) bool: cells whose truth is lethal, grown by the footprint radius."""
    lethal = np.asarray(truth) >= cfg.lethal
    radius = cfg.footprint_radius / resolution
    if radius <= 0:
        return lethal
    return ndimage.binary_dilation(lethal, structure=disk(radius))


def crossings(path: np.ndarray, zone: np.ndarray) -> int:
    """Cells of ``path`` after its first (the robot's own) that lie in ``zone``."""
    return int(zone[path[1:, 0], path[1:, 1]].sum())


def path_values(cost: np.ndarray, path: np.ndarray, resolution: float) -> tuple[Any, Any]:
    """(max, line integral) of ``cost`` (..., H, W) along ``path``, over the leading axes; NaN
    cells are left out (NaN where every cell is)."""
    values = np.asarray(cost, np.float64)[..., path[:, 0], path[:, 1]]
    steps = np.hypot(*np.diff(path, axis=0).T) * resolution if len(path) > 1 else np.zeros(0)
    halves = 0.5 * steps * (np.nan_to_num(values[..., :-1]) + np.nan_to_num(values[..., 1:]))
    seen = np.isfinite(values).any(axis=-1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN draws
        top = np.nanmax(values, axis=-1)
    return top, np.where(seen, halves.sum(axis=-1), np.nan)


def realised_risk(per_draw: np.ndarray, alpha: float) -> float:
    """CVaR at ``alpha`` over the draws that saw the path (NaN when none did)."""
    v = per_draw[np.isfinite(per_draw)]
    return float(empirical_cvar(v, alpha)) if v.size else float("nan")


def score_path(
    path: np.ndarray,
    zone: np.ndarray,
    truth: np.ndarray,
    draws: np.ndarray,
    cfg: PlanConfig,
    resolution: float,
) -> dict[str, float]:
    """The scores of one path (see the module docstring); ``zone`` is ``lethal_zone(truth)``
    and ``draws`` the (K, H, W) label draws, NaN where a draw saw nothing."""
    n = crossings(path, zone)
    truth_max, truth_sum = path_values(truth, path, resolution)
    draw_max, draw_sum = path_values(draws, path, resolution)
    return {
        "failure": float(n > 0),
        "crossings": float(n),
        "length": path_length(path, resolution),
        "truth_max": float(truth_max),
        "truth_sum": float(truth_sum),
        "risk_max": realised_risk(np.atleast_1d(draw_max), cfg.risk_alpha),
        "risk_sum": realised_risk(np.atleast_1d(draw_sum), cfg.risk_alpha),
    }
