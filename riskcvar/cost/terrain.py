"""Geometry kernels of the handcrafted cost: what the terrain looks like around each cell.

Windows are squares of ``k`` cells (``k`` odd, ``window_cells``); unknown cells take no part
(their weight is 0, or they are NaN / 0 for extremes) and the grid's outside counts as
unknown. The plane fit's window sums and least squares, and the shadow depth's ray march, run
in compiled loops (``riskcvar.cost.kernels``). The window extremes and counts are separable
(along x, then along y) and run strip by strip of rows, so that a strip's temporaries stay in
the core's cache, as vectorised numpy operations on shifted views (small integer types for the
known mask). All results, and everything after them, are taken at the known cells only
(``at = np.flatnonzero(known)``), which are few on a LiDAR map.

Precision: window sums of the known mask are integers, exact; the sums of z, z^2 and of the
variances stay float64, since the plane's residual ``z^T W z - beta^T b`` and the quadratic
form of the slope's variance cancel most of them. Window extremes only select, so they are
exact in the input's dtype (float32 from ``build_map``).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np
from scipy import ndimage
from scipy.special import log_ndtr
from scipy.stats import norm

from riskcvar.grid import GridSpec
from riskcvar.lidar import Beams, spacing_above


def window_cells(radius: float, resolution: float) -> int:
    """Odd window size covering ``radius`` metres on each side of a cell (at least 3)."""
    return 2 * max(1, round(radius / resolution)) + 1


@dataclass
class PlaneFit:
    """Least-squares plane ``z = b0 + b1 dx + b2 dy`` over each known cell's window, as flat
    arrays over the known cells (``np.flatnonzero(known)`` order).

    ``slope``: ``|(b1, b2)|`` (m/m); ``roughness``: the residual standard deviation
    ``sqrt(RSS / (n - 3))`` (m), both of the mean map. Under the elevation uncertainty:
    ``slope_var``; ``roughness_mean``, ``roughness_var`` the true map's expected roughness
    (noise adds to it) and its variance (all three None without the variances). ``valid``: at
    least 3 known, not collinear cells (elsewhere all are 0); ``count``: the known cells in
    the window.
    """

    slope: np.ndarray
    slope_var: np.ndarray | None
    roughness: np.ndarray
    roughness_mean: np.ndarray | None
    roughness_var: np.ndarray | None
    valid: np.ndarray
    count: np.ndarray


class _Padded:
    """An (H, W) grid padded by ``r`` cells on every side, stored flat with ``r`` more
    elements before and after, so that every shift of up to ``r`` cells along x (a flat shift
    of 1 per cell) or along y (``r`` rows, a flat shift of the padded width per row) of any
    padded row stays inside the buffer. Shifted views of a flat buffer are contiguous, which
    keeps numpy in its fast 1-D loops: 2-D views shifted along x are not contiguous and run
    row by row, at about half the speed."""

    def __init__(
        self, shape: tuple[int, int], r: int, fill: float, dtype: type, at: np.ndarray
    ) -> None:
        self.h, self.w = shape
        self.r, self.width = r, shape[1] + 2 * r
        self.flat = np.full((self.h + 2 * r) * self.width + 2 * r, fill, dtype=dtype)
        self.at = at  # the cells whose windows are asked (sorted flat grid indices)
        self.index = self.place(at)  # where they are in ``flat``

    def place(self, cells: np.ndarray) -> np.ndarray:
        """The flat indices in ``flat`` of the grid's flat ``cells``."""
        r = self.r
        return cells + (cells // self.w) * (2 * r) + (r * self.width + 2 * r)

    def set_grid(self, a: np.ndarray) -> None:
        """The whole grid ``a`` into the padding's inside."""
        r, rows = self.r, self.h + 2 * self.r
        self.flat[r : r + rows * self.width].reshape(rows, self.width)[r:-r, r:-r] = a

    def strips(self, itemsize: int) -> Iterator[tuple[int, np.ndarray, int, slice, np.ndarray]]:
        """``(i0, segment, rows, span, cells)`` for each strip of grid rows holding cells of
        ``at``: its first grid row, the buffer from ``r`` elements before the strip's first
        padded row (``r`` rows above its first grid row) to ``r`` after its last one (``r``
        below its last grid row), its height in grid rows, the slice of ``at`` in it, and
        those cells' indices in a strip's window results (``rows`` padded rows, from the
        strip's first grid row on, flat). A strip's rows of ``itemsize`` bytes fill about
        ``_STRIP_BYTES``: smaller strips leave more to numpy's per-call overhead."""
        h, w, r, width, at = self.h, self.w, self.r, self.width, self.at
        size = max(8, _STRIP_BYTES // (w * itemsize))
        bounds = np.searchsorted(at, np.arange(0, h + size, size) * w)
        for strip, i0 in enumerate(range(0, h, size)):
            span = slice(bounds[strip], bounds[strip + 1])
            if span.start < span.stop:
                rows = min(i0 + size, h) - i0
                start = i0 * width  # the segment's first element: r before padded row i0
                segment = self.flat[start : start + (rows + 2 * r) * width + 2 * r]
                cells = self.index[span] - (r + (i0 + r) * width)
                yield i0, segment, rows, span, cells


_STRIP_BYTES = 1 << 17  # per array of a strip: its temporaries stay in the core's cache


def plane_fit(
    z: np.ndarray, known: np.ndarray, var: np.ndarray | None, resolution: float, k: int
) -> PlaneFit:
    """Fit a plane in each ``k`` x ``k`` window of known cells by weighted least squares.

    ``z`` and ``var`` (H, W) are read at the known cells only. With ``A = X^T W X`` (from the
    window moments of the known mask), ``b = X^T W z`` and ``beta = A^-1 b``:
    ``RSS = z^T W z - beta^T b``.
    The gradient's variance is ``r^T V r`` with ``r`` the gradient's row of ``A^-1`` and
    ``V = sum var_n phi_n phi_n^T`` (independent cells); the slope magnitude takes the mean of
    the two gradient variances. For the roughness of the true map ``z + e`` (``e``
    independent, variance ``v``: the window's mean cell variance), ``E[RSS] = RSS + v (n - 3)``
    and ``Var(RSS) = 4 v RSS + 2 v^2 (n - 3)`` (a Gaussian quadratic form), so
    ``E[rho^2] = rho^2 + v`` and, by the delta method, ``Var(rho) = Var(rho^2) / (4 E[rho^2])``.
    """
    import riskcvar.cost.kernels as kernels  # here: numba's import (0.5 s) waits for the first map

    at = np.flatnonzero(known)
    with_var = var is not None
    sums = kernels.plane_sums(z, known, var if with_var else z, with_var, k // 2, at)
    slope, slope_var, rough, rough_mean, rough_var, valid = kernels.plane_solve(
        sums, with_var, resolution
    )
    if not with_var:
        slope_var = rough_mean = rough_var = None
    return PlaneFit(slope, slope_var, rough, rough_mean, rough_var, valid, sums[0].astype(np.int64))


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


def window_counts(known: np.ndarray, ks: tuple[int, ...], at: np.ndarray) -> list[np.ndarray]:
    """Number of known cells in the ``k`` x ``k`` window of each flat cell of ``at`` (sorted),
    for each k of ``ks``: box sums of the mask in small integers, separable, from runs of 1,
    2, 4, ... cells (doubling) that the windows share, strip by strip."""
    big = max(ks) // 2
    padded = _Padded(known.shape, big, 0, _int_type(max(ks)), at)
    padded.set_grid(known)
    inner = _int_type(max(ks) ** 2)
    width = padded.width
    out = [np.empty(len(at), dtype=np.int64) for _ in ks]
    for _, segment, rows, span, cells in padded.strips(np.dtype(inner).itemsize):
        runs = _runs(segment, max(ks), 1, np.add)
        for k, values in zip(ks, out, strict=True):
            lead = big - k // 2  # the first padded column (and row) of the window of cell 0
            along_x = _binary_sum(runs, k, lead * (width + 1), (rows + k - 1) * width, 1)
            runs_y = _runs(along_x.astype(inner), k, width, np.add)
            values[span] = _binary_sum(runs_y, k, 0, rows * width, width)[cells]
    return out


def _runs(m: np.ndarray, k: int, step: int, op: Callable) -> dict[int, np.ndarray]:
    """``{n: op over each run of n cells step apart in the flat m}`` for n = 1, 2, 4, ... up to
    k, each from two runs of half the length (``runs[n][c]`` covers m[c], m[c + step], ...,
    m[c + (n - 1) step])."""
    runs, n = {1: m}, 1
    while 2 * n <= k:
        runs[2 * n] = op(runs[n][: -n * step], runs[n][n * step :])
        n *= 2
    return runs


def _binary_sum(runs: dict[int, np.ndarray], k: int, lead: int, n: int, step: int) -> np.ndarray:
    """Sums of ``k`` cells ``step`` apart from flat position ``lead`` on, ``n`` of them, from
    the runs of the binary digits of k."""
    parts, start = [], lead
    for size in sorted(runs, reverse=True):
        if size <= k - (start - lead) // step:
            parts.append(runs[size][start : start + n])
            start += size * step
    if len(parts) == 1:
        return parts[0]
    out = parts[0] + parts[1]
    for part in parts[2:]:
        out += part
    return out


def _overlapping(
    runs: dict[int, np.ndarray], k: int, lead: int, n: int, step: int, op: Callable
) -> np.ndarray:
    """``op`` over ``k`` cells ``step`` apart from flat position ``lead`` on, ``n`` of them,
    from two overlapping runs of the largest power of 2 <= k (``op`` idempotent: max, min)."""
    size = 1 << (k.bit_length() - 1)
    m = runs[size]
    if size == k:
        return m[lead : lead + n]
    far = lead + (k - size) * step
    return op(m[lead : lead + n], m[far : far + n])


def window_extremes(
    values: np.ndarray,
    cells: np.ndarray,
    shape: tuple[int, int],
    windows: list[tuple[int, Callable]],
    at: np.ndarray,
    outside: float,
) -> list[np.ndarray]:
    """``op`` (``np.maximum`` / ``np.minimum``, or ``np.fmax`` / ``np.fmin`` to pass over NaN)
    over the ``k`` x ``k`` window of each flat cell of ``at`` (sorted) of an (H, W) grid that
    holds ``values`` at the flat ``cells`` (sorted) and ``outside`` at every other cell and
    beyond its edge, in ``values``' dtype then float64, for each (k, op) of ``windows``. By
    doubling, about log2(k) vectorised ``op``s per axis instead of a filter's per-cell
    bookkeeping; the windows of one ``op`` share the runs along x; a strip with no cell of
    ``cells`` within reach is ``outside`` throughout (a sparse grid costs little)."""
    big = max(k for k, _ in windows) // 2
    padded = _Padded(shape, big, outside, values.dtype, at)
    padded.flat[padded.index if cells is at else padded.place(cells)] = values
    width, w = padded.width, shape[1]
    out = [np.empty(len(at), dtype=values.dtype) for _ in windows]
    ops = {op: max(k for k, o in windows if o is op) for _, op in windows}
    for i0, segment, rows, span, where in padded.strips(values.dtype.itemsize):
        reach = np.searchsorted(cells, [(i0 - big) * w, (i0 + rows + big) * w])
        if reach[0] == reach[1]:
            for v in out:
                v[span] = outside
            continue
        runs = {op: _runs(segment, k, 1, op) for op, k in ops.items()}
        for (k, op), v in zip(windows, out, strict=True):
            lead = big - k // 2  # the first padded column (and row) of the window of cell 0
            along_x = _overlapping(runs[op], k, lead * (width + 1), (rows + k - 1) * width, 1, op)
            along_y = _overlapping(_runs(along_x, k, width, op), k, 0, rows * width, width, op)
            v[span] = along_y[where]
    return [v.astype(np.float64) for v in out]


def _centres(grid: GridSpec, cells: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(x, y) of the centres of the flat ``cells``, as ``GridSpec.centres`` computes them."""
    c = grid.origin[0] + (np.arange(grid.size) + 0.5) * grid.resolution
    row = cells // grid.size
    return c[cells - row * grid.size], c[row]


def gap_beyond(
    known: np.ndarray, grid: GridSpec, lookahead: float
) -> tuple[np.ndarray, np.ndarray]:
    """The known cells (flat indices) with unknown cells straight beyond them, seen from the
    robot, and the length (m) of that run of unknown cells, up to ``lookahead``.

    Rays are marched in steps of one resolution from each cell centre outward (from the centre
    a step always leaves the cell) while they are in unknown cells; the grid's outside ends a
    run. The points and cells are those of ``GridSpec.cell_of``, the same float64 operations in
    the same order (``kernels.march``).
    """
    cells, _, run = _march(known, grid, lookahead)
    return cells, run


def _march(
    known: np.ndarray, grid: GridSpec, lookahead: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``gap_beyond``'s march: (cells, d, run), with the cells' distance from the robot (at
    least one resolution), which ``shadow_depth`` reads too."""
    import riskcvar.cost.kernels as kernels  # numba's import waits for the first map

    res = grid.resolution
    total = max(1, math.ceil(lookahead / res))
    cells = np.flatnonzero(known)
    x, y = _centres(grid, cells)
    rays, d, run = kernels.march(known, cells, x, y, res, float(grid.origin[0]), total)
    return cells[rays], d, run


def shadow_depth(
    z: np.ndarray,
    known: np.ndarray,
    grid: GridSpec,
    sensor_height: float,
    beams: Beams,
    lookahead: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Lower bound of the depth of the unseen ground beyond known cells, and its derivative
    with respect to the cell's height (for the variance): ``(cells, depth, slope)``, the flat
    indices of the cells that have a bound (> 0) and the two values there.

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
    cells, d, gap = _march(known, grid, lookahead)
    far = d + gap
    above = np.maximum(sensor_height - z.reshape(-1)[cells].astype(np.float64), 0.0)
    depression = np.arctan2(above, d)
    theta = depression - np.radians(spacing_above(beams, -np.degrees(depression)))
    t = np.tan(np.maximum(theta, 0.0))
    depth = far * t - above
    hit = np.flatnonzero((theta > 0) & (depth > 0))
    far, t, d, above = far[hit], t[hit], d[hit], above[hit]
    slope = far * (1.0 + t * t) * (-d / (d * d + above * above)) + 1.0
    return cells[hit], depth[hit], slope


def _int_type(bound: int) -> type:
    """The smallest signed integer type holding +-``bound``."""
    for t in (np.int8, np.int16, np.int32):
        if bound <= np.iinfo(t).max:
            return t
    return np.int64


def obstacle_distance(blocked: np.ndarray, resolution: float) -> np.ndarray:
    """Distance (m) from each cell centre to the nearest blocked cell's centre (inf if none)."""
    if not blocked.any():
        return np.full(blocked.shape, np.inf)
    return ndimage.distance_transform_edt(~blocked) * resolution


def near_obstacle_distance(
    blocked: np.ndarray, resolution: float, reach: float, at: np.ndarray
) -> np.ndarray:
    """``obstacle_distance`` at the flat cells ``at`` where it is at most ``reach`` (m), inf
    elsewhere, without a full distance transform: the nearest blocked cell within R cells
    (``R = ceil(reach / resolution)``) lies within R columns, so ``min over |dj| <= R`` of
    ``dj^2 + g^2`` (g the distance along the column to the nearest blocked cell, capped at
    R + 1) is the exact squared distance wherever it is <= R^2, and above R^2 elsewhere."""
    if not blocked.any():
        return np.full(len(at), np.inf)
    big = math.ceil(reach / resolution)
    cap = big + 1
    h, w = blocked.shape
    near = np.zeros((h + 2 * big, w), dtype=bool)  # near[i + big]: blocked within g of row i
    near[big : big + h] = blocked
    small = _int_type(cap * cap + big * big)
    hits = near[big : big + h].copy()
    within = hits.astype(small)  # how many of the distances 0 .. R reach a blocked cell
    for di in range(1, big + 1):
        hits |= near[big - di : big - di + h]
        hits |= near[big + di : big + di + h]
        within += hits
    g = cap - within
    g2 = np.full((h, w + 2 * big), cap * cap, dtype=small)
    g2[:, big : big + w] = g * g
    d2 = g2[:, big : big + w].copy()
    for dj in range(1, big + 1):
        np.minimum(d2, g2[:, big - dj : big - dj + w] + dj * dj, out=d2)
        np.minimum(d2, g2[:, big + dj : big + dj + w] + dj * dj, out=d2)
    d2 = d2.reshape(-1)[at]
    return np.where(d2 <= big * big, np.sqrt(d2.astype(np.float64)) * resolution, np.inf)
