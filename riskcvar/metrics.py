"""Evaluation metrics of the paper: implied alpha, VaR pseudo-R2, CVaR pseudo-R2.

All take numpy arrays (torch tensors are converted) of labels ``r``, predictions, a known
``mask`` and ``alpha`` (scalar or per pixel), and reduce over ``axis``: ``None`` pools every
pixel of every sample (the paper's sums over D), ``axis=(1, 2)`` on (N, H, W) arrays gives one
value per sample (the paper's box plots). Pooled R2 is a ratio of sums, not a mean of ratios.
A zero denominator (no known pixel, or labels with no spread about the constant) gives NaN.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from riskcvar.risk import fz_score, pinball, ru_cvar_score

Axis = int | tuple[int, ...] | None


def _np(x: Any) -> np.ndarray:
    if hasattr(x, "detach"):
        x = x.detach().cpu().numpy()
    return np.asarray(x, dtype=np.float64)


def _known(mask: Any, shape: tuple[int, ...]) -> np.ndarray:
    m = np.ones(shape, bool) if mask is None else np.asarray(_np(mask) > 0.5)
    return np.broadcast_to(m, shape)


def safe_ratio(num: np.ndarray, den: np.ndarray) -> np.ndarray | float:
    """``num / den``, NaN where ``den`` is 0 (never a warning or an exception)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        out = np.where(den > 0, num / np.where(den > 0, den, 1.0), np.nan)
    return float(out) if np.ndim(out) == 0 else out


def _sum(x: np.ndarray, known: np.ndarray, axis: Axis) -> np.ndarray:
    return np.where(known, x, 0.0).sum(axis=axis)


def implied_alpha_terms(
    r: Any, var: Any, mask: Any = None, axis: Axis = None
) -> tuple[np.ndarray, np.ndarray]:
    """(known pixels with R <= V, known pixels): implied alpha is their ratio."""
    r, var = np.broadcast_arrays(_np(r), _np(var))
    known = _known(mask, r.shape)
    return _sum((r <= var).astype(float), known, axis), known.sum(axis=axis).astype(float)


def randomized_below(r: Any, var: Any, alphas: Any, tol: float, alpha_axis: int) -> np.ndarray:
    """``1[R <= V]`` with ties broken at random: the implied-alpha indicator for costs with atoms.

    Costs pile up at exactly 0 (flat floor) and 1 (walls). Where R has an atom, even the true
    quantile has ``P(R <= VaR_a) > a``, so the paper's implied alpha cannot equal alpha there.
    The randomized PIT (Czado et al. 2009) fixes it: where ``|R - V(a)| <= tol`` over an interval
    ``[a_lo, a_hi]`` of alphas, R is placed uniformly in that interval and counts as below with
    probability ``(a - a_lo) / (a_hi - a_lo)``; elsewhere it is ``1[R < V]``. For continuous
    costs this is the paper's indicator. ``var`` holds V at the sorted ``alphas`` along
    ``alpha_axis``; the interval's ends are where V, linear between grid alphas, leaves
    ``R +- tol`` (0 or 1 where the tie reaches the end of the grid).
    """
    r, var = np.broadcast_arrays(_np(r), _np(var))
    a = np.asarray(alphas, np.float64)
    n = a.size
    shape = [1] * r.ndim
    shape[alpha_axis] = n
    ties = np.abs(r - var) <= tol
    first = np.expand_dims(np.argmax(ties, axis=alpha_axis), alpha_axis)
    last = n - 1 - np.expand_dims(np.argmax(np.flip(ties, axis=alpha_axis), axis=alpha_axis),
                                  alpha_axis)  # fmt: skip
    r1 = np.take(r, [0], axis=alpha_axis)
    lo = _crossing(var, a, first - 1, first, r1 - tol, alpha_axis, outside=0.0)
    hi = _crossing(var, a, last, last + 1, r1 + tol, alpha_axis, outside=1.0)
    frac = np.clip((a.reshape(shape) - lo) / np.maximum(hi - lo, 1e-12), 0.0, 1.0)
    return np.where(ties, frac, (r < var).astype(np.float64))


def _crossing(
    var: np.ndarray,
    a: np.ndarray,
    i0: np.ndarray,
    i1: np.ndarray,
    level: np.ndarray,
    axis: int,
    outside: float,
) -> np.ndarray:
    """The alpha between grid indices i0 and i1 where V, linear in between, crosses ``level``;
    ``outside`` where the pair leaves the grid (the tie reaches alpha = 0 or 1)."""
    n = a.size
    j0, j1 = np.clip(i0, 0, n - 1), np.clip(i1, 0, n - 1)
    v0, v1 = np.take_along_axis(var, j0, axis), np.take_along_axis(var, j1, axis)
    a0, a1 = a[j0], a[j1]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.clip(np.where(v1 != v0, (level - v0) / (v1 - v0), 0.5), 0.0, 1.0)
    inside = (i0 >= 0) & (i1 <= n - 1)
    return np.where(inside, a0 + t * (a1 - a0), outside)


def var_r2_terms(
    r: Any, var: Any, alpha: Any, var_bar: Any, mask: Any = None, axis: Axis = None
) -> tuple[np.ndarray, np.ndarray]:
    """(Koenker-Bassett error of V, the same of the constant var_bar): R2 = 1 - num / den."""
    r, var, a = np.broadcast_arrays(_np(r), _np(var), _np(alpha))
    known = _known(mask, r.shape)
    num = _sum(pinball(r - var, a), known, axis)
    return num, _sum(pinball(r - _np(var_bar), a), known, axis)


