"""The handcrafted costmap as it was before the speed-up of issue 26, kept as the reference.

A frozen copy of what ``riskcvar.cost.costmap`` computed (riskcvar/cost/handcrafted.py,
terrain.py, scaling.py at commit 21b8180): the same fields from the same inputs, all in
float64 with 2-D filters. Do not optimise it; tests/test_cost_reference.py and
``benchmarks.mapping`` compare the current code with it.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage
from scipy.special import log_ndtr, ndtr
from scipy.stats import norm

from riskcvar.cost.handcrafted import CostConfig
from riskcvar.grid import GridSpec
from riskcvar.lidar import Beams, spacing_above
from riskcvar.mapping.elevation import ElevationMap
from riskcvar.mapping.segmentation import ObstaclePoints

COMPONENTS = ("slope", "step", "roughness", "negative", "collision")
COMBINE = ("noisy_or", "max")


@dataclass
class ReferenceCostMap:
    """The fields of ``riskcvar.cost.CostMap``."""

    grid: GridSpec
    mu: np.ndarray
    sigma: np.ndarray | None
    known: np.ndarray
    components: dict[str, np.ndarray]
    geometry: dict[str, np.ndarray]


# --- riskcvar/cost/scaling.py ---------------------------------------------------------------

_INV_SQRT_2PI = 1.0 / math.sqrt(2.0 * math.pi)


def ramp(x: np.ndarray, safe: float, lethal: float) -> np.ndarray:
    """``clip((x - safe) / (lethal - safe), 0, 1)``."""
    if not lethal > safe:
        raise ValueError(f"a cost ramp needs lethal > safe, got safe={safe}, lethal={lethal}")
    return np.clip((x - safe) / (lethal - safe), 0.0, 1.0)


def _antiderivatives(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(G(t), H(t)): the antiderivatives of Phi and of t Phi(t)."""
    cdf = ndtr(t)
    pdf = np.exp(-0.5 * t * t) * _INV_SQRT_2PI
    return t * cdf + pdf, 0.5 * ((t * t - 1.0) * cdf + t * pdf)


def ramp_moments(
    x: np.ndarray, sd: np.ndarray, safe: float, lethal: float
) -> tuple[np.ndarray, np.ndarray]:
    """(E[c], E[c^2]) of the ramp of ``X ~ N(x, sd^2)`` (the module's closed forms).

    Where the Gaussian lies more than 8 sd beyond one end of the ramp (or sd is 0) the moments
    are those of the certain value; only the rest is computed.
    """
    span = lethal - safe
    a = (np.asarray(x, dtype=np.float64) - safe) / span
    b = np.asarray(sd, dtype=np.float64) / span
    c = np.clip(a, 0.0, 1.0)
    m1, m2 = c.copy(), c * c
    live = (b > 1e-9) & (a > -8.0 * b) & (a < 1.0 + 8.0 * b)
    if live.any():
        al, bl = a[live], b[live]
        g1, h1 = _antiderivatives(al / bl)
        g0, h0 = _antiderivatives((al - 1.0) / bl)
        first = np.clip(bl * (g1 - g0), 0.0, 1.0)
        m1[live] = first
        m2[live] = np.clip(2.0 * bl * (al * (g1 - g0) - bl * (h1 - h0)), first * first, 1.0)
    return m1, m2


def combine(
    costs: list[np.ndarray], moments: list[tuple[np.ndarray, np.ndarray]] | None, how: str
) -> tuple[np.ndarray, np.ndarray | None]:
    """Combine component costs into mu, and (with ``moments``) their std into sigma.

    ``noisy_or``: ``mu = 1 - prod(1 - c_k)``, the failure probability if each component were
    an independent failure; any lethal component makes it 1, small ones add up. Its variance
    for independent components is exact: ``prod E[(1 - c_k)^2] - prod (1 - E c_k)^2``.
    ``max``: ``mu = max c_k``, sigma that of the component attaining it (an approximation).
    """
    if how not in COMBINE:
        raise ValueError(f"combine must be one of {COMBINE}, got '{how}'")
    stack = np.stack(costs)
    if how == "noisy_or":
        mu = 1.0 - np.prod(1.0 - stack, axis=0)
        if moments is None:
            return mu, None
        m1 = np.stack([m for m, _ in moments])
        m2 = np.stack([m for _, m in moments])
        second = np.prod(1.0 - 2.0 * m1 + m2, axis=0)
        first = np.prod(1.0 - m1, axis=0)
        return mu, np.sqrt(np.maximum(second - first * first, 0.0))
    mu = stack.max(axis=0)
    if moments is None:
        return mu, None
    sd = np.stack([np.sqrt(np.maximum(m2 - m1 * m1, 0.0)) for m1, m2 in moments])
    pick = np.argmax(stack, axis=0)[None]
    return mu, np.take_along_axis(sd, pick, axis=0)[0]


