"""Raster primitives the world generators are built from: noise fields, stamped rocks and boxes,
passage masks from centrelines. All vectorized (numpy / scipy.ndimage), no loop over cells.

A world is 2.5-D on a regular raster in the world frame (x east, y north, z up): arrays are
indexed ``[row, col] = [y, x]`` like ``riskcvar.grid``; cell ``[i, j]`` has its centre at
``(x0 + (j + 0.5) res, y0 + (i + 0.5) res)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage


@dataclass(frozen=True)
class Raster:
    """A world raster: ``shape`` = (rows, cols), ``resolution`` m per cell, lower-left corner
    ``(x0, y0)``."""

    shape: tuple[int, int]
    resolution: float
    x0: float = 0.0
    y0: float = 0.0

    @classmethod
    def covering(cls, width: float, height: float, resolution: float) -> Raster:
        """A raster over ``[0, width) x [0, height)`` m."""
        return cls(
            (int(np.ceil(height / resolution)), int(np.ceil(width / resolution))), resolution
        )

    @property
    def size_m(self) -> tuple[float, float]:
        """(width, height) in metres."""
        return (self.shape[1] * self.resolution, self.shape[0] * self.resolution)

    def centres(self) -> tuple[np.ndarray, np.ndarray]:
        """(x, y) of every cell centre, each of ``shape``."""
        x = self.x0 + (np.arange(self.shape[1]) + 0.5) * self.resolution
        y = self.y0 + (np.arange(self.shape[0]) + 0.5) * self.resolution
        return np.meshgrid(x, y, indexing="xy")

    def fractional_index(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(row, col) as floats, such that integers are cell centres (for interpolation)."""
        col = (xy[..., 0] - self.x0) / self.resolution - 0.5
        row = (xy[..., 1] - self.y0) / self.resolution - 0.5
        return row, col

    def sample(self, field: np.ndarray, xy: np.ndarray, cval: float, order: int = 1) -> np.ndarray:
        """``field`` interpolated (bilinear by default) at ``xy`` (..., 2), ``cval`` outside."""
        row, col = self.fractional_index(np.asarray(xy, dtype=np.float64))
        out = ndimage.map_coordinates(
            field, [row.ravel(), col.ravel()], order=order, mode="constant", cval=cval
        )
        return out.reshape(row.shape)


def smooth_noise(
    shape: tuple[int, int], rng: np.random.Generator, sigma_cells: float
) -> np.ndarray:
    """White noise low-passed by a Gaussian of ``sigma_cells`` and rescaled to unit std."""
    n = ndimage.gaussian_filter(rng.standard_normal(shape), sigma_cells, mode="wrap")
    return n / max(float(n.std()), 1e-12)


def fractal_noise(
    raster: Raster, rng: np.random.Generator, components: list[tuple[float, float]]
) -> np.ndarray:
    """Sum of smooth noise fields, one per ``(wavelength_m, amplitude_m)``: terrain roughness
    with a chosen spectrum (long gentle undulation plus short sharp texture)."""
    out = np.zeros(raster.shape)
    for wavelength, amplitude in components:
        sigma = max(wavelength / raster.resolution / 4.0, 0.5)
        out += amplitude * smooth_noise(raster.shape, rng, sigma)
    return out


