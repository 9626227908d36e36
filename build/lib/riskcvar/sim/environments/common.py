"""Building blocks shared by the environment families: passage graphs, meandering centrelines,
and the cross-section of a natural passage (cave, lava tube) around its centreline."""

from __future__ import annotations

import zlib
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from riskcvar.sim.terrain import Raster, centreline_field, densify, smooth_noise


def family_rng(env: str, seed: int) -> np.random.Generator:
    """The random stream of world ``seed`` of family ``env``: families never share one."""
    return np.random.default_rng([int(seed), zlib.crc32(env.encode())])


def grid_graph(xs: np.ndarray, ys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Nodes at every (x, y) of two 1-D coordinate lists, 4-connected (aisles, tunnel grids)."""
    gx, gy = np.meshgrid(xs, ys)
    nodes = np.stack([gx.ravel(), gy.ravel()], 1)
    idx = np.arange(gx.size).reshape(gx.shape)
    edges = np.concatenate(
        [np.stack([idx[:, :-1].ravel(), idx[:, 1:].ravel()], 1),
         np.stack([idx[:-1, :].ravel(), idx[1:, :].ravel()], 1)]
    )  # fmt: skip
    return nodes, edges


def edge_points(nodes: np.ndarray, edges: np.ndarray, step: float) -> np.ndarray:
    """Points along every edge of a graph, at most ``step`` apart."""
    a, b = nodes[edges[:, 0]], nodes[edges[:, 1]]
    n = int(np.ceil(np.max(np.linalg.norm(b - a, axis=1)) / step)) + 1
    t = np.linspace(0, 1, n)
    return (a[:, None] + (b - a)[:, None] * t[None, :, None]).reshape(-1, 2)


def route_distance(raster: Raster, nodes: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """Distance (m) from every cell to the passage graph: keeps obstacles off the robot's way."""
    return centreline_field(raster, edge_points(nodes, edges, 0.5 * raster.resolution))[0]


def smooth_series(n: int, rng: np.random.Generator, sigma: float) -> np.ndarray:
    """A smooth random 1-D series of unit std (``sigma`` in samples)."""
    x = ndimage.gaussian_filter1d(rng.standard_normal(n + int(6 * sigma)), sigma)
    x = x[int(3 * sigma) : int(3 * sigma) + n]
    return (x - x.mean()) / max(float(x.std()), 1e-12)


def meander(
    start: np.ndarray,
    heading: float,
    length: float,
    rng: np.random.Generator,
    amplitude_deg: float,
    wavelength: float,
    step: float = 0.25,
) -> np.ndarray:
    """A winding centreline: heading wanders smoothly around ``heading`` by about
    ``amplitude_deg`` with bends ``wavelength`` m apart (it never doubles back)."""
    n = int(length / step) + 1
    h = heading + np.deg2rad(amplitude_deg) * smooth_series(n, rng, wavelength / step / 4)
    h = np.clip(h, heading - np.deg2rad(80), heading + np.deg2rad(80))
    d = np.stack([np.cos(h), np.sin(h)], 1) * step
    return start + np.concatenate([[np.zeros(2)], np.cumsum(d[:-1], axis=0)])


@dataclass
class Centreline:
    """A natural passage's centreline and its cross-section parameters along it (per point):
    wall-to-wall ``width``, ``height`` (floor to roof at the centre), ``floor`` level,
    ``cross_slope`` (tan of the floor's sideways tilt)."""

    points: np.ndarray
    width: np.ndarray
    height: np.ndarray
    floor: np.ndarray
    cross_slope: np.ndarray

    def tangents(self) -> np.ndarray:
        t = np.gradient(self.points, axis=0)
        return t / np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-9)


def raster_around(lines: list[Centreline], resolution: float, margin: float) -> Raster:
    """The smallest raster holding every passage (half its widest width around the
    centrelines) plus ``margin`` m of rock."""
    pts = np.concatenate([ln.points for ln in lines])
    margin = margin + 0.5 * max(float(ln.width.max()) for ln in lines)
    lo = pts.min(0) - margin
    hi = pts.max(0) + margin
    shape = (int(np.ceil((hi[1] - lo[1]) / resolution)), int(np.ceil((hi[0] - lo[0]) / resolution)))
    return Raster(shape, resolution, float(lo[0]), float(lo[1]))


@dataclass
class Section:
    """Per-cell passage coordinates: ``u`` = distance from the centreline over half-width
    (1 at the wall foot), ``lateral`` signed offset (m, + to the left), ``along`` index of the
    nearest centreline point, ``line`` which centreline, and the base ``ground``/``ceiling``."""

    u: np.ndarray
    lateral: np.ndarray
    along: np.ndarray
    line: np.ndarray
    ground: np.ndarray
    ceiling: np.ndarray