# --- riskcvar/cost/terrain.py ---------------------------------------------------------------


def window_cells(radius: float, resolution: float) -> int:
    """Odd window size covering ``radius`` metres on each side of a cell (at least 3)."""
    return 2 * max(1, round(radius / resolution)) + 1


@dataclass
class PlaneFit:
    """Least-squares plane ``z = b0 + b1 dx + b2 dy`` over each cell's window.

    ``slope``: ``|(b1, b2)|`` (m/m); ``roughness``: the residual standard deviation
    ``sqrt(RSS / (n - 3))`` (m), both of the mean map. Under the elevation uncertainty:
    ``slope_var``; ``roughness_mean``, ``roughness_var`` the true map's expected roughness
    (noise adds to it) and its variance. ``valid``: at least 3 known, not collinear cells
    (elsewhere all are 0).
    """

    slope: np.ndarray
    slope_var: np.ndarray
    roughness: np.ndarray
    roughness_mean: np.ndarray
    roughness_var: np.ndarray
    valid: np.ndarray


def _kernels(k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    off = np.arange(k, dtype=np.float64) - k // 2
    return np.ones(k), off, off * off


def _window_moments(a: np.ndarray, k: int, orders: list[tuple[int, int]], at: np.ndarray) -> list:
    """``sum_n a(c + n) dx^p dy^q`` for each (p, q) in ``orders``, at the flat cells ``at``:
    separable correlations, x along columns (axis 1), y along rows (axis 0)."""
    kern = _kernels(k)
    along_x = {
        p: ndimage.correlate1d(a, kern[p], axis=1, mode="constant") for p in {p for p, _ in orders}
    }
    return [
        ndimage.correlate1d(along_x[p], kern[q], axis=0, mode="constant").reshape(-1)[at]
        for p, q in orders
    ]


_SECOND = [(0, 0), (1, 0), (0, 1), (2, 0), (1, 1), (0, 2)]


def plane_fit(
    z: np.ndarray, known: np.ndarray, var: np.ndarray | None, resolution: float, k: int
) -> PlaneFit:
    """Fit a plane in each ``k`` x ``k`` window of known cells by weighted least squares.

    With ``A = X^T W X`` (from the window moments of the known mask), ``b = X^T W z`` and
    ``beta = A^-1 b``: ``RSS = z^T W z - beta^T b``. The gradient's variance is
    ``r^T V r`` with ``r`` the gradient's row of ``A^-1`` and ``V = sum var_n phi_n phi_n^T``
    (independent cells); the slope magnitude takes the mean of the two gradient variances.
    For the roughness of the true map ``z + e`` (``e`` independent, variance ``v``: the
    window's mean cell variance), ``E[RSS] = RSS + v (n - 3)`` and ``Var(RSS) = 4 v RSS +
    2 v^2 (n - 3)`` (a Gaussian quadratic form), so ``E[rho^2] = rho^2 + v`` and, by the delta
    method, ``Var(rho) = Var(rho^2) / (4 E[rho^2])``.
    """
    at = np.flatnonzero(known)  # the algebra runs on known cells only
    w = known.astype(np.float64)
    zf = np.where(known, z, 0.0).astype(np.float64)
    a, b, c, d, e, f = _window_moments(w, k, _SECOND, at)
    s0, s1, s2 = _window_moments(w * zf, k, _SECOND[:3], at)
    (q0,) = _window_moments(w * zf * zf, k, _SECOND[:1], at)
    C00, C01, C02 = d * f - e * e, c * e - b * f, b * e - d * c
    C11, C12, C22 = a * f - c * c, b * c - a * e, a * d - b * b
    det = a * C00 + b * C01 + c * C02
    valid = (a >= 3) & (det > 1e-3 * a * np.maximum(d * f, 1e-12))
    inv_det = np.where(valid, 1.0 / np.where(valid, det, 1.0), 0.0)
    b0 = (C00 * s0 + C01 * s1 + C02 * s2) * inv_det
    b1 = (C01 * s0 + C11 * s1 + C12 * s2) * inv_det
    b2 = (C02 * s0 + C12 * s1 + C22 * s2) * inv_det
    rss = np.maximum(q0 - (b0 * s0 + b1 * s1 + b2 * s2), 0.0)
    dof = np.maximum(a - 3.0, 0.0)
    fitted = valid & (dof > 0)
    rho2 = np.where(fitted, rss / np.maximum(dof, 1.0), 0.0)
    slope = np.hypot(b1, b2) / resolution
    slope_var = rough_var = rough_mean = np.zeros_like(slope)

    if var is not None:
        v00, v10, v01, v20, v11, v02 = _window_moments(
            w * np.where(known, var, 0.0), k, _SECOND, at
        )

        def quad(r0, r1, r2):
            return (
                r0 * r0 * v00
                + r1 * r1 * v20
                + r2 * r2 * v02
                + 2.0 * (r0 * r1 * v10 + r0 * r2 * v01 + r1 * r2 * v11)
            ) * (inv_det * inv_det)

        slope_var = 0.5 * (quad(C01, C11, C12) + quad(C02, C12, C22)) / resolution**2
        mean_var = v00 / np.maximum(a, 1.0)
        var_rho2 = (4.0 * mean_var * rss + 2.0 * mean_var**2 * dof) / np.maximum(dof, 1.0) ** 2
        rough_mean = np.where(fitted, np.sqrt(rho2 + mean_var), 0.0)
        rough_var = np.where(fitted, var_rho2 / (4.0 * np.maximum(rho2 + mean_var, 1e-18)), 0.0)

    def full(values: np.ndarray, fill=0.0) -> np.ndarray:
        out = np.full(known.size, fill, dtype=values.dtype)
        out[at] = values
        return out.reshape(known.shape)

    return PlaneFit(
        full(slope),
        full(slope_var),
        full(np.sqrt(rho2)),
        full(rough_mean),
        full(rough_var),
        full(valid, False),
    )


@functools.cache
def gaussian_extremes(n_max: int) -> tuple[np.ndarray, np.ndarray]:
    """(e, s): mean and std of the largest of n independent N(0, 1), for n = 0 .. n_max
    (numerical integration of ``n phi(x) Phi(x)^(n-1)``; n = 0 gives 0, 0)."""
    x = np.linspace(-9.0, 9.0, 6001)
    dx = x[1] - x[0]
    n = np.arange(1, n_max + 1)[:, None]
    log_pdf = np.log(n) + norm.logpdf(x) + (n - 1) * log_ndtr(x)
    pdf = np.exp(log_pdf)
    m1 = (pdf * x).sum(1) * dx
    m2 = (pdf * x * x).sum(1) * dx
    e = np.concatenate([[0.0], m1])
    s = np.concatenate([[0.0], np.sqrt(np.maximum(m2 - m1 * m1, 0.0))])
    return e, s


def window_count(known: np.ndarray, k: int) -> np.ndarray:
    """Number of known cells in each ``k`` x ``k`` window."""
    f = ndimage.uniform_filter(known.astype(np.float64), size=k, mode="constant")
    return np.rint(f * (k * k)).astype(np.int64)


def window_max(a: np.ndarray, k: int, outside: float = 0.0) -> np.ndarray:
    """Max of ``a`` in each ``k`` x ``k`` window (``outside`` beyond the grid's edge)."""
    return ndimage.maximum_filter(a, size=k, mode="constant", cval=outside)


def window_min(a: np.ndarray, k: int, outside: float = np.inf) -> np.ndarray:
    """Min of ``a`` in each ``k`` x ``k`` window (``outside`` beyond the grid's edge)."""
    return ndimage.minimum_filter(a, size=k, mode="constant", cval=outside)


def gap_beyond(
    known: np.ndarray, grid: GridSpec, lookahead: float
) -> tuple[np.ndarray, np.ndarray]:
    """The known cells (flat indices) with unknown cells straight beyond them, seen from the
    robot, and the length (m) of that run of unknown cells, up to ``lookahead``.

    Rays are marched in steps of one resolution from each cell centre outward (from the centre
    a step always leaves the cell); only rays still in unknown cells go on, so the loop runs
    over steps, never over cells. The grid's outside ends a run.
    """
    res = grid.resolution
    x, y = (c.reshape(-1) for c in grid.centres())
    alive = np.flatnonzero(known)  # cells whose ray is still inside the gap
    d = np.maximum(np.hypot(x[alive], y[alive]), res)
    ux, uy = x[alive] / d, y[alive] / d
    flat_known = known.reshape(-1)
    run = np.zeros(known.size)
    first = None
    for s in range(1, max(1, math.ceil(lookahead / res)) + 1):
        step = s * res
        pts = np.column_stack([x[alive] + step * ux, y[alive] + step * uy])
        row, col, inside = grid.cell_of(pts)
        unknown = inside & ~flat_known[np.where(inside, row * grid.size + col, 0)]
        alive, ux, uy = alive[unknown], ux[unknown], uy[unknown]
        run[alive] = step
        if first is None:
            first = alive
        if not len(alive):
            break
    first = np.zeros(0, dtype=np.int64) if first is None else first
    return first, run[first]


def shadow_depth(
    z: np.ndarray,
    known: np.ndarray,
    grid: GridSpec,
    sensor_height: float,
    beams: Beams,
    lookahead: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Lower bound of the depth of the unseen ground beyond each known cell, and its derivative
    with respect to the cell's height (for the variance); both (H, W), 0 where no bound.

    The beam that hit the cell (distance d, height z; sensor at height h above the robot's
    ground) left the sensor at ``theta = atan((h - z) / d)`` below the horizontal; the next beam
    out, at ``theta - dtheta``, returned nothing before the gap's far end D = d + gap (``beams``:
    dtheta itself for evenly spaced beams, or the elevation table, whose beam nearest
    ``-theta`` gives the spacing to the next beam up: ``riskcvar.lidar.spacing_above``). Had the
    ground there been at height g, that beam would have hit it before D unless
    ``h - D tan(theta - dtheta) > g``, so the ground lies at least

        depth = D tan(theta - dtheta) - (h - z)

    below the cell (0 when negative, or when ``theta <= dtheta``): ring gaps that the beam
    spacing explains give 0, long gaps close to the robot (a hole, a cliff edge) do not.
    """
    cells, gap = gap_beyond(known, grid, lookahead)
    x, y = (c.reshape(-1)[cells] for c in grid.centres())
    d = np.maximum(np.hypot(x, y), grid.resolution)
    far = d + gap
    above = np.maximum(sensor_height - z.reshape(-1)[cells], 0.0)
    depression = np.arctan2(above, d)
    theta = depression - np.radians(spacing_above(beams, -np.degrees(depression)))
    t = np.tan(np.maximum(theta, 0.0))
    depth = far * t - above
    hit = (theta > 0) & (depth > 0)
    slope = far * (1.0 + t * t) * (-d / (d * d + above * above)) + 1.0
    out_depth, out_slope = np.zeros(known.size), np.zeros(known.size)
    out_depth[cells[hit]] = depth[hit]
    out_slope[cells[hit]] = slope[hit]
    return out_depth.reshape(known.shape), out_slope.reshape(known.shape)


def obstacle_distance(blocked: np.ndarray, resolution: float) -> np.ndarray:
    """Distance (m) from each cell centre to the nearest blocked cell's centre (inf if none)."""
    if not blocked.any():
        return np.full(blocked.shape, np.inf)
    return ndimage.distance_transform_edt(~blocked) * resolution


# --- riskcvar/cost/handcrafted.py ----------------------------------------------------------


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
) -> ReferenceCostMap:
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

    plane = plane_fit(z, known, var, res, window_cells(cfg.slope_radius, res))
    slope_deg = np.degrees(np.arctan(plane.slope))

    k_step = window_cells(cfg.step_radius, res)
    high = window_max(np.where(known, z, -np.inf), k_step, -np.inf)
    step = np.where(known, high - window_min(np.where(known, z, np.inf), k_step), 0.0)

    k_neg = window_cells(cfg.negative_radius, res)
    drop_seen = np.where(known, z - window_min(np.where(known, z, np.inf), k_neg), 0.0)
    depth, ddepth_dz = shadow_depth(
        z,
        known,
        grid,
        robot.sensor_height,
        robot.beams,
        cfg.negative_lookahead,
    )
    depth = np.where(known, window_max(depth, k_neg), 0.0)
    drop = np.maximum(drop_seen, depth)

    blocked = collision_cells(obstacles, grid, cfg)
    clearance = obstacle_distance(blocked, res)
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
        moments = _cost_moments(
            quantities, plane, step, drop_seen, depth, ddepth_dz, var, known, (k_step, k_neg), take
        )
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
    return ReferenceCostMap(
        grid,
        full(mu),
        None if sigma is None else full(sigma),
        known.copy(),
        {name: full(c) for name, c in costs.items()},
        geometry,
    )