def _patches(
    raster: Raster, centres: np.ndarray, radius: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Flat indices, validity and (dx, dy) offsets in metres of a (2r+1)^2 patch around each
    centre: the shared machinery for stamping many shapes at once without a loop."""
    r = int(np.ceil(radius / raster.resolution))
    off = np.arange(-r, r + 1)
    oy, ox = np.meshgrid(off, off, indexing="ij")
    row, col = raster.fractional_index(centres)
    ci, cj = np.round(row).astype(np.int64), np.round(col).astype(np.int64)
    ii = ci[:, None, None] + oy[None]
    jj = cj[:, None, None] + ox[None]
    valid = (ii >= 0) & (ii < raster.shape[0]) & (jj >= 0) & (jj < raster.shape[1])
    dx = raster.x0 + (jj + 0.5) * raster.resolution - centres[:, 0, None, None]
    dy = raster.y0 + (ii + 0.5) * raster.resolution - centres[:, 1, None, None]
    flat = np.where(valid, ii * raster.shape[1] + jj, 0)
    return flat, valid, dx, dy


def stamp_max(field: np.ndarray, flat: np.ndarray, values: np.ndarray, keep: np.ndarray) -> None:
    """``field[cell] = max(field[cell], value)`` for every stamped cell where ``keep``."""
    np.maximum.at(field.reshape(-1), flat[keep], values[keep])


def stamp_cones(
    field: np.ndarray,
    raster: Raster,
    centres: np.ndarray,
    heights: np.ndarray,
    slope: float | np.ndarray,
    base: np.ndarray | float = 0.0,
    sharpness: float = 1.0,
) -> None:
    """Raise ``field`` to cones (rocks, rubble and breakdown piles): apex ``base + height`` at
    each centre, falling at ``slope`` (rise / run); ``sharpness`` > 1 makes the flanks concave
    (spiky rocks), < 1 convex (rounded boulders)."""
    if len(centres) == 0:
        return
    heights = np.asarray(heights, dtype=np.float64)
    slope = np.broadcast_to(np.asarray(slope, dtype=np.float64), heights.shape)
    base = np.broadcast_to(np.asarray(base, dtype=np.float64), heights.shape)
    radius = float(np.max(heights / slope)) + raster.resolution
    flat, valid, dx, dy = _patches(raster, centres, radius)
    rad = np.maximum(heights / slope, 1e-6)[:, None, None]
    u = np.clip(1.0 - np.hypot(dx, dy) / rad, 0.0, 1.0)
    z = base[:, None, None] + heights[:, None, None] * u**sharpness
    stamp_max(field, flat, z, valid & (u > 0))


def stamp_boxes(
    field: np.ndarray,
    raster: Raster,
    centres: np.ndarray,
    sizes: np.ndarray,
    yaws: np.ndarray,
    tops: np.ndarray,
    label: np.ndarray | None = None,
    labels: np.ndarray | None = None,
) -> None:
    """Raise ``field`` to ``tops`` inside rotated rectangles (furniture, boxes, pillars, debris);
    ``sizes`` (N, 2) full lengths along the box's own x and y. Optionally write ``labels`` (N,)
    into the ``label`` raster (the material) where a box is the new top."""
    if len(centres) == 0:
        return
    sizes = np.asarray(sizes, dtype=np.float64)
    radius = 0.5 * float(np.max(np.hypot(sizes[:, 0], sizes[:, 1]))) + raster.resolution
    flat, valid, dx, dy = _patches(raster, centres, radius)
    c, s = np.cos(yaws)[:, None, None], np.sin(yaws)[:, None, None]
    u, v = c * dx + s * dy, -s * dx + c * dy
    inside = (np.abs(u) <= 0.5 * sizes[:, 0, None, None]) & (
        np.abs(v) <= 0.5 * sizes[:, 1, None, None]
    )
    keep = valid & inside
    z = np.broadcast_to(np.asarray(tops, dtype=np.float64)[:, None, None], flat.shape)
    if label is not None and labels is not None:
        before = field.reshape(-1)[flat[keep]].copy()
        stamp_max(field, flat, z, keep)
        won = field.reshape(-1)[flat[keep]] > before
        lab = np.broadcast_to(np.asarray(labels)[:, None, None], flat.shape)[keep]
        label.reshape(-1)[flat[keep][won]] = lab[won]
    else:
        stamp_max(field, flat, z, keep)


def densify(polyline: np.ndarray, step: float) -> np.ndarray:
    """Points along a polyline (N, 2) at most ``step`` apart (vertices kept)."""
    seg = np.diff(polyline, axis=0)
    n = np.maximum(np.ceil(np.linalg.norm(seg, axis=1) / step).astype(int), 1)
    idx = np.repeat(np.arange(len(seg)), n)
    start = np.cumsum(n) - n
    t = (np.arange(len(idx)) - start[idx]) / n[idx]
    idx, t = np.append(idx, len(seg) - 1), np.append(t, 1.0)
    return polyline[idx] + seg[idx] * t[:, None]


def centreline_field(raster: Raster, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distance (m) from every cell to the nearest of ``points`` (N, 2) and that point's index,
    from one Euclidean distance transform: a passage's local width, height or floor level at a
    cell is then ``values[index]``."""
    row, col = raster.fractional_index(points)
    i = np.clip(np.round(row).astype(int), 0, raster.shape[0] - 1)
    j = np.clip(np.round(col).astype(int), 0, raster.shape[1] - 1)
    seeds = np.ones(raster.shape, dtype=bool)
    seeds[i, j] = False
    dist, (fi, fj) = ndimage.distance_transform_edt(
        seeds, sampling=raster.resolution, return_indices=True
    )
    owner = np.zeros(raster.shape, dtype=np.int64)
    owner[i, j] = np.arange(len(points))
    return dist, owner[fi, fj]
