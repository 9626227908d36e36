"""The handcrafted cost's per-cell loops, compiled (numba): the plane fit's window sums and its
least squares, and the ray march of the shadow depth.

Why compiled: each of these is a few arithmetic operations per cell (and window offset), on
two dozen sums and intermediates per cell, which numpy would hold as that many temporaries of
the map's size and walk one operation at a time. The plane sums work on the known cells only
and read their window through a ring buffer of ``k`` rows of row sums, filled by scattering
each known cell into the columns of its row's window: the cost follows the known cells, not
the grid, and the buffer stays in the core's cache. (The window extremes and counts stay
numpy's doubling in ``terrain``, and the ramp's Gaussian moments numpy's: compiled, they were
no faster.)

The kernels release the GIL (``nogil``): the stream maps two clouds at once in two threads.
They are compiled on first use and cached beside this file (``cache``; numba falls back to
its user-wide cache where the install is read-only). No ``fastmath``: the float operations
are IEEE's, in a stated order, so the ray march steps exactly as ``GridSpec.cell_of``.

Precision is the numpy code's (tests/test_cost_reference.py): sums of the known mask and its
offsets are exact integers in float64; the sums of z, z^2 and the variances are float64 (the
plane's residual cancels them), in another order of summation.
"""

from __future__ import annotations

import math

import numba
import numpy as np

_JIT = {"cache": True, "nogil": True}


