"""The handcrafted geometric traversability cost: mean mu and std sigma, 0 safe .. 1 lethal.

After the paper's "Computing Traversability Cost" (Fan et al. 2021, STEP): five components from
the elevation map and the obstacle points, each a linear ramp ``clip((x - safe) / (lethal -
safe), 0, 1)`` of a geometric quantity x (``riskcvar.cost.scaling``). The lethal thresholds are
the robot's limits (``RobotSpec``), the safe ones and the window sizes live in ``CostConfig``.
Windows are squares of half-width ``*_radius`` (at least one cell). Defaults in brackets.

* **slope**: x = the angle ``atan |grad z|`` (deg) of the least-squares plane through the known
  cells of the ``slope_radius`` (0.3 m) window; safe ``slope_safe_deg`` (10), lethal
  ``robot.max_slope_deg`` (30).
* **step**: x = ``max z - min z`` over the ``step_radius`` (0.2 m) window (m); safe
  ``step_safe`` (0.1), lethal ``robot.max_step`` (0.3).
* **roughness**: x = that plane's residual std ``sqrt(RSS / (n - 3))`` (m); safe
  ``roughness_safe`` (0.02), lethal ``roughness_lethal`` (0.1).
* **negative** (drops, unknown below): x = the larger of the drop seen, ``z - min z`` over the
  ``negative_radius`` (0.6 m, about half the body) window, and the largest depth bound of
  unseen ground (``terrain.shadow_depth``) over that window; safe ``negative_safe`` (0.1),
  lethal ``robot.max_drop`` (0.3). The depth bound follows the sensor's line of sight: the
  beam after the one that hit a cell (at ``robot.sensor_beam_spacing_deg`` less) returned
  nothing over the gap of unknown cells beyond it (traced up to ``negative_lookahead``, 3 m),
  so the ground there lies at least ``D tan(theta - dtheta) - (h - z)`` below the cell: ring
  gaps that the beam spacing explains cost nothing, a long gap near the robot does.
* **collision**: x = the distance d (m) from the cell to the nearest cell holding at least
  ``collision_min_points`` (1) obstacle points between ``robot.body_clearance`` (0.3 m) and
  ``robot.height`` (0.8 m) above the ground; cost 1 for ``d <= robot.inscribed_radius``
  (0.25 m: any heading hits), 0 for ``d >= robot.circumscribed_radius`` (0.60 m: none does),
  linear in between.

**mu** combines the components of the elevation mean (the best guess, which is also what a
training label is): ``noisy_or`` ``1 - prod(1 - c_k)`` by default, or ``max``. **sigma**
propagates the elevation variance: each geometric quantity gets a variance (plane fit:
``A^-1 V A^-1``; window extremes ``2 max var`` over the window, a conservative bound; the seen
drop ``var_z + max var``, the depth bound ``(d depth / dz)^2 var_z``; collision is certain),
the ramp's exact Gaussian moments turn it into the component's E[c] and E[c^2], and the
combination's variance follows for independent components. The slope angle's std is
``std(|grad z|) / (1 + |grad z|^2)`` (the derivative of atan). Unknown cells are NaN in mu,
sigma and every component.

The Gaussian VaR / CVaR baseline of the paper is ``CostMap.var(alpha)`` / ``.cvar(alpha)``:
``riskcvar.risk.gaussian_var / gaussian_cvar`` of (mu, sigma), unclipped.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from riskcvar.cost import terrain
from riskcvar.cost.robot import RobotSpec
from riskcvar.cost.scaling import COMBINE, combine, ramp, ramp_moments
from riskcvar.grid import GridSpec
from riskcvar.mapping.elevation import ElevationMap
from riskcvar.mapping.segmentation import ObstaclePoints
from riskcvar.risk import gaussian_cvar, gaussian_var

COMPONENTS = ("slope", "step", "roughness", "negative", "collision")


@dataclass(frozen=True)
class CostConfig:
    """The robot, the safe thresholds and window half-widths (m, deg); see the module table."""

    robot: RobotSpec = field(default_factory=RobotSpec)
    slope_radius: float = 0.3
    slope_safe_deg: float = 10.0
    step_radius: float = 0.2
    step_safe: float = 0.1
    roughness_safe: float = 0.02
    roughness_lethal: float = 0.1
    negative_radius: float = 0.6
    negative_lookahead: float = 3.0
    negative_safe: float = 0.1
    collision_min_points: int = 1
    combine: str = "noisy_or"

    def __post_init__(self) -> None:
        r = self.robot
        pairs = {
            "slope": (self.slope_safe_deg, r.max_slope_deg),
            "step": (self.step_safe, r.max_step),
            "roughness": (self.roughness_safe, self.roughness_lethal),
            "negative": (self.negative_safe, r.max_drop),
        }
        for name, (safe, lethal) in pairs.items():
            if not 0 <= safe < lethal:
                raise ValueError(f"{name}: need 0 <= safe < lethal, got {safe} and {lethal}")
        radii = (self.slope_radius, self.step_radius, self.negative_radius)
        if min(radii) <= 0 or self.negative_lookahead <= 0:
            raise ValueError(f"window radii and negative_lookahead must be > 0: {self}")
        if self.collision_min_points < 1:
            raise ValueError("collision_min_points must be >= 1")
        if self.combine not in COMBINE:
            raise ValueError(f"combine must be one of {COMBINE}, got '{self.combine}'")


@dataclass
class CostMap:
    """``mu``, ``sigma`` (H, W) float32, NaN where unknown (``sigma`` None when skipped);
    ``known`` (H, W) bool; ``components`` the five component costs; ``geometry`` the raw
    quantities they came from (slope_deg, step, roughness, drop in m, obstacle_distance in m,
    plane_valid)."""

    grid: GridSpec
    mu: np.ndarray
    sigma: np.ndarray | None
    known: np.ndarray
    components: dict[str, np.ndarray]
    geometry: dict[str, np.ndarray]

    def var(self, alpha: float | np.ndarray) -> np.ndarray:
        """Gaussian VaR_alpha of (mu, sigma): the handcrafted baseline."""
        return gaussian_var(self.mu, self._sigma(), alpha)

    def cvar(self, alpha: float | np.ndarray) -> np.ndarray:
        """Gaussian CVaR_alpha of (mu, sigma): the handcrafted baseline."""
        return gaussian_cvar(self.mu, self._sigma(), alpha)

    def _sigma(self) -> np.ndarray:
        if self.sigma is None:
            raise ValueError("this CostMap was computed with with_sigma=False")
        return self.sigma


def collision_cells(
    obstacles: ObstaclePoints | np.ndarray | None, grid: GridSpec, cfg: CostConfig
) -> np.ndarray:
    """(H, W) bool: cells holding at least ``collision_min_points`` obstacle points between the
    body clearance and the robot's height above the ground. A bool (H, W) array is taken as
    that answer already (e.g. from a simulator's world geometry); None means no obstacles."""
    if obstacles is None:
        return np.zeros(grid.shape, dtype=bool)
    if isinstance(obstacles, ObstaclePoints):
        if obstacles.grid != grid:
            raise ValueError(f"obstacles are on {obstacles.grid}, the elevation map on {grid}")
        r = cfg.robot
        return obstacles.count(r.body_clearance, r.height) >= cfg.collision_min_points
    blocked = np.asarray(obstacles)
    if blocked.shape != grid.shape or blocked.dtype != bool:
        raise ValueError(
            f"an obstacle grid must be bool {grid.shape}, got {blocked.dtype} {blocked.shape}"
        )
    return blocked


def costmap(
    elevation: ElevationMap,
    obstacles: ObstaclePoints | np.ndarray | None,
    cfg: CostConfig,
    *,
    with_sigma: bool = True,
) -> CostMap:
    """The handcrafted cost of an elevation map and obstacles (module docstring for formulas).

    ``elevation`` may come from ``riskcvar.mapping.build_map`` or be built directly
    (``ElevationMap.from_heightmap``); ``obstacles`` is the map's ``ObstaclePoints``, a bool
    (H, W) grid of collision cells, or None. ``with_sigma=False`` skips the variance
    propagation (labels need only mu; mu is the same either way).
    """
    grid, robot = elevation.grid, cfg.robot
    res = grid.resolution
    known = elevation.known
    z = np.where(known, elevation.mean, 0.0).astype(np.float64)
    var = np.where(known, elevation.var, 0.0).astype(np.float64) if with_sigma else None

    plane = terrain.plane_fit(z, known, var, res, terrain.window_cells(cfg.slope_radius, res))
    slope_deg = np.degrees(np.arctan(plane.slope))

    k_step = terrain.window_cells(cfg.step_radius, res)
    high = terrain.window_max(np.where(known, z, -np.inf), k_step, -np.inf)
    step = np.where(known, high - terrain.window_min(np.where(known, z, np.inf), k_step), 0.0)

    k_neg = terrain.window_cells(cfg.negative_radius, res)
    drop_seen = np.where(known, z - terrain.window_min(np.where(known, z, np.inf), k_neg), 0.0)
    depth, ddepth_dz = terrain.shadow_depth(
        z,
        known,
        grid,
        robot.sensor_height,
        robot.sensor_beam_spacing_deg,
        cfg.negative_lookahead,
    )
    depth = np.where(known, terrain.window_max(depth, k_neg), 0.0)
    drop = np.maximum(drop_seen, depth)

    blocked = collision_cells(obstacles, grid, cfg)
    clearance = terrain.obstacle_distance(blocked, res)
    r_in, r_out = robot.inscribed_radius, robot.circumscribed_radius

    at = np.flatnonzero(known)  # ramps and moments run on known cells only

    def take(a: np.ndarray) -> np.ndarray:
        return a.reshape(-1)[at]

    quantities = {  # name: (x, safe, lethal)
        "slope": (take(slope_deg), cfg.slope_safe_deg, robot.max_slope_deg),
        "step": (take(step), cfg.step_safe, robot.max_step),
        "roughness": (take(plane.roughness), cfg.roughness_safe, cfg.roughness_lethal),
        "negative": (take(drop), cfg.negative_safe, robot.max_drop),
        "collision": (-take(clearance), -r_out, -r_in),
    }
    costs = {name: ramp(q, safe, lethal) for name, (q, safe, lethal) in quantities.items()}
    moments = None
    if with_sigma:
        seen = take(drop_seen) >= take(depth)
        sd = {
            "slope": np.degrees(np.sqrt(take(plane.slope_var)) / (1.0 + take(plane.slope) ** 2)),
            "step": np.sqrt(2.0 * take(terrain.window_max(var, k_step))),
            "roughness": np.sqrt(take(plane.roughness_var)),
            "negative": np.sqrt(
                np.where(
                    seen,
                    take(var) + take(terrain.window_max(var, k_neg)),
                    take(terrain.window_max(ddepth_dz**2 * var, k_neg)),
                )
            ),
            "collision": np.zeros(len(at)),
        }
        moments = [ramp_moments(q, sd[n], s, le) for n, (q, s, le) in quantities.items()]
    mu, sigma = combine(list(costs.values()), moments, cfg.combine)

    def full(values: np.ndarray) -> np.ndarray:
        out = np.full(known.size, np.nan, dtype=np.float32)
        out[at] = values
        return out.reshape(known.shape)

    def masked(a: np.ndarray) -> np.ndarray:
        return full(take(a))

    geometry = {
        "slope_deg": masked(slope_deg),
        "step": masked(step),
        "roughness": masked(plane.roughness),
        "drop": masked(drop),
        "obstacle_distance": clearance.astype(np.float32),
        "plane_valid": plane.valid,
        "collision_cells": blocked,
    }
    return CostMap(
        grid,
        full(mu),
        None if sigma is None else full(sigma),
        known.copy(),
        {name: full(c) for name, c in costs.items()},
        geometry,
    )
