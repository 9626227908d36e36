"""``riskcvar.cost.kernels`` against brute force on small random grids (hypothesis): windows
that leave the grid, grids narrower than the window, empty rows, a single known cell."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

import riskcvar.cost.kernels as kernels


def brute_plane_sums(z, known, var, r):
    """The 16 sums of ``kernels.plane_sums``, one window at a time."""
    h, w = known.shape
    at = np.flatnonzero(known)
    out = np.zeros((16, len(at)))
    for n, c in enumerate(at):
        ic, jc = divmod(int(c), w)
        for i in range(max(ic - r, 0), min(ic + r, h - 1) + 1):
            for j in range(max(jc - r, 0), min(jc + r, w - 1) + 1):
                if not known[i, j]:
                    continue
                dx, dy = j - jc, i - ic
                moments = [1, dx, dy, dx * dx, dx * dy, dy * dy]
                zn, vn = float(z[i, j]), float(var[i, j])
                out[0:6, n] += moments
                out[6:9, n] += [zn, zn * dx, zn * dy]
                out[9, n] += zn * zn
                out[10:16, n] += [vn * m for m in moments]
    return out


@st.composite
def maps(draw):
    h, w = draw(st.integers(1, 12)), draw(st.integers(1, 12))
    seed = draw(st.integers(0, 2**31 - 1))
    rng = np.random.default_rng(seed)
    known = rng.random((h, w)) < draw(st.sampled_from([0.05, 0.5, 1.0]))
    z = rng.normal(0.0, 2.0, (h, w)).astype(np.float32)
    z[~known] = np.nan  # never read
    var = rng.uniform(0.0, 0.01, (h, w)).astype(np.float32)
    return z, known, var, draw(st.integers(1, 6))


@settings(max_examples=60, deadline=None)
@given(maps())
def test_plane_sums_equal_brute_force(case):
    z, known, var, r = case
    at = np.flatnonzero(known)
    got = kernels.plane_sums(z, known, var, True, r, at)
    want = brute_plane_sums(z, known, var, r)
    np.testing.assert_array_equal(got[:6], want[:6])  # integer sums: exact
    np.testing.assert_allclose(got[6:], want[6:], rtol=1e-12, atol=1e-12)
    no_var = kernels.plane_sums(z, known, var, False, r, at)
    np.testing.assert_array_equal(no_var[:10], got[:10])
    assert not no_var[10:].any()


@settings(max_examples=60, deadline=None)
@given(st.integers(1, 50), st.integers(0, 2**31 - 1), st.floats(0.0, 1.0))
def test_split_gives_rows_columns_and_row_runs(w, seed, share):
    rng = np.random.default_rng(seed)
    at = np.flatnonzero(rng.random(w * rng.integers(1, 20)) < share)
    rows, cols, starts = kernels._split(at, w)
    np.testing.assert_array_equal(rows, at // w)
    np.testing.assert_array_equal(cols, at % w)
    runs = np.flatnonzero(np.r_[True, rows[1:] != rows[:-1]]) if len(at) else np.zeros(0, int)
    np.testing.assert_array_equal(starts, np.r_[runs, len(at)])
