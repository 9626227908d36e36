"""Lava tubes: TA (Valentine Cave: 1-10 m, sloping walls, rough rocky basalt floor) and TB
(Mammoth Cave: 3-10 m, sandy floor sloping sideways, occasional large breakdown piles)."""

from __future__ import annotations

import numpy as np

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
)
from riskcvar.sim.terrain import fractal_noise, stamp_cones
from riskcvar.sim.world import MATERIAL, World

STEP = 0.25


def _tube(rng, points, width, width_sd, lo, hi, cross_sd, floor0=0.0, constriction=None):
    """Cross-section parameters along a tube: width in [lo, hi], height about 0.55 width."""
    n = len(points)
    w = np.clip(width + width_sd * smooth_series(n, rng, 10.0 / STEP), lo, hi)
    if constriction is not None:
        i = rng.integers(int(0.15 * n), int(0.85 * n))
        dip = np.exp(-0.5 * ((np.arange(n) - i) * STEP / 2.5) ** 2)
        w = w - (w - constriction) * dip
    h = np.clip(0.55 * w + 0.4 * smooth_series(n, rng, 8.0 / STEP), 1.6, 6.0)
    floor = floor0 + np.cumsum(0.05 * smooth_series(n, rng, 8.0 / STEP)) * STEP
    cross = np.clip(cross_sd * smooth_series(n, rng, 8.0 / STEP), -0.3, 0.3)
    return Centreline(points, w, h, floor, cross)


def _lines(rng, width, width_sd, lo, hi, cross_sd, constriction):
    main = meander(np.zeros(2), rng.uniform(0, 2 * np.pi), rng.uniform(70, 110), rng, 35, 25, STEP)
    lines = [_tube(rng, main, width, width_sd, lo, hi, cross_sd, 0.0, constriction)]
    if rng.random() < 0.5:
        i = int(rng.integers(int(0.2 * len(main)), int(0.8 * len(main))))
        t = main[min(i + 1, len(main) - 1)] - main[max(i - 1, 0)]
        turn = rng.choice([-1, 1]) * np.deg2rad(rng.uniform(40, 80))
        pts = meander(
            main[i], np.arctan2(t[1], t[0]) + turn, rng.uniform(15, 30), rng, 30, 15, STEP
        )
        lines.append(
            _tube(rng, pts, 0.6 * width, 0.5 * width_sd, lo, hi, cross_sd, lines[0].floor[i])
        )
    return lines


def lava_tube_a(seed: int) -> World:
    """TA: a winding tube 2-10 m wide with a constriction, rough aa floor strewn with blocky
    basalt rocks (denser toward the walls), walls sloping up into the roof."""
    rng = family_rng("TA", seed)
    res = 0.1
    lines = _lines(rng, 6.0, 2.0, 2.0, 10.0, 0.03, rng.uniform(1.2, 2.0))
    raster = raster_around(lines, res, 3.0)
    sec = carve_passages(raster, lines, flat_fraction=0.45, wall_rise=0.5, roof_power=0.5)
    free0 = sec.u < 0.95
    ground = sec.ground + fractal_noise(raster, rng, [(1.5, 0.04), (0.4, 0.025), (0.12, 0.01)])
    ceiling = sec.ceiling + fractal_noise(raster, rng, [(2.0, 0.15), (0.3, 0.03)])
    area = free0.sum() * res**2
    k = int(0.15 * area)
    rc = np.concatenate(
        [scatter(rng, free0, raster, k), scatter(rng, free0 & (sec.u > 0.5), raster, k)]
    )
    rh = np.minimum(rng.exponential(0.1, len(rc)) + 0.02, 0.8)
    on_route = raster.sample((np.abs(sec.lateral) < 0.5).astype(float), rc, 0.0, order=0) > 0.5
    rh = np.where(on_route, np.minimum(rh, 0.12), rh)
    stamp_cones(ground, raster, rc, rh, rng.uniform(1.0, 2.0, len(rc)),
                raster.sample(ground, rc, 0.0), sharpness=0.6)  # fmt: skip
    nodes, edges = chain_graph(lines, 2.0)
    material = np.full(raster.shape, MATERIAL["basalt"], np.uint8)
    ceiling = ensure_headroom(raster, ground, ceiling, nodes, edges, 1.1)
    return World("TA", seed, raster, ground, ceiling, material, material.copy(),
                 np.full(raster.shape, np.nan, np.float32), nodes, edges, 0)  # fmt: skip


