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
  beam after the one that hit a cell (at ``robot.sensor_beam_spacing_deg`` less, or the next
  beam up in the ``robot.sensor_beam_elevations_deg`` table) returned nothing over the gap of
  unknown cells beyond it (traced up to ``negative_lookahead``, 3 m),
  so the ground there lies at least ``D tan(theta - dtheta) - (h - z)`` below the cell: ring
  gaps that the beam spacing explains cost nothing, a long gap near the robot does.
* **collision**: x = the distance d (m) from the cell to the nearest cell holding at least
  ``collision_min_points`` (1) obstacle points between ``robot.body_clearance`` (0.3 m) and
  ``robot.height`` (0.8 m) above the ground; cost 1 for ``d <= robot.inscribed_radius``
  (0.25 m: any heading hits), 0 for ``d >= robot.circumscribed_radius`` (0.60 m: none does),
  linear in between.

**mu** combines the components of the elevation mean (the best guess, which is also what a
training label is): ``noisy_or`` ``1 - prod(1 - c_k)`` by default, or ``max``. **sigma** is
the std of the cost of the true map when each cell's height is ``N(mean, var)``, independent:
each geometric quantity of the true map is taken as Gaussian with its posterior mean and std
(the plane fit's covariance ``A^-1 V A^-1`` for the slope, with ``std(angle) = std(|grad z|) /
(1 + |grad z|^2)``; the noise's share of the roughness; the order statistics of the window's
noise for the step and the seen drop, whose noise alone makes a flat window's range about
``2 e(n) sigma``; the derivative of the depth bound; collision is certain), the ramp's exact
Gaussian moments give each component's ``E[c]`` and ``E[c^2]``, and the combination's variance
follows for independent components (``_moments``). Checked against sampled elevation maps in
the tests: correlation ~0.98, about 0.8 of the sampled std (the components share the noise, so
their independence understates it). Unknown cells are NaN in mu, sigma and every component.

The Gaussian VaR / CVaR baseline of the paper is ``CostMap.var(alpha)`` / ``.cvar(alpha)``:
``riskcvar.risk.gaussian_var / gaussian_cvar`` of (mu, sigma), unclipped, computed when asked.

Only what the outputs read is computed: the window quantities at the known cells only, the
obstacle distance only up to the circumscribed radius (the collision cost is 0 beyond), the
variance propagation only with sigma, and the geometry grids only when read.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field

import numpy as np

import riskcvar.cost.terrain as terrain
from riskcvar.channels import HANDCRAFTED_COMPONENTS
from riskcvar.cost.robot import RobotSpec
from riskcvar.cost.scaling import COMBINE, combine, ramp, ramp_moments
from riskcvar.grid import GridSpec
from riskcvar.mapping.elevation import ElevationMap
from riskcvar.mapping.segmentation import ObstaclePoints
from riskcvar.risk import handcrafted_var_cvar

COMPONENTS = ("slope", "step", "roughness", "negative", "collision")


