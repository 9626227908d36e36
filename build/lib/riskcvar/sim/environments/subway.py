"""The subway station: its atrium (SA, open hall 5-50 m with pillars, a platform edge above the
track bed, debris) and its basement offices (SO, corridors 1-10 m, doorways, furniture)."""

from __future__ import annotations

import itertools

import numpy as np

from riskcvar.sim.environments.common import family_rng, grid_graph, route_distance, scatter
from riskcvar.sim.terrain import Raster, fractal_noise, stamp_boxes, stamp_cones
from riskcvar.sim.world import MATERIAL, World


def _boxes(rng, centres, lo, hi, yaw_jitter=0.0, axis_aligned=True):
    """Sizes (n, 2), heights (n,) and yaws (n,) of ``len(centres)`` random boxes in [lo, hi]."""
    n = len(centres)
    dims = rng.uniform(lo, hi, (n, 3))
    yaw = (rng.integers(0, 2, n) * np.pi / 2) if axis_aligned else rng.uniform(0, np.pi, n)
    return dims[:, :2], dims[:, 2], yaw + yaw_jitter * rng.standard_normal(n)


def atrium(seed: int) -> World:
    """SA: a pillared hall with a high ceiling, its south side dropping 1-1.4 m into a track bed
    (rails, ballast) beyond the platform edge, benches, kiosks and scattered debris; a
    staircase in an alcove of the north wall. The robot walks the aisles between the pillars
    and along the platform edge."""
    rng = family_rng("SA", seed)
    res = 0.1
    width, depth = rng.uniform(38, 54), rng.uniform(26, 36)
    trench_w, trench_d, far = rng.uniform(4.5, 6.0), rng.uniform(1.0, 1.4), 3.0
    m = 1.0  # rock margin
    raster = Raster.covering(width + 2 * m, depth + far + trench_w + 2 * m + 5, res)
    x, y = raster.centres()
    ceil_h = rng.uniform(6.0, 9.0)
    y_edge = m + far + trench_w  # platform edge: the hall floor is north of it
    y_top = y_edge + depth
    hall = (x > m) & (x < m + width) & (y > m) & (y < y_top)
    ground = fractal_noise(raster, rng, [(8.0, 0.015), (0.5, 0.003)])
    material = np.full(raster.shape, MATERIAL["tile"], np.uint8)
    trench = (y > m + far) & (y < y_edge)
    ground = np.where(trench, ground - trench_d, ground)
    material[trench] = MATERIAL["rubble"]
    # rails, 1.435 m apart, in the middle of the track bed
    yc = m + far + 0.5 * trench_w
    rails = trench & ((np.abs(y - (yc - 0.72)) < 0.05) | (np.abs(y - (yc + 0.72)) < 0.05))
    ground = np.where(rails, ground + 0.16, ground)
    material[rails] = MATERIAL["metal"]
    # pillars on a grid, the first row 3.5 m from the edge; some are missing
    pitch = rng.uniform(7.0, 10.0)
    nx = max(int((width - 2.0) // pitch), 1)
    x_start = m + 0.5 * (width - nx * pitch)
    px = x_start + (np.arange(nx) + 0.5) * pitch
    ny = max(int((depth - 3.5) // pitch), 1)
    py = y_edge + 3.5 + np.arange(ny) * pitch
    gx, gy = np.meshgrid(px, py)
    pil = np.stack([gx.ravel(), gy.ravel()], 1)
    pil = pil[rng.random(len(pil)) > 0.1]
    psize = rng.uniform(0.6, 1.0)
    ceiling = np.full(raster.shape, ceil_h)
    # ceiling beams over the pillar rows
    for yb in py:
        ceiling = np.where(np.abs(y - yb) < 0.3, ceil_h - 0.7, ceiling)
    stamp_boxes(
        ground, raster, pil, np.full((len(pil), 2), psize), np.zeros(len(pil)),
        np.full(len(pil), ceil_h + 1.0), material, np.full(len(pil), MATERIAL["paint"]),
    )  # fmt: skip
    # aisles: x between pillar columns, y on the platform lane and between pillar rows
    ax = np.concatenate(
        [[x_start + 1.0], x_start + np.arange(1, nx) * pitch, [x_start + nx * pitch - 1.0]]
    )
    ay = np.concatenate(
        [[y_edge + 1.8], py[:-1] + 0.5 * pitch, [min(py[-1] + 0.5 * pitch, y_top - 1.5)]]
    )
    nodes, edges = grid_graph(ax, ay)
    clear = route_distance(raster, nodes, edges)
    floor_area = hall & ~trench & (clear > 1.2)
    # benches and kiosks near pillars, boxes and chunks of concrete as debris
    nb = int(rng.integers(4, 12))
    c = pil[rng.integers(0, len(pil), nb)] + rng.normal(0, 1.0, (nb, 2))
    sz, _, yaw = _boxes(rng, c, [1.6, 0.4, 0], [2.2, 0.5, 0])
    ok = raster.sample(clear, c, cval=0.0) > 1.6
    stamp_boxes(ground, raster, c[ok], sz[ok], yaw[ok], np.full(ok.sum(), 0.45), material,
                np.full(ok.sum(), MATERIAL["wood"]))  # fmt: skip
    nk = int(rng.integers(2, 6))
    c = scatter(rng, floor_area & (clear > 2.2), raster, nk)
    sz, h, yaw = _boxes(rng, c, [0.8, 0.6, 1.2], [1.6, 1.0, 2.0])
    stamp_boxes(ground, raster, c, sz, yaw, h, material, np.full(nk, MATERIAL["metal"]))
    nd = int(rng.integers(40, 120))
    c = scatter(rng, hall & (clear > 0.9), raster, nd)
    sz, h, yaw = _boxes(rng, c, [0.1, 0.1, 0.03], [0.6, 0.5, 0.35], axis_aligned=False)
    small = raster.sample(clear, c, cval=0.0) < 1.2
    h = np.where(small, np.minimum(h, 0.1), h)
    base = raster.sample(ground, c, cval=0.0)
    stamp_boxes(ground, raster, c, sz, yaw, base + h, material,
                rng.choice([MATERIAL["cardboard"], MATERIAL["concrete"]], nd))  # fmt: skip
    nr = int(rng.integers(20, 60))
    c = scatter(rng, hall & (clear > 0.6), raster, nr)
    stamp_cones(ground, raster, c, rng.uniform(0.03, 0.12, nr), 1.0, raster.sample(ground, c, 0.0))
    # staircase in an alcove of the north wall, rising 0.17 m per 0.3 m tread
    sx = rng.uniform(m + 3, m + width - 6)
    stairs = (x > sx) & (x < sx + 3.0) & (y >= y_top) & (y < y_top + 4.5)
    ground = np.where(stairs, 0.17 * np.floor((y - y_top) / 0.3 + 1), ground)
    open_ = hall | stairs
    ground = np.where(open_, ground, ceil_h + 1.0)
    material[~open_] = MATERIAL["paint"]
    start = int(rng.integers(0, len(nodes)))
    return World("SA", seed, raster, ground, ceiling, material,
                 np.full(raster.shape, MATERIAL["concrete"], np.uint8),
                 np.full(raster.shape, np.nan, np.float32), nodes, edges, start)  # fmt: skip


def office(seed: int) -> World:
    """SO: rows of offices (3-8 m wide) between corridors (1-2.5 m), joined by end corridors;
    each office opens onto a corridor by a 0.9-1.2 m doorway with a threshold; desks,
    cabinets, chairs and boxes inside, boxes along the corridors; a dropped corridor ceiling.
    The robot walks the corridors and visits offices through their doors."""
    rng = family_rng("SO", seed)
    res = 0.1
    wall, m = 0.2, 1.0
    n_rows = int(rng.integers(3, 5))
    corr_w = rng.uniform(1.2, 2.4, n_rows - 1)
    room_d = rng.uniform(3.5, 6.5, n_rows)
    length = rng.uniform(30, 44)
    end_w = rng.uniform(1.5, 2.5)
    height = m + room_d.sum() + corr_w.sum() + (2 * n_rows) * wall + 2
    raster = Raster.covering(length + 2 * end_w + 2 * m + 2 * wall, height, res)
    free = np.zeros(raster.shape)
    x_in0, x_in1 = m + end_w + wall, m + end_w + wall + length  # office block's x range
    rects, doors, nodes, edges = [], [], [], []
    # rows of rooms alternate with corridors from bottom to top
    yb = m + wall
    corr_y = []
    rows = []
    for r in range(n_rows):
        rows.append((yb, yb + room_d[r]))
        yb += room_d[r] + wall
        if r < n_rows - 1:
            corr_y.append(yb + 0.5 * corr_w[r])
            rects.append((0.5 * (x_in0 + x_in1), corr_y[-1], length + 2 * wall + 0.01, corr_w[r]))
            yb += corr_w[r] + wall
    y_lo, y_hi = m + wall, yb - wall
    for xe in (m + 0.5 * end_w, m + end_w + 2 * wall + length + 0.5 * end_w):
        rects.append((xe, 0.5 * (y_lo + y_hi), end_w, y_hi - y_lo))
    rect = np.array(rects)
    stamp_boxes(free, raster, rect[:, :2], rect[:, 2:], np.zeros(len(rect)), np.ones(len(rect)))
    corridor = free > 0
    # corridor graph: two end corridors and every corridor, door positions added later
    x_ends = (m + 0.5 * end_w, m + end_w + 2 * wall + length + 0.5 * end_w)
    node_list = [(x_ends[0], cy) for cy in corr_y] + [(x_ends[1], cy) for cy in corr_y]
    door_nodes: list[list[tuple[float, int]]] = [[] for _ in corr_y]
    room_rects = []
    for r, (y0, y1) in enumerate(rows):
        cuts = [x_in0]
        while cuts[-1] < x_in1 - 3.0:
            cuts.append(cuts[-1] + rng.uniform(3.0, 8.0))
        cuts[-1] = x_in1
        for a, b in itertools.pairwise(cuts):
            room_rects.append((0.5 * (a + b), 0.5 * (y0 + y1), b - a - wall, y1 - y0))
            below = r - 1 if r > 0 else None
            above = r if r < n_rows - 1 else None
            side = [s for s in (below, above) if s is not None]
            ci = side[int(rng.integers(0, len(side)))]
            dw = rng.uniform(0.9, 1.2)
            dx = rng.uniform(a + 0.4 + dw / 2, max(b - 0.4 - dw / 2, a + 0.41 + dw / 2))
            dy = y0 - 0.5 * wall if ci == below else y1 + 0.5 * wall
            doors.append((dx, dy, dw, wall + 0.02))
            inside = (
                y0 + min(1.8, 0.5 * (y1 - y0)) if ci == below else y1 - min(1.8, 0.5 * (y1 - y0))
            )
            node_list.append((dx, inside))
            door_nodes[ci].append((dx, len(node_list) - 1))
    node_list = list(node_list)
    n_c = len(corr_y)
    for ci, cy in enumerate(corr_y):
        stops = sorted(door_nodes[ci])
        chain = [ci] + [len(node_list) + k for k in range(len(stops))] + [n_c + ci]
        for dx, room_node in stops:
            node_list.append((dx, cy))
            edges.append((len(node_list) - 1, room_node))
        edges += list(itertools.pairwise(chain))
    for k in range(n_c - 1):
        edges += [(k, k + 1), (n_c + k, n_c + k + 1)]
    nodes = np.array(node_list)
    edges = np.array(edges)
    rr, dd = np.array(room_rects), np.array(doors)
    stamp_boxes(free, raster, rr[:, :2], rr[:, 2:], np.zeros(len(rr)), np.ones(len(rr)))
    stamp_boxes(free, raster, dd[:, :2], dd[:, 2:], np.zeros(len(dd)), np.ones(len(dd)))
    open_ = free > 0
    ceil_room = rng.uniform(2.6, 3.1)
    ceiling = np.where(corridor, ceil_room - 0.3, ceil_room)
    ground = fractal_noise(raster, rng, [(6.0, 0.01), (0.4, 0.002)])
    material = np.full(raster.shape, MATERIAL["tile"], np.uint8)
    # door thresholds
    stamp_boxes(ground, raster, dd[:, :2], np.stack([dd[:, 2], np.full(len(dd), 0.1)], 1),
                np.zeros(len(dd)), np.full(len(dd), 0.02))  # fmt: skip
    clear = route_distance(raster, nodes, edges)
    # furniture: desks, cabinets, chairs and boxes, off the robot's way
    kinds = np.array([[1.2, 0.6, 0.74, 1.6, 0.8, 0.76],  # desk
                      [0.4, 0.8, 1.5, 0.5, 1.2, 2.0],  # cabinet
                      [0.45, 0.45, 0.8, 0.55, 0.55, 1.0],  # chair
                      [0.3, 0.3, 0.25, 0.7, 0.6, 0.7]])  # box  # fmt: skip
    mats = np.array([MATERIAL["wood"], MATERIAL["metal"], MATERIAL["cardboard"],
                     MATERIAL["cardboard"]])  # fmt: skip
    room_mask = open_ & ~corridor
    n = int(rng.integers(4, 8) * len(rr))
    c = scatter(rng, room_mask & (clear > 0.9), raster, n)
    kind = rng.integers(0, 4, n)
    d = rng.uniform(kinds[kind, :3], kinds[kind, 3:])
    yaw = rng.integers(0, 2, n) * np.pi / 2 + 0.1 * rng.standard_normal(n)
    ok = raster.sample(clear, c, cval=0.0) > 0.7 + 0.5 * np.hypot(d[:, 0], d[:, 1])
    stamp_boxes(ground, raster, c[ok], d[ok, :2], yaw[ok], d[ok, 2], material, mats[kind[ok]])
    n = int(rng.integers(10, 30))
    c = scatter(rng, corridor & (clear > 0.5), raster, n)
    d = rng.uniform([0.3, 0.3, 0.2], [0.6, 0.6, 0.6], (n, 3))
    ok = raster.sample(clear, c, cval=0.0) > 0.7 + 0.5 * np.hypot(d[:, 0], d[:, 1])
    stamp_boxes(ground, raster, c[ok], d[ok, :2], np.zeros(ok.sum()), d[ok, 2], material,
                np.full(ok.sum(), MATERIAL["cardboard"]))  # fmt: skip
    ground = np.where(open_, ground, ceil_room + 0.5)
    material[~open_] = MATERIAL["paint"]
    start = int(rng.integers(0, n_c))
    return World("SO", seed, raster, ground, ceiling, material,
                 np.full(raster.shape, MATERIAL["paint"], np.uint8),
                 np.full(raster.shape, np.nan, np.float32), nodes, edges, start)  # fmt: skip