@numba.njit(**_JIT)
def _split(at: np.ndarray, w: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(rows, cols, starts) of the sorted flat cells ``at`` of a grid ``w`` wide: each cell's row
    and column, and where each run of cells in one row starts in ``at`` (the last entry its
    end). Counted up row by row: an integer division costs more than a window's step."""
    n = len(at)
    rows, cols = np.empty(n, dtype=np.int64), np.empty(n, dtype=np.int64)
    starts = np.empty(n + 1, dtype=np.int64)
    row, first, runs = 0, 0, 0
    for c in range(n):
        while at[c] >= first + w:
            row, first = row + 1, first + w
        rows[c], cols[c] = row, at[c] - first
        if c == 0 or row != rows[c - 1]:
            starts[runs] = c
            runs += 1
    starts[runs] = n
    return rows, cols, starts[: runs + 1]


#: The row sums ``plane_sums`` keeps per column: the mask's offsets^0,1,2; z's ^0,1; z^2; the
#: variance's ^0,1,2.
_ROW_SUMS = 9


@numba.njit(**_JIT)
def _six(o: np.ndarray, first: int, p0: float, p1: float, p2: float, dy: float) -> None:
    """Add one window row's share (row sums ``p0, p1, p2`` of a weight times dx^0,1,2, at row
    offset ``dy``) to the weight's moments (0,0), (1,0), (0,1), (2,0), (1,1), (0,2) in
    ``o[first:first + 6]``."""
    o[first] += p0
    o[first + 1] += p1
    o[first + 2] += p0 * dy
    o[first + 3] += p2
    o[first + 4] += p1 * dy
    o[first + 5] += p0 * dy * dy


@numba.njit(**_JIT)
def plane_sums(
    z: np.ndarray, known: np.ndarray, var: np.ndarray, with_var: bool, r: int, at: np.ndarray
) -> np.ndarray:
    """(16, len(at)) float64: over the known cells n of the (2r + 1)^2 window of each flat cell
    c of ``at`` (sorted), with (dx, dy) = n - c in cells (column, row): the mask's sums of
    1, dx, dy, dx^2, dx dy, dy^2; z's of 1, dx, dy; z^2's; the variance's of the mask's six
    (rows 10-15, 0 without ``with_var``)."""
    h, w = known.shape
    k = 2 * r + 1
    out = np.zeros((len(at), 16))
    rows = np.zeros((k, w, _ROW_SUMS))
    stored = np.full(k, -1, dtype=np.int64)
    rows_of, cols, starts = _split(at, w)
    for g in range(len(starts) - 1):
        n0, n1 = starts[g], starts[g + 1]
        ic = rows_of[n0]
        for i in range(max(ic - r, 0), min(ic + r, h - 1) + 1):
            slot = i % k
            s = rows[slot]
            if stored[slot] != i:
                stored[slot] = i
                s[:, :] = 0.0
                for jn in range(w):
                    if not known[i, jn]:
                        continue
                    zn = np.float64(z[i, jn])
                    vn = np.float64(var[i, jn]) if with_var else 0.0
                    for j in range(max(jn - r, 0), min(jn + r, w - 1) + 1):
                        dx = np.float64(jn - j)
                        c = s[j]
                        c[0] += 1.0
                        c[1] += dx
                        c[2] += dx * dx
                        c[3] += zn
                        c[4] += zn * dx
                        c[5] += zn * zn
                        c[6] += vn
                        c[7] += vn * dx
                        c[8] += vn * dx * dx
            dy = np.float64(i - ic)
            for n in range(n0, n1):
                c = s[cols[n]]
                o = out[n]
                _six(o, 0, c[0], c[1], c[2], dy)
                o[6] += c[3]
                o[7] += c[4]
                o[8] += c[3] * dy
                o[9] += c[5]
                _six(o, 10, c[6], c[7], c[8], dy)
    return out.T


@numba.njit(**_JIT)
def plane_solve(
    sums: np.ndarray, with_var: bool, resolution: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``terrain.plane_fit``'s least squares from ``plane_sums``, one cell at a time: (slope,
    slope_var, roughness, roughness_mean, roughness_var, valid); the three of the variances
    are 0 without ``with_var``. With A (the mask's sums) in adjugate form ``C / det``:
    ``beta = C b / det``, ``RSS = q0 - (C b)^T b / det``."""
    n = sums.shape[1]
    slope, slope_var, rough = np.zeros(n), np.zeros(n), np.zeros(n)
    rough_mean, rough_var = np.zeros(n), np.zeros(n)
    valid = np.zeros(n, dtype=np.bool_)
    for i in range(n):
        a, b, c, d, e, f = sums[0, i], sums[1, i], sums[2, i], sums[3, i], sums[4, i], sums[5, i]
        s0, s1, s2, q0 = sums[6, i], sums[7, i], sums[8, i], sums[9, i]
        df = d * f
        C00, C01, C02 = df - e * e, c * e - b * f, b * e - d * c
        C11, C12, C22 = a * f - c * c, b * c - a * e, a * d - b * b
        det = a * C00 + b * C01 + c * C02
        ok = a >= 3 and det > 1e-3 * a * max(df, 1e-12)
        valid[i] = ok
        inv_det = 1.0 / det if ok else 0.0
        g0 = C00 * s0 + C01 * s1 + C02 * s2
        g1 = C01 * s0 + C11 * s1 + C12 * s2
        g2 = C02 * s0 + C12 * s1 + C22 * s2
        fit = (g0 * s0 + g1 * s1 + g2 * s2) * inv_det
        rss = max(q0 - fit, 0.0)
        dof = max(a - 3.0, 0.0)
        fitted = ok and dof > 0
        rho2 = rss / max(dof, 1.0) if fitted else 0.0
        slope[i] = math.hypot(g1 * inv_det, g2 * inv_det) / resolution
        rough[i] = math.sqrt(rho2)
        if not with_var:
            continue
        v00, v10, v01 = sums[10, i], sums[11, i], sums[12, i]
        v20, v11, v02 = sums[13, i], sums[14, i], sums[15, i]
        # r^T V r summed over the gradient's two rows r of adj(A): one weight per moment
        c12_2 = C12 * C12
        quad = (C01 * C01 + C02 * C02) * v00
        quad += (C11 * C11 + c12_2) * v20
        quad += (c12_2 + C22 * C22) * v02
        cross = (C01 * C11 + C02 * C12) * v10
        cross += (C01 * C12 + C02 * C22) * v01
        cross += C12 * (C11 + C22) * v11
        quad += 2.0 * cross
        slope_var[i] = quad * (inv_det * inv_det) * (0.5 / resolution**2)
        if fitted:
            mean_var = v00 / max(a, 1.0)
            var_rho2 = (4.0 * mean_var * rss + 2.0 * mean_var**2 * dof) / max(dof, 1.0) ** 2
            rough_mean[i] = math.sqrt(rho2 + mean_var)
            rough_var[i] = var_rho2 / (4.0 * max(rho2 + mean_var, 1e-18))
    return slope, slope_var, rough, rough_mean, rough_var, valid


@numba.njit(**_JIT)
def _stopped(known: np.ndarray, x0: float, res: float, px: float, py: float) -> bool:
    """The point (px, py) lies in a known cell or outside the grid (``GridSpec.cell_of``)."""
    h, w = known.shape
    fx = math.floor((px - x0) / res)
    fy = math.floor((py - x0) / res)
    if fx < 0 or fy < 0 or fx >= w or fy >= h:
        return True
    return known[int(fy), int(fx)]


@numba.njit(**_JIT)
def march(
    known: np.ndarray,
    cells: np.ndarray,
    x: np.ndarray,
    y: np.ndarray,
    res: float,
    x0: float,
    total: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The rays from the centres (x, y) of the known flat ``cells`` straight away from the robot,
    stepped by ``res`` while in unknown cells, up to ``total`` steps: (rays, d, run), the
    indices into ``cells`` of those whose first step lands in an unknown cell, their distance
    from the robot (at least ``res``) and the length of their run of unknown cells (m)."""
    n = len(cells)
    keep = np.empty(n, dtype=np.int64)
    d_out, run_out = np.empty(n), np.empty(n)
    m = 0
    for c in range(n):
        d = max(math.hypot(x[c], y[c]), res)
        ux, uy = x[c] / d, y[c] / d
        if _stopped(known, x0, res, ux * res + x[c], uy * res + y[c]):
            continue
        s = 2
        while s <= total:
            step = s * res
            if _stopped(known, x0, res, ux * step + x[c], uy * step + y[c]):
                break
            s += 1
        keep[m], d_out[m], run_out[m] = c, d, (s - 1) * res
        m += 1
    return keep[:m], d_out[:m], run_out[:m]