@dataclass(frozen=True)
class CostConfig:
    """The robot (whose limits are the lethal thresholds), the safe thresholds, the window
    half-widths and the combination (m, deg); each is described in the module docstring.
    A label realisation with another robot-ground interaction:
    ``replace(cfg, robot=replace(cfg.robot, max_step=0.25))``."""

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
    plane_valid, collision_cells), each built when first read (``Geometry``)."""

    grid: GridSpec
    mu: np.ndarray
    sigma: np.ndarray | None
    known: np.ndarray
    components: dict[str, np.ndarray]
    geometry: Mapping[str, np.ndarray]
    #: the components' own storage, (5, H, W) in HANDCRAFTED_COMPONENTS order, when they are
    #: views of one array (as ``costmap`` builds them); None builds the stack when asked
    stack: np.ndarray | None = field(default=None, repr=False)

    def component_stack(self) -> np.ndarray:
        """The component costs (5, H, W) float32 in ``riskcvar.channels.HANDCRAFTED_COMPONENTS``
        order, NaN where unknown: a model's ``handcrafted_components`` inputs. The components'
        own storage where ``costmap`` built them (no copy: the (5, H, W) array that the
        ``components`` are views of)."""
        if self.stack is not None:
            return self.stack
        return np.stack([self.components[name] for name in HANDCRAFTED_COMPONENTS]).astype(
            np.float32, copy=False
        )

    def var(self, alpha: float | np.ndarray) -> np.ndarray:
        """Gaussian VaR_alpha of (mu, sigma): the handcrafted baseline, unclipped."""
        return handcrafted_var_cvar(self.mu, self._sigma(), alpha)[0]

    def cvar(self, alpha: float | np.ndarray) -> np.ndarray:
        """Gaussian CVaR_alpha of (mu, sigma): the handcrafted baseline, unclipped."""
        return handcrafted_var_cvar(self.mu, self._sigma(), alpha)[1]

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
    propagation (labels need only mu; mu is the same either way). The geometry is built when
    it is first read, so callers of mu, sigma and the components do not pay for it.
    """
    grid, robot = elevation.grid, cfg.robot
    res = grid.resolution
    known = np.asarray(elevation.known, dtype=bool)
    at = np.flatnonzero(known)  # everything after the window filters runs on known cells only
    z, var = elevation.mean, elevation.var if with_sigma else None  # read at known cells only
    z_at = z.reshape(-1)[at].astype(np.float64)
    windows = _Windows(known, at)

    k_slope = terrain.window_cells(cfg.slope_radius, res)
    plane = terrain.plane_fit(z, known, var, res, k_slope)
    windows.counts[k_slope] = plane.count
    slope_deg = np.degrees(np.arctan(plane.slope))

    k_step = terrain.window_cells(cfg.step_radius, res)
    k_neg = terrain.window_cells(cfg.negative_radius, res)
    # in the map's own precision (extremes only select); NaN (unknown, outside) never holds one
    high, low_step, low_neg = terrain.window_extremes(
        z.reshape(-1)[at],
        at,
        known.shape,
        [(k_step, np.fmax), (k_step, np.fmin), (k_neg, np.fmin)],
        at,
        np.nan,
    )
    step = high - low_step
    drop_seen = z_at - low_neg
    hits, hit_depth, hit_slope = terrain.shadow_depth(
        z, known, grid, robot.sensor_height, robot.beams, cfg.negative_lookahead
    )
    depth = np.zeros(len(at))
    if len(hits):
        (depth,) = windows.max(hit_depth.astype(np.float32), hits, k_neg)
    drop = np.maximum(drop_seen, depth)

    blocked = collision_cells(obstacles, grid, cfg)
    r_in, r_out = robot.inscribed_radius, robot.circumscribed_radius
    clearance = terrain.near_obstacle_distance(blocked, res, r_out, at)  # inf beyond r_out

    quantities = {  # name: (x, safe, lethal)
        "slope": (slope_deg, cfg.slope_safe_deg, robot.max_slope_deg),
        "step": (step, cfg.step_safe, robot.max_step),
        "roughness": (plane.roughness, cfg.roughness_safe, cfg.roughness_lethal),
        "negative": (drop, cfg.negative_safe, robot.max_drop),
        "collision": (-clearance, -r_out, -r_in),
    }
    costs = {name: ramp(q, safe, lethal) for name, (q, safe, lethal) in quantities.items()}
    moments = None
    if with_sigma:
        seen = drop_seen >= depth
        depth_var = None
        if not seen.all():
            spread = hit_slope**2 * var.reshape(-1)[hits]
            (depth_var,) = windows.max(spread.astype(np.float32), hits, k_neg)
        moments = _moments(
            quantities, plane, step, drop_seen, depth, depth_var, var, windows, (k_step, k_neg)
        )
    mu, sigma = combine(list(costs.values()), moments, cfg.combine)
    _check_costs({"mu": mu, "sigma": sigma, **costs})

    def full(values: list[np.ndarray]) -> np.ndarray:
        """(len(values), H, W) float32, each of ``values`` at the known cells, NaN elsewhere."""
        out = np.full((len(values), known.size), np.nan, dtype=np.float32)
        for row, v in zip(out, values, strict=True):
            row[at] = v
        return out.reshape(len(values), *known.shape)

    known = known.copy()
    geometry = Geometry(
        known,
        at,
        {"slope_deg": slope_deg, "step": step, "roughness": plane.roughness, "drop": drop},
        plane.valid,
        blocked,
        res,
    )
    stack = full([costs[name] for name in HANDCRAFTED_COMPONENTS])
    mu_sigma = full([mu] if sigma is None else [mu, sigma])
    return CostMap(
        grid,
        mu_sigma[0],
        None if sigma is None else mu_sigma[1],
        known,
        {name: stack[HANDCRAFTED_COMPONENTS.index(name)] for name in costs},
        geometry,
        stack,
    )


def _check_costs(values: dict[str, np.ndarray | None]) -> None:
    """Every cost of the known cells finite and in [0, 1], or a ValueError saying which: a
    costmap is never written or fed to a network otherwise (non-finite heights in an
    elevation map built by hand, say)."""
    bad = []
    for name, v in values.items():
        if v is None or not v.size or (v.min() >= 0 and v.max() <= 1):  # NaN fails both
            continue
        with np.errstate(invalid="ignore"):
            n = int(v.size - np.count_nonzero((v >= 0) & (v <= 1)))
        bad.append(f"{name} on {n} of {v.size} known cells")
    if bad:
        raise ValueError(
            "the handcrafted costmap is not finite and in [0, 1]: "
            + ", ".join(bad)
            + " (non-finite or absurd heights or variances in the elevation map?)"
        )