def _cost_moments(quantities, plane, step, drop_seen, depth, ddepth_dz, var, known, windows, take):
    """(E[c], E[c^2]) of each component when the true map is N(mean, var) cell by cell.

    Each geometric quantity of the true map is taken as Gaussian with its posterior mean and
    std: the slope from the plane fit's covariance; the roughness with the noise's share
    (``PlaneFit``); the window extremes from the order statistics of the n known cells'
    noise (``e(n)``, ``s(n)``: mean and std of the largest of n standard normals, sigma the
    window's largest std): ``step ~ N(sqrt(step^2 + (2 e(n) sigma)^2), 2 s(n)^2 sigma^2)``, the
    seen drop ``~ N(sqrt(drop^2 + (e(n) sigma)^2), (1 + s(n)^2) sigma^2)`` (noise alone makes a
    flat window's range about 2 e(n) sigma, a real step adds to it), the depth bound with its
    derivative, collision certain.
    """
    k_step, k_neg = windows
    e, s = gaussian_extremes(max(k_step, k_neg) ** 2)
    n_step = take(window_count(known, k_step))
    sd_step = np.sqrt(take(window_max(var, k_step)))
    n_neg = take(window_count(known, k_neg))
    sd_neg = np.sqrt(take(window_max(var, k_neg)))
    seen = take(drop_seen) >= take(depth)
    drop_centre = np.where(seen, np.hypot(take(drop_seen), e[n_neg] * sd_neg), take(depth))
    depth_var = (
        take(window_max(ddepth_dz**2 * var, k_neg)) if (~seen).any() else np.zeros(len(seen))
    )
    drop_sd = np.where(seen, sd_neg * np.sqrt(1.0 + s[n_neg] ** 2), np.sqrt(depth_var))
    slope = take(plane.slope)
    gaussians = {  # name: (centre, sd)
        "slope": (
            quantities["slope"][0],
            np.degrees(np.sqrt(take(plane.slope_var)) / (1.0 + slope**2)),
        ),
        "step": (
            np.hypot(take(step), 2.0 * e[n_step] * sd_step),
            math.sqrt(2.0) * s[n_step] * sd_step,
        ),
        "roughness": (take(plane.roughness_mean), np.sqrt(take(plane.roughness_var))),
        "negative": (drop_centre, drop_sd),
        "collision": (quantities["collision"][0], np.zeros(len(slope))),
    }
    return [
        ramp_moments(*gaussians[name], safe, lethal)
        for name, (_, safe, lethal) in quantities.items()
    ]
