"""The limestone mine (LM): a room-and-pillar grid of 10-20 m tunnels between rough-walled
pillars, a gently undulating floor with mild roughness, rubble piles, rocks, parked equipment
and shallow puddles."""

from __future__ import annotations

import numpy as np

from riskcvar.sim.environments.common import (
    family_rng,
    grid_graph,
    route_distance,
    scatter,
    unit_noise,
)
from riskcvar.sim.terrain import Raster, fractal_noise, stamp_boxes, stamp_cones
from riskcvar.sim.world import MATERIAL, World


def limestone_mine(seed: int) -> World:
    """LM: pillars 8-14 m square, tunnels 10-16 m wide, ceiling 5-8 m. The robot follows the
    tunnels' centrelines through the grid."""
    rng = family_rng("LM", seed)
    res = 0.15
    pillar, tunnel = rng.uniform(8.0, 14.0), rng.uniform(10.0, 16.0)
    pitch = pillar + tunnel
    n = int(rng.integers(2, 4))  # pillars per side
    m = 1.5
    side = n * pitch + tunnel + 2 * m
    raster = Raster.covering(side, side, res)
    x, y = raster.centres()
    # signed distance to the nearest pillar's rectangle (periodic), roughened by noise
    u = np.mod(x - m - tunnel, pitch) - 0.5 * pillar
    v = np.mod(y - m - tunnel, pitch) - 0.5 * pillar
    inside_grid = (x > m + tunnel) & (x < m + n * pitch) & (y > m + tunnel) & (y < m + n * pitch)
    sd = np.maximum(np.abs(u), np.abs(v)) - 0.5 * pillar
    sd = sd + 0.35 * unit_noise(raster, rng, 3.0) + 0.1 * unit_noise(raster, rng, 0.6)
    rock = (inside_grid & (sd < 0)) | (x < m) | (y < m) | (x > side - m) | (y > side - m)
    ceil_h = rng.uniform(5.0, 8.0)
    ground = fractal_noise(raster, rng, [(15.0, 0.15), (2.0, 0.03), (0.5, 0.012)])
    ceiling = ceil_h + fractal_noise(raster, rng, [(10.0, 0.4), (1.0, 0.08)])
    material = np.full(raster.shape, MATERIAL["limestone"], np.uint8)
    c = m + 0.5 * tunnel + np.arange(n + 1) * pitch
    nodes, edges = grid_graph(c, c)
    clear = route_distance(raster, nodes, edges)
    open_floor = ~rock
    near_wall = open_floor & (clear > 2.0)
    # rubble piles at the angle of repose (35 deg), mostly against pillar walls
    k = int(rng.integers(4, 10))
    pc = scatter(rng, near_wall & (clear > 3.0), raster, k)
    ph = rng.uniform(0.4, 1.8, k)
    room = raster.sample(clear, pc, cval=0.0) - 1.0
    ph = np.minimum(ph, np.maximum(room, 0.05) * 0.7)
    before = ground.copy()
    stamp_cones(ground, raster, pc, ph, 0.7, raster.sample(ground, pc, 0.0), sharpness=0.8)
    material[ground > before + 0.02] = MATERIAL["rubble"]
    # rocks everywhere, small on the route
    k = int(rng.integers(80, 200))
    rc = scatter(rng, open_floor, raster, k)
    rh = rng.exponential(0.12, k) + 0.03
    rh = np.where(raster.sample(clear, rc, cval=0.0) < 1.0, np.minimum(rh, 0.08), rh)
    stamp_cones(ground, raster, rc, rh, 1.2, raster.sample(ground, rc, 0.0), sharpness=0.7)
    # parked equipment and crates against the walls
    k = int(rng.integers(1, 5))
    ec = scatter(rng, near_wall & (clear > 3.5), raster, k)
    dims = rng.uniform([1.5, 1.0, 1.0], [4.0, 2.2, 2.5], (k, 3))
    stamp_boxes(ground, raster, ec, dims[:, :2], rng.uniform(0, np.pi, k),
                raster.sample(ground, ec, 0.0) + dims[:, 2], material,
                np.full(k, MATERIAL["metal"]))  # fmt: skip
    # shallow puddles: no returns, 3-8 cm deep
    water = np.full(raster.shape, np.nan, np.float32)
    k = int(rng.integers(0, 4))
    wc = scatter(rng, open_floor & (clear > 1.5), raster, k)
    for cx, cy in wc:
        r = rng.uniform(0.8, 2.0)
        puddle = (np.hypot(x - cx, y - cy) < r) & open_floor
        level = float(np.median(ground[puddle])) if puddle.any() else 0.0
        wet = puddle & (ground < level)
        water[wet] = level
        ground[wet] = np.minimum(ground[wet], level - rng.uniform(0.03, 0.08))
        material[wet] = MATERIAL["mud"]
    ground = np.where(rock, ceiling + 0.5, ground)
    start = int(rng.integers(0, len(nodes)))
    return World("LM", seed, raster, ground, ceiling, material,
                 np.full(raster.shape, MATERIAL["limestone"], np.uint8), water,
                 nodes, edges, start)  # fmt: skip
