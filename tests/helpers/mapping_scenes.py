"""Point clouds of simple scenes with known geometry, for the mapping and cost tests.

Surfaces are sampled on regular lattices (no sensor model): the answers then follow from the
geometry alone. Coordinates are the robot frame (z = 0 at the ground under the robot).
"""

from __future__ import annotations

import numpy as np

from riskcvar.io.pointcloud import PointCloud


def lattice(x0: float, x1: float, y0: float, y1: float, step: float) -> np.ndarray:
    """(N, 2) points on a lattice of ``step`` over [x0, x1) x [y0, y1)."""
    xs = np.arange(x0 + step / 2, x1, step)
    ys = np.arange(y0 + step / 2, y1, step)
    x, y = np.meshgrid(xs, ys)
    return np.column_stack([x.ravel(), y.ravel()])


def surface(xy: np.ndarray, z: np.ndarray | float) -> np.ndarray:
    return np.column_stack([xy, np.broadcast_to(z, (len(xy),))])


def floor(half: float = 5.0, step: float = 0.05, z: float = 0.0) -> np.ndarray:
    return surface(lattice(-half, half, -half, half, step), z)


def box(x0: float, x1: float, y0: float, y1: float, top: float, step: float = 0.05) -> np.ndarray:
    """The top and the four vertical sides of a box standing on z = 0."""
    parts = [surface(lattice(x0, x1, y0, y1, step), top)]
    zs = np.arange(step / 2, top, step)
    for fixed, lo, hi, axis in ((x0, y0, y1, 0), (x1, y0, y1, 0), (y0, x0, x1, 1), (y1, x0, x1, 1)):
        t, h = np.meshgrid(np.arange(lo + step / 2, hi, step), zs)
        pts = np.zeros((t.size, 3))
        pts[:, axis] = fixed
        pts[:, 1 - axis] = t.ravel()
        pts[:, 2] = h.ravel()
        parts.append(pts)
    return np.concatenate(parts)


def cloud(*parts: np.ndarray, noise: float = 0.0, seed: int = 0) -> PointCloud:
    xyz = np.concatenate(parts) if parts else np.zeros((0, 3))
    if noise:
        xyz = xyz + np.random.default_rng(seed).normal(0.0, noise, xyz.shape)
    return PointCloud(xyz)