def lava_tube_b(seed: int) -> World:
    """TB: a wider tube (3-10 m) with a sandy, rippled floor tilted sideways up to ~17 deg
    and large breakdown piles (1-3 m, at the angle of repose, boulders on top) against a
    wall every 25-45 m; the robot's route swings to the other side around them."""
    rng = family_rng("TB", seed)
    res = 0.1
    lines = _lines(rng, 7.5, 1.5, 3.0, 10.0, 0.12, rng.uniform(3.0, 4.0))
    main = lines[0]
    n = len(main.points)
    t = main.tangents()
    nrm = np.stack([-t[:, 1], t[:, 0]], 1)
    # breakdown piles against one wall, the route offset toward the other
    s = np.arange(n) * STEP
    piles, offset = [], np.zeros(n)
    at = rng.uniform(10, 25)
    while at < s[-1] - 10:
        i = int(at / STEP)
        side = rng.choice([-1.0, 1.0])
        half = 0.5 * main.width[i]
        lat = side * rng.uniform(0.35, 0.6) * half
        shift = -side * rng.uniform(0.25, 0.4) * half
        offset += shift * np.exp(-0.5 * ((s - s[i]) / 6.0) ** 2)
        piles.append((i, lat, shift))
        at += rng.uniform(25, 45)
    route = Centreline(main.points + offset[:, None] * nrm, main.width, main.height, main.floor,
                       main.cross_slope)  # fmt: skip
    raster = raster_around(lines, res, 3.0)
    sec = carve_passages(raster, lines, flat_fraction=0.45, wall_rise=0.45, roof_power=0.5)
    x, y = raster.centres()
    ripple_dir = rng.uniform(0, np.pi)
    ground = sec.ground + fractal_noise(raster, rng, [(4.0, 0.06), (1.0, 0.015)])
    ground += 0.008 * np.sin(2 * np.pi * (x * np.cos(ripple_dir) + y * np.sin(ripple_dir)) / 0.35)
    ceiling = sec.ceiling + fractal_noise(raster, rng, [(3.0, 0.2), (0.4, 0.03)])
    material = np.full(raster.shape, MATERIAL["sand"], np.uint8)
    material[sec.u > 0.8] = MATERIAL["basalt"]
    for i, lat, shift in piles:
        centre = main.points[i] + lat * nrm[i]
        room = abs(lat - shift) - 0.8  # the pile's foot stays clear of the route
        h = min(rng.uniform(1.0, 3.0), 0.6 * room)
        if h < 0.3:
            continue
        base = raster.sample(ground, centre[None], 0.0)
        before = ground.copy()
        stamp_cones(ground, raster, centre[None], np.array([h]), 0.65, base, sharpness=0.9)
        pile = ground > before + 0.05
        material[pile] = MATERIAL["rubble"]
        k = int(rng.integers(8, 25))
        bc = scatter(rng, pile, raster, k)
        stamp_cones(ground, raster, bc, rng.uniform(0.3, 1.0, k), 1.2,
                    raster.sample(ground, bc, 0.0) - 0.1, sharpness=0.5)  # fmt: skip
    free0 = sec.u < 0.95
    k = int(0.02 * free0.sum() * res**2)
    bc = scatter(rng, free0 & (sec.u > 0.6), raster, k)
    stamp_cones(ground, raster, bc, rng.uniform(0.2, 0.7, k), 1.2,
                raster.sample(ground, bc, 0.0), sharpness=0.5)  # fmt: skip
    nodes, edges = chain_graph([route, *lines[1:]], 2.0)
    ceiling = ensure_headroom(raster, ground, ceiling, nodes, edges, 1.1)
    return World("TB", seed, raster, ground, ceiling, material,
                 np.full(raster.shape, MATERIAL["basalt"], np.uint8),
                 np.full(raster.shape, np.nan, np.float32), nodes, edges, 0)  # fmt: skip