def cvar_r2_terms(
    r: Any,
    var: Any,
    cvar: Any,
    alpha: Any,
    var_bar: Any,
    cvar_bar: Any,
    mask: Any = None,
    axis: Axis = None,
) -> tuple[np.ndarray, np.ndarray]:
    """(|C - score(V)| summed, the same of the constants): R2 = 1 - num / den."""

    def error(r: np.ndarray, v: np.ndarray, c: np.ndarray, a: np.ndarray) -> np.ndarray:
        return np.abs(c - ru_cvar_score(r, v, a))

    return _pair_terms(error, r, var, cvar, alpha, var_bar, cvar_bar, mask, axis)


def fz_terms(
    r: Any,
    var: Any,
    cvar: Any,
    alpha: Any,
    var_bar: Any,
    cvar_bar: Any,
    mask: Any = None,
    axis: Axis = None,
) -> tuple[np.ndarray, np.ndarray]:
    """(joint FZ score of (V, C) summed, the same of the constants): skill = 1 - num / den.

    ``riskcvar.risk.fz_score`` is strictly consistent for the pair, so its skill ranks models
    where the paper's CVaR R2 has no reference error (the constant alpha-VaR is 1 at high alpha
    on costs piled at 1) and cannot be won by predicting V = C = 1."""
    return _pair_terms(fz_score, r, var, cvar, alpha, var_bar, cvar_bar, mask, axis)


def _pair_terms(
    score: Any,
    r: Any,
    var: Any,
    cvar: Any,
    alpha: Any,
    var_bar: Any,
    cvar_bar: Any,
    mask: Any,
    axis: Axis,
) -> tuple[np.ndarray, np.ndarray]:
    """``score(R, V, C, a)`` of the (VaR, CVaR) prediction and of the constants, summed over
    the known pixels."""
    r, var, cvar, a = np.broadcast_arrays(_np(r), _np(var), _np(cvar), _np(alpha))
    known = _known(mask, r.shape)
    num = _sum(score(r, var, cvar, a), known, axis)
    den = _sum(score(r, _np(var_bar), _np(cvar_bar), a), known, axis)
    return num, den


def fz_skill(
    r: Any,
    var: Any,
    cvar: Any,
    alpha: Any,
    var_bar: Any,
    cvar_bar: Any,
    mask: Any = None,
    axis: Axis = None,
) -> np.ndarray | float:
    """Skill of the joint (VaR, CVaR) score against the constant training-label pair: 1 is a
    perfect prediction, 0 the constant's, < 0 worse."""
    return r2_from_terms(*fz_terms(r, var, cvar, alpha, var_bar, cvar_bar, mask, axis))


def r2_from_terms(num: Any, den: Any) -> np.ndarray | float:
    """``1 - num / den``, NaN where ``den`` is 0 (pool terms first, then call this)."""
    num, den = np.asarray(num, float), np.asarray(den, float)
    return safe_ratio(den - num, den)


def implied_alpha(r: Any, var: Any, mask: Any = None, axis: Axis = None) -> np.ndarray | float:
    """``I_a = sum 1[R <= V] / sum mask``: the share of known pixels at or below the VaR."""
    return safe_ratio(*implied_alpha_terms(r, var, mask, axis))


def var_r2(
    r: Any, var: Any, alpha: Any, var_bar: Any, mask: Any = None, axis: Axis = None
) -> np.ndarray | float:
    """Koenker-Machado pseudo-R2 of a VaR prediction against the constant ``var_bar``
    (the training labels' alpha-quantile): 1 is perfect, < 0 worse than the constant."""
    return r2_from_terms(*var_r2_terms(r, var, alpha, var_bar, mask, axis))


def cvar_r2(
    r: Any,
    var: Any,
    cvar: Any,
    alpha: Any,
    var_bar: Any,
    cvar_bar: Any,
    mask: Any = None,
    axis: Axis = None,
) -> np.ndarray | float:
    """The paper's CVaR pseudo-R2: absolute error of ``C`` against the score
    ``V + (R - V)_+ / (1 - a)``, relative to the same error of the constants (var_bar, cvar_bar)."""
    return r2_from_terms(*cvar_r2_terms(r, var, cvar, alpha, var_bar, cvar_bar, mask, axis))


def constant_risk(
    labels: Any, alpha: Any, mask: Any = None, max_values: int = 2_000_000, seed: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """The constant alpha-VaR and alpha-CVaR of pooled (training) labels over known pixels:
    the reference model of both pseudo-R2s. Subsamples to ``max_values`` for large sets.

    Same definitions as ``riskcvar.risk.empirical_var``/``empirical_cvar`` (tested against
    them), computed from one sort with prefix sums so many alphas cost one pass.
    """
    values = _np(labels)
    values = values[_known(mask, values.shape)].ravel()
    values = values[~np.isnan(values)]
    if values.size == 0:
        nan = np.full(np.shape(alpha), np.nan)
        return nan, nan
    if values.size > max_values:
        values = np.random.default_rng(seed).choice(values, max_values, replace=False)
    a = _np(alpha)
    ordered = np.sort(values)
    k = ordered.size
    var_bar = ordered[np.clip(np.ceil(a * k).astype(np.int64) - 1, 0, k - 1)]
    # mean((R - v)_+) from prefix sums: (sum of values above v - v * count above v) / k
    above = np.searchsorted(ordered, var_bar, side="right")
    tail_sum = np.concatenate([[0.0], np.cumsum(ordered[::-1])])[k - above]
    excess = (tail_sum - var_bar * (k - above)) / k
    cvar_bar = var_bar + excess / np.maximum(1.0 - a, 1e-12)
    return var_bar, cvar_bar
