"""The limestone cave (LC): narrow winding passages 0.9-5 m wide with squeezes, a low
irregular roof with stalactites, a very rough floor with sharp rocks and breakdown blocks,
water channels along and across the passages (no LiDAR returns), and sometimes a row of
cinder blocks across the way (the paper's case study: steppable, but Spot fell there)."""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from riskcvar.sim.environments.common import (
    Centreline,
    carve_passages,
    chain_graph,
    ensure_headroom,
    family_rng,
    meander,
    raster_around,
    scatter,
    smooth_series,
    unit_noise,
)
from riskcvar.sim.terrain import fractal_noise, stamp_boxes, stamp_cones
from riskcvar.sim.world import MATERIAL, World

STEP = 0.25  # centreline sample spacing (m)


def _passage(rng, points, width_mean, width_sd, squeezes, floor0):
    """Cross-section parameters along a cave passage."""
    n = len(points)
    w = np.clip(width_mean + width_sd * smooth_series(n, rng, 6.0 / STEP), 1.2, 5.0)
    for _ in range(squeezes):
        i = rng.integers(int(0.1 * n), int(0.9 * n))
        dip = np.exp(-0.5 * ((np.arange(n) - i) * STEP / 1.2) ** 2)
        w = w - (w - rng.uniform(0.9, 1.1)) * dip
    h = np.clip(1.7 + 0.4 * smooth_series(n, rng, 5.0 / STEP), 1.2, 2.8)
    slope = 0.08 * smooth_series(n, rng, 4.0 / STEP)
    floor = floor0 + np.cumsum(slope) * STEP
    cross = 0.06 * smooth_series(n, rng, 5.0 / STEP)
    return Centreline(points, w, h, floor, cross)