class _Windows:
    """Window maxima and counts of (H, W) grids at the known cells; the counts are kept per
    window size, so windows of the same size share them."""

    def __init__(self, known: np.ndarray, at: np.ndarray) -> None:
        self.known, self.at = known, at
        self.counts: dict[int, np.ndarray] = {}

    def max(self, values: np.ndarray, cells: np.ndarray, *ks: int) -> list[np.ndarray]:
        """The window maxima, for each window size of ``ks``, of a grid of ``values`` at the
        flat ``cells`` (sorted) and 0 elsewhere and beyond its edge."""
        windows = [(k, np.maximum) for k in ks]
        return terrain.window_extremes(values, cells, self.known.shape, windows, self.at, 0.0)

    def count(self, *ks: int) -> list[np.ndarray]:
        """The known cells in the window, for each window size of ``ks``."""
        new = tuple(k for k in dict.fromkeys(ks) if k not in self.counts)
        if new:
            counts = terrain.window_counts(self.known, new, self.at)
            self.counts.update(zip(new, counts, strict=True))
        return [self.counts[k] for k in ks]


class Geometry(Mapping[str, np.ndarray]):
    """``CostMap.geometry``: the raw quantities as (H, W) grids, each built on first access
    (most callers read only mu, sigma and the components): ``slope_deg``, ``step``,
    ``roughness``, ``drop`` (m; float32, NaN where unknown), ``obstacle_distance`` (m, float32,
    inf without obstacles), ``plane_valid`` and ``collision_cells`` (bool)."""

    _KEYS = ("slope_deg", "step", "roughness", "drop", "obstacle_distance", "plane_valid")
    _KEYS += ("collision_cells",)

    def __init__(
        self,
        known: np.ndarray,
        at: np.ndarray,
        at_known: dict[str, np.ndarray],
        plane_valid: np.ndarray,
        blocked: np.ndarray,
        resolution: float,
    ) -> None:
        self._known, self._at, self._at_known = known, at, at_known
        self._plane_valid, self._blocked, self._resolution = plane_valid, blocked, resolution
        self._built: dict[str, np.ndarray] = {}

    def __getitem__(self, name: str) -> np.ndarray:
        if name not in self._KEYS:
            raise KeyError(name)
        if name not in self._built:
            self._built[name] = self._build(name)
        return self._built[name]

    def _build(self, name: str) -> np.ndarray:
        if name == "collision_cells":
            return self._blocked
        if name == "obstacle_distance":
            return terrain.obstacle_distance(self._blocked, self._resolution).astype(np.float32)
        if name == "plane_valid":
            out = np.zeros(self._known.size, dtype=bool)
            out[self._at] = self._plane_valid
        else:
            out = np.full(self._known.size, np.nan, dtype=np.float32)
            out[self._at] = self._at_known[name]
        return out.reshape(self._known.shape)

    def __iter__(self) -> Iterator[str]:
        return iter(self._KEYS)

    def __len__(self) -> int:
        return len(self._KEYS)


def _moments(quantities, plane, step, drop_seen, depth, depth_var, var, windows, sizes):
    """(E[c], E[c^2]) of each component when the true map is N(mean, var) cell by cell.

    Each geometric quantity of the true map is taken as Gaussian with its posterior mean and
    std: the slope from the plane fit's covariance; the roughness with the noise's share
    (``PlaneFit``); the window extremes from the order statistics of the n known cells'
    noise (``e(n)``, ``s(n)``: mean and std of the largest of n standard normals, sigma the
    window's largest std): ``step ~ N(sqrt(step^2 + (2 e(n) sigma)^2), 2 s(n)^2 sigma^2)``, the
    seen drop ``~ N(sqrt(drop^2 + (e(n) sigma)^2), (1 + s(n)^2) sigma^2)`` (noise alone makes a
    flat window's range about 2 e(n) sigma, a real step adds to it), the depth bound with its
    derivative (``depth_var``: the window's largest variance of it; None where the seen drop
    dominates everywhere), collision certain. All arrays are over the known cells.
    """
    k_step, k_neg = sizes
    e, s = terrain.gaussian_extremes(max(k_step, k_neg) ** 2)
    n_step, n_neg = windows.count(k_step, k_neg)
    at = windows.at
    sd_step, sd_neg = (np.sqrt(v) for v in windows.max(var.reshape(-1)[at], at, k_step, k_neg))
    seen = drop_seen >= depth
    drop_centre = np.where(seen, np.hypot(drop_seen, e[n_neg] * sd_neg), depth)
    depth_sd = 0.0 if depth_var is None else np.sqrt(depth_var)
    drop_sd = np.where(seen, sd_neg * np.sqrt(1.0 + s[n_neg] ** 2), depth_sd)
    slope = plane.slope
    gaussians = {  # name: (centre, sd)
        "slope": (quantities["slope"][0], np.degrees(np.sqrt(plane.slope_var) / (1.0 + slope**2))),
        "step": (np.hypot(step, 2.0 * e[n_step] * sd_step), math.sqrt(2.0) * s[n_step] * sd_step),
        "roughness": (plane.roughness_mean, np.sqrt(plane.roughness_var)),
        "negative": (drop_centre, drop_sd),
        "collision": (quantities["collision"][0], np.zeros(len(slope))),
    }
    return [
        ramp_moments(*gaussians[name], safe, lethal)
        for name, (_, safe, lethal) in quantities.items()
    ]