def carve_passages(
    raster: Raster,
    lines: list[Centreline],
    flat_fraction: float,
    wall_rise: float,
    roof_power: float = 0.5,
    seam_smoothing: float = 0.3,
) -> Section:
    """Ground and ceiling of passages around centrelines, with a rounded cross-section.

    With u = d / (width / 2): the floor is flat (plus cross slope) for u < ``flat_fraction``
    and rises as ``wall_rise * height * ((u - f) / (1 - f))^2`` toward the walls (sloping lower
    walls); the roof is ``height * (1 - u^2)^roof_power``. Past u = 1 the ground keeps rising
    and the roof falls, so rock closes the passage. Seams where two centrelines' regions meet
    are smoothed over ``seam_smoothing`` m."""
    pts = np.concatenate([ln.points for ln in lines])
    cat = {k: np.concatenate([getattr(ln, k) for ln in lines]) for k in
           ("width", "height", "floor", "cross_slope")}  # fmt: skip
    tang = np.concatenate([ln.tangents() for ln in lines])
    line_id = np.concatenate([np.full(len(ln.points), i) for i, ln in enumerate(lines)])
    dist, owner = centreline_field(raster, pts)
    x, y = raster.centres()
    dx, dy = x - pts[owner, 0], y - pts[owner, 1]
    lateral = tang[owner, 0] * dy - tang[owner, 1] * dx
    half = 0.5 * cat["width"][owner]
    u = dist / half
    h = cat["height"][owner]
    z0 = cat["floor"][owner] + cat["cross_slope"][owner] * np.clip(lateral, -half, half)
    f = flat_fraction
    rise = wall_rise * h * (np.clip(np.minimum(u, 1) - f, 0, None) / (1 - f)) ** 2
    roof = h * np.clip(1 - np.minimum(u, 1) ** 2, 0, 1) ** roof_power
    beyond = np.clip((u - 1) * half, 0, 2.0)  # rock: 4 m above the floor is enough
    ground = z0 + rise + 2 * beyond
    ceiling = z0 + roof - 2 * beyond
    sig = seam_smoothing / raster.resolution
    if sig > 0:
        ground = ndimage.gaussian_filter(ground, sig)
        ceiling = ndimage.gaussian_filter(ceiling, sig)
    start = np.concatenate([[0], np.cumsum([len(ln.points) for ln in lines])[:-1]])
    along = owner - start[line_id[owner]]
    return Section(u, lateral, along, line_id[owner], ground, ceiling)


def chain_graph(lines: list[Centreline], spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """Nodes every ``spacing`` m along each centreline, chained; each later line's first node
    is joined to the nearest node of the lines before it (branches)."""
    nodes, edges, count = [], [], 0
    for ln in lines:
        p = ln.points
        step = max(round(float(spacing / np.linalg.norm(p[1] - p[0]))), 1)
        sel = p[::step]
        if count:
            prev = np.concatenate(nodes)
            j = int(np.argmin(np.linalg.norm(prev - sel[0], axis=1)))
            edges.append(np.array([[j, count]]))
        idx = count + np.arange(len(sel))
        edges.append(np.stack([idx[:-1], idx[1:]], 1))
        nodes.append(sel)
        count += len(sel)
    return np.concatenate(nodes), np.concatenate(edges)


def ensure_headroom(
    raster: Raster,
    ground: np.ndarray,
    ceiling: np.ndarray,
    nodes: np.ndarray,
    edges: np.ndarray,
    headroom: float,
    corridor: float = 0.5,
) -> np.ndarray:
    """The ceiling raised, smoothly, wherever it hangs lower than ``headroom`` above the
    ground within ``corridor`` m of the passage graph: the robot's route never squeezes its
    body (or its sensor) into the rock."""
    near = route_distance(raster, nodes, edges) < corridor
    need = np.where(near, np.clip(ground + headroom - ceiling, 0.0, None), 0.0)
    if not need.any():
        return ceiling
    k = max(round(0.6 / raster.resolution), 1)
    spread = ndimage.gaussian_filter(ndimage.maximum_filter(need, size=2 * k + 1), k / 2)
    return ceiling + np.maximum(spread, need)


def scatter(rng: np.random.Generator, mask: np.ndarray, raster: Raster, n: int) -> np.ndarray:
    """``n`` random points (n, 2) uniformly over the cells where ``mask`` holds."""
    cells = np.flatnonzero(mask)
    if len(cells) == 0 or n <= 0:
        return np.zeros((0, 2))
    pick = cells[rng.integers(0, len(cells), n)]
    i, j = np.unravel_index(pick, raster.shape)
    jitter = rng.random((n, 2)) - 0.5
    x = raster.x0 + (j + 0.5 + jitter[:, 0]) * raster.resolution
    y = raster.y0 + (i + 0.5 + jitter[:, 1]) * raster.resolution
    return np.stack([x, y], 1)


def unit_noise(raster: Raster, rng: np.random.Generator, wavelength: float) -> np.ndarray:
    """Smooth unit-std noise with features about ``wavelength`` m across."""
    return smooth_noise(raster.shape, rng, max(wavelength / raster.resolution / 4.0, 0.5))


__all__ = [
    "Centreline",
    "Section",
    "carve_passages",
    "chain_graph",
    "densify",
    "edge_points",
    "ensure_headroom",
    "family_rng",
    "grid_graph",
    "meander",
    "raster_around",
    "route_distance",
    "scatter",
    "smooth_series",
    "unit_noise",
]