def limestone_cave(seed: int) -> World:
    """LC: one main passage 50-80 m long and one or two side passages."""
    rng = family_rng("LC", seed)
    res = 0.05
    main = meander(np.zeros(2), rng.uniform(0, 2 * np.pi), rng.uniform(50, 80), rng, 55, 12, STEP)
    lines = [_passage(rng, main, 3.6, 1.0, int(rng.integers(1, 3)), 0.0)]
    heading = np.arctan2(*(main[-1] - main[0])[::-1])
    for _ in range(int(rng.integers(1, 3))):
        i = int(rng.integers(int(0.2 * len(main)), int(0.8 * len(main))))
        turn = rng.choice([-1, 1]) * np.deg2rad(rng.uniform(50, 100))
        pts = meander(main[i], heading + turn, rng.uniform(10, 25), rng, 45, 8, STEP)
        lines.append(_passage(rng, pts, 2.4, 0.6, 0, lines[0].floor[i]))
    raster = raster_around(lines, res, 3.5)
    sec = carve_passages(raster, lines, flat_fraction=0.5, wall_rise=0.25, roof_power=0.3)
    free0 = sec.u < 0.92
    ground = sec.ground + fractal_noise(
        raster, rng, [(2.0, 0.05), (0.6, 0.03), (0.2, 0.015), (0.08, 0.005)]
    )
    ceiling = sec.ceiling + fractal_noise(raster, rng, [(1.5, 0.12), (0.3, 0.04)])
    material = np.full(raster.shape, MATERIAL["limestone"], np.uint8)
    material[free0 & (unit_noise(raster, rng, 2.0) > 1.0)] = MATERIAL["mud"]
    nodes, edges = chain_graph(lines, 1.5)
    on_route = np.abs(sec.lateral) < 0.45
    area = free0.sum() * res**2
    # sharp rocks: concave spikes, kept small on the route
    k = int(0.25 * area)
    rc = scatter(rng, free0, raster, k)
    rh = np.minimum(rng.exponential(0.08, k) + 0.02, 0.45)
    rh = np.where(raster.sample(on_route.astype(float), rc, 0.0, order=0) > 0.5,
                  np.minimum(rh, 0.14), rh)  # fmt: skip
    stamp_cones(ground, raster, rc, rh, rng.uniform(1.5, 3.0, k),
                raster.sample(ground, rc, 0.0), sharpness=1.5)  # fmt: skip
    # breakdown blocks near the walls
    k = int(0.03 * area)
    bc = scatter(rng, free0 & (sec.u > 0.5), raster, k)
    dims = rng.uniform([0.3, 0.2, 0.2], [1.0, 0.8, 0.8], (k, 3))
    stamp_boxes(ground, raster, bc, dims[:, :2], rng.uniform(0, np.pi, k),
                raster.sample(ground, bc, 0.0) + dims[:, 2])  # fmt: skip
    # stalactites, short where the robot passes under them
    k = int(0.3 * area)
    sc = scatter(rng, free0, raster, k)
    room = raster.sample(ceiling - ground, sc, 0.0)
    sh = np.clip(np.minimum(rng.exponential(0.12, k), room - 0.95), 0.0, None)
    neg = -ceiling
    stamp_cones(neg, raster, sc, sh, 2.5, -raster.sample(ceiling, sc, 0.0), sharpness=1.5)
    ceiling = -neg
    water = np.full(raster.shape, np.nan, np.float32)
    z_floor = np.choose(
        sec.line, [ln.floor[np.minimum(sec.along, len(ln.floor) - 1)] for ln in lines]
    )
    main_cells = sec.line == 0
    w_main = lines[0].width
    # channels along the main passage, beside the route
    for _ in range(int(rng.integers(1, 4))):
        wide = np.flatnonzero(w_main > 2.4)
        if len(wide) < 20:
            break
        i0 = int(rng.choice(wide))
        i1 = min(i0 + int(rng.uniform(5, 15) / STEP), len(main) - 1)
        cw = rng.uniform(0.4, 1.0)
        side = rng.choice([-1.0, 1.0])
        lc = side * max(0.35 + cw / 2, rng.uniform(0.45, 0.7) * 0.5 * float(w_main[i0:i1].min()))
        chan = (
            main_cells & (sec.along >= i0) & (sec.along <= i1) & (np.abs(sec.lateral - lc) < cw / 2)
        )
        _flood(rng, chan, ground, water, z_floor, np.abs(sec.lateral - lc) / (cw / 2))
    # a channel across the passage: a gap the robot must step over
    if rng.random() < 0.6:
        ic = int(rng.integers(int(0.15 * len(main)), int(0.85 * len(main))))
        cw = rng.uniform(0.3, 0.6)
        d = np.abs(sec.along - ic) * STEP
        chan = main_cells & (d < cw / 2) & (sec.u < 1.0)
        _flood(rng, chan, ground, water, z_floor, d / (cw / 2))
    # the cinder-block row
    if rng.random() < 0.6:
        ib = int(rng.integers(int(0.1 * len(main)), int(0.9 * len(main))))
        t = lines[0].tangents()[ib]
        nrm = np.array([-t[1], t[0]])
        half = 0.5 * float(w_main[ib])
        off = np.arange(-half, half, 0.42)
        c = main[ib] + off[:, None] * nrm
        yaw = np.full(len(c), np.arctan2(nrm[1], nrm[0]))
        top = raster.sample(ground, main[ib : ib + 1], 0.0)[0] + rng.uniform(0.15, 0.2, len(c))
        stamp_boxes(ground, raster, c, np.tile([0.4, 0.2], (len(c), 1)), yaw, top, material,
                    np.full(len(c), MATERIAL["concrete"]))  # fmt: skip
    wet = np.isfinite(water)
    material[ndimage.binary_dilation(wet, iterations=6) & ~wet] = MATERIAL["wet_rock"]
    material[wet] = MATERIAL["mud"]
    ceiling = ensure_headroom(raster, ground, ceiling, nodes, edges, 1.1)
    return World("LC", seed, raster, ground, ceiling, material,
                 np.full(raster.shape, MATERIAL["limestone"], np.uint8), water,
                 nodes, edges, 0)  # fmt: skip


def _flood(rng, chan, ground, water, z_floor, r):
    """Cut a water channel into ``chan``: surface 8-20 cm under the passage floor, bed 0.3-0.7 m
    deeper in the middle (``r``: 0 on the channel's axis, 1 at its banks)."""
    if not chan.any():
        return
    level = z_floor[chan] - rng.uniform(0.08, 0.2)
    bed = level - rng.uniform(0.3, 0.7) * (1 - np.clip(r[chan], 0, 1) ** 2) - 0.03
    ground[chan] = np.minimum(ground[chan], bed)
    water[chan] = level
