"""A fallback when unfamiliar: lean on the handcrafted Gaussian where the model extrapolates.

The handcrafted VaR / CVaR learned nothing and so cannot be surprised (a physics prior, as
PIETRA's for traction); the network can. ``blend`` mixes the two pairs cell by cell,
``(1 - w) * model + w * handcrafted`` for VaR and CVaR alike: a convex combination of two
pairs with CVaR >= VaR keeps CVaR >= VaR and stays inside the costs' [0, 1].

The weight is a monotone function of the unfamiliar-terrain score (``riskcvar.unfamiliar``),
relative to the model's own threshold (``r = score / threshold``: comparable across models),
per alpha: ``w = sigmoid(a(alpha) + b(alpha) log r)`` with ``b >= 0``, so w never falls as the
score rises; a and b are interpolated in alpha, so a spatial alpha image (radial) gets a
weight per cell. ``fit_rule`` chooses (a, b) per alpha by grid search, minimising a loss over
labelled samples from *other* places than those the rule is judged on (``riskcvar-study
fallback``: leave one held-out environment out), each sample's loss measured on
``WEIGHT_GRID`` and interpolated. The default objective (``joint``, ``weight_scores``) is the
judge's own, the joint (VaR, CVaR) score against the label draws: on the six-holdout sweep a
rule fitted on it is never worse than the handcrafted map, where one fitted on the oracle CVaR
error (``cvar``, ``weight_errors``: against the per-cell empirical CVaR of the K draws, convex
in w) gives up skill in LM and SO (docs/held-out.md, levers c1 and c2).

What ``riskcvar-costmap`` and ``riskcvar-stream`` deploy with no labels is this blend with the
shipped rule (``riskcvar.deploy.deployed_rule.default_rule``), fitted on the joint score over ``make
sweep``'s six runs; ``--fallback RULE`` replaces it and ``--no-fallback`` serves the model.

**Online (``hedge``)**: along a traverse, once the robot has driven over a sample its labels
give each map's error there, and the weight can learn what the score cannot tell (a place
where the model loses at every score). Hedge, the exponentially weighted average forecaster
(Cesa-Bianchi and Lugosi 2006, ch. 2), mixes three experts -- the model (w = 0), the
handcrafted map (w = 1) and the rule (its w) -- with probabilities ``p_t ~ prior
exp(-eta_t L_{t-1})``, ``L`` the experts' summed losses so far and ``eta_t = eta / sqrt(t)``;
the sample's weight is ``p_hand + p_rule w_rule`` (``mixture_weight``). The blend's error is
convex in w, so the mixture's loss is at most the p-weighted mean of the experts' losses and
Hedge's bound holds: its summed loss exceeds any expert j's by O(sqrt(T) (ln(1 / prior_j) /
eta + eta)) for losses in [0, 1], a vanishing excess per sample over the better of model and
handcrafted map. The prior trusts the rule until labels say otherwise; eta is fitted like the
rule, on other places (``FallbackRule.hedge_rate``). The loss is the sample's oracle CVaR
error, so it needs labels with several draws per cell.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from riskcvar.io.json_files import read_json, write_json
from riskcvar.risk import fz_score

#: Weights each sample's blend error is measured at (interpolated between).
WEIGHT_GRID: tuple[float, ...] = tuple(round(0.05 * i, 2) for i in range(21))
#: The rule's search grid: intercepts a and slopes b >= 0 of sigmoid(a + b log r).
INTERCEPTS: tuple[float, ...] = tuple(round(-8.0 + 0.25 * i, 2) for i in range(65))
SLOPES: tuple[float, ...] = tuple(round(0.25 * i, 2) for i in range(25))
#: The online fallback's prior over its experts (model, handcrafted map, rule).
HEDGE_PRIOR: tuple[float, float, float] = (0.1, 0.1, 0.8)
#: Learning rates eta of the online fallback (``eta_t = eta / sqrt(t)``) it is fitted from.
HEDGE_RATES: tuple[float, ...] = (2.5, 5.0, 10.0, 20.0, 40.0, 80.0, 160.0, 320.0)
#: The ``format`` field of a rule file, and its version.
FILE_FORMAT, FILE_VERSION = "riskcvar-fallback", 1
#: What a rule can be fitted to minimise: the joint (VaR, CVaR) score against the label draws
#: (``weight_scores``), or the oracle CVaR error (``weight_errors``).
OBJECTIVES: tuple[str, ...] = ("joint", "cvar")


def blend(
    model: tuple[np.ndarray, np.ndarray],
    handcrafted: tuple[np.ndarray, np.ndarray],
    weight: np.ndarray | float,
) -> tuple[np.ndarray, np.ndarray]:
    """(VaR, CVaR) = (1 - w) model + w handcrafted, w in [0, 1] (a number or per cell)."""
    w = np.asarray(weight, np.float64)
    if not (np.isfinite(w).all() and (w >= 0).all() and (w <= 1).all()):
        raise ValueError("fallback weights must be finite and in [0, 1]")
    out = tuple((1.0 - w) * np.asarray(m, np.float64) + w * np.asarray(h, np.float64)
                for m, h in zip(model, handcrafted, strict=True))  # fmt: skip
    dtype = np.result_type(np.asarray(model[0]).dtype, np.float32)
    return out[0].astype(dtype), out[1].astype(dtype)


@dataclass(frozen=True)
class FallbackRule:
    """``w(r, alpha) = sigmoid(a(alpha) + b(alpha) log r)``, a and b piecewise linear through
    the knots at ``alphas`` (constant beyond them); ``r`` the relative unfamiliar score.
    ``hedge_rate``: the online fallback's eta fitted with it (0: none fitted)."""

    alphas: tuple[float, ...]
    intercepts: tuple[float, ...]
    slopes: tuple[float, ...]
    n_samples: int = 0
    source: str = ""
    hedge_rate: float = 0.0

    def __post_init__(self) -> None:
        a, b, s = (np.asarray(v, np.float64) for v in (self.alphas, self.intercepts, self.slopes))
        if a.ndim != 1 or not a.size or b.shape != a.shape or s.shape != a.shape:
            raise ValueError("alphas, intercepts and slopes must be three lists of one length")
        if not (np.isfinite(a).all() and np.isfinite(b).all() and np.isfinite(s).all()):
            raise ValueError("a fallback rule's values must be finite")
        if (np.diff(a) <= 0).any():
            raise ValueError("alphas must be strictly increasing")
        if (s < 0).any():
            raise ValueError("slopes must be >= 0 (the weight never falls as the score rises)")
        if not (math.isfinite(self.hedge_rate) and self.hedge_rate >= 0):
            raise ValueError(f"hedge_rate must be finite and >= 0, got {self.hedge_rate}")

    def weight(self, relative: np.ndarray | float, alpha: np.ndarray | float) -> np.ndarray:
        """The handcrafted weight for relative scores and alphas (broadcast together)."""
        alpha = np.asarray(alpha, np.float64)
        a = np.interp(alpha, self.alphas, self.intercepts)
        b = np.interp(alpha, self.alphas, self.slopes)
        log_r = np.log(np.maximum(np.asarray(relative, np.float64), 1e-12))
        return 1.0 / (1.0 + np.exp(-(a + b * log_r)))

    def to_dict(self) -> dict[str, Any]:
        return {"format": FILE_FORMAT, "version": FILE_VERSION, **asdict(self)}

    def save(self, path: str | Path) -> Path:
        return write_json(path, self.to_dict())

    @classmethod
    def from_dict(cls, d: Any, where: str = "fallback rule") -> FallbackRule:
        if not isinstance(d, dict) or d.get("format") != FILE_FORMAT:
            raise ValueError(f"{where}: not a {FILE_FORMAT} file")
        if d.get("version") != FILE_VERSION:
            raise ValueError(f"{where}: unknown version {d.get('version')!r}")
        try:
            return cls(tuple(map(float, d["alphas"])), tuple(map(float, d["intercepts"])),
                       tuple(map(float, d["slopes"])), int(d.get("n_samples", 0)),
                       str(d.get("source", "")), float(d.get("hedge_rate", 0.0)))  # fmt: skip
        except (KeyError, TypeError, ValueError) as err:
            raise ValueError(f"{where}: {err}") from None


def load_rule(path: str | Path) -> FallbackRule:
    """A rule file (``FallbackRule.save``), checked; ``ValueError`` naming the file (a missing
    one: ``FileNotFoundError``)."""
    return FallbackRule.from_dict(read_json(path, "fallback rule"), str(path))


def weight_errors(
    model: np.ndarray, handcrafted: np.ndarray, oracle: np.ndarray,
    weights: tuple[float, ...] = WEIGHT_GRID,
) -> np.ndarray:  # fmt: skip
    """Mean |blend - oracle| over cells, (W, A), of one sample's maps (A, P) at each weight."""
    m, h, o = (np.asarray(x, np.float64) for x in (model, handcrafted, oracle))
    w = np.asarray(weights, np.float64)[:, None, None]
    return np.abs((1.0 - w) * m[None] + w * h[None] - o[None]).mean(axis=-1)


def weight_scores(
    model: tuple[np.ndarray, np.ndarray],
    handcrafted: tuple[np.ndarray, np.ndarray],
    draws: np.ndarray,
    alphas: np.ndarray,
    weights: tuple[float, ...] = WEIGHT_GRID,
) -> np.ndarray:
    """Mean joint (VaR, CVaR) score (``riskcvar.risk.fz_score``) over label draws and cells,
    (W, A), of one sample's blend at each weight: ``model`` and ``handcrafted`` (VaR, CVaR)
    pairs (A, P), ``draws`` (K, P), NaN where a draw saw nothing (it adds nothing)."""
    r = np.asarray(draws, np.float64)
    known = np.isfinite(r)[:, None]  # (K, 1, P)
    r = np.where(known, r[:, None], 0.0)
    a = np.asarray(alphas, np.float64)[None, :, None]
    n = max(int(known.sum()), 1)
    out = np.empty((len(weights), a.shape[1]))
    for i, w in enumerate(weights):
        var, cvar = (np.asarray(x, np.float64)[None] for x in blend(model, handcrafted, w))
        out[i] = np.where(known, fz_score(r, var, cvar, a), 0.0).sum(axis=(0, 2)) / n
    return out


def blend_error(curves: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Each sample's error (..., N, A) at ``weights`` (..., N, A), interpolated in its
    ``curves`` (N, W, A) measured on ``WEIGHT_GRID``."""
    grid = np.asarray(WEIGHT_GRID)
    pos = np.clip(weights, 0.0, 1.0) * (len(grid) - 1)
    lo = np.minimum(np.floor(pos).astype(int), len(grid) - 2)
    frac = pos - lo
    n, _, a = curves.shape
    rows, cols = np.arange(n)[:, None], np.arange(a)[None]
    return curves[rows, lo, cols] * (1 - frac) + curves[rows, lo + 1, cols] * frac


def rule_error(
    weights: np.ndarray, curves: np.ndarray, n_cells: np.ndarray, groups: np.ndarray
) -> np.ndarray:
    """The objective of ``fit_rule`` per alpha: the mean over groups of each group's pooled
    error (cells weigh alike within a group) at per-sample ``weights`` (..., N, A), from
    ``curves`` (N, W, A) measured on ``WEIGHT_GRID``."""
    err = blend_error(curves, weights)
    n_cells = np.asarray(n_cells, np.float64)
    total = 0.0
    names = np.unique(groups)
    for g in names:
        sel = groups == g
        nw = n_cells[sel][:, None]
        total = total + (err[..., sel, :] * nw).sum(axis=-2) / max(nw.sum(), 1e-12)
    return total / len(names)


def fit_rule(
    alphas: tuple[float, ...],
    relative: np.ndarray,
    curves: np.ndarray,
    n_cells: np.ndarray,
    groups: np.ndarray | None = None,
    source: str = "",
) -> FallbackRule:
    """(a, b) per alpha minimising ``rule_error`` over the grid ``INTERCEPTS`` x ``SLOPES``:
    ``relative`` (N,) scores, ``curves`` (N, W, A) blend losses on ``WEIGHT_GRID`` (oracle
    errors, ``weight_errors``, or joint scores, ``weight_scores``),
    ``n_cells`` (N,) the cells each error is a mean over, ``groups`` (N,) e.g. the environment
    (each weighs alike; default one group)."""
    relative, curves = np.asarray(relative, np.float64), np.asarray(curves, np.float64)
    n_cells = np.asarray(n_cells, np.float64)
    if curves.shape != (relative.size, len(WEIGHT_GRID), len(alphas)):
        raise ValueError(f"curves {curves.shape} do not match {relative.size} samples x "
                         f"{len(WEIGHT_GRID)} weights x {len(alphas)} alphas")  # fmt: skip
    if not relative.size or n_cells.sum() <= 0:
        raise ValueError("no labelled samples to fit a fallback rule on")
    groups = np.zeros(relative.size, int) if groups is None else np.asarray(groups)
    a = np.asarray(INTERCEPTS)[:, None, None]
    b = np.asarray(SLOPES)[None, :, None]
    log_r = np.log(np.maximum(relative, 1e-12))[None, None, :]
    w = 1.0 / (1.0 + np.exp(-(a + b * log_r)))  # (I, S, N)
    err = rule_error(np.repeat(w[..., None], len(alphas), axis=-1), curves, n_cells, groups)
    flat = err.reshape(-1, len(alphas))  # (I * S, A); ties: the first, the smallest slope
    best = flat.argmin(axis=0)
    i, s = np.unravel_index(best, err.shape[:2])
    return FallbackRule(tuple(map(float, alphas)), tuple(float(INTERCEPTS[k]) for k in i),
                        tuple(float(SLOPES[k]) for k in s), int(relative.size), source)  # fmt: skip


def hedge(losses: np.ndarray, rate: float, prior: tuple[float, ...] = HEDGE_PRIOR) -> np.ndarray:
    """Hedge along samples in time order (module docstring): from each expert's loss on each
    sample (N, E, ...), known once the sample is passed, the probabilities (N, E, ...) each
    sample was given *before* its losses arrived. A sample whose losses are NaN (no labels)
    changes nothing."""
    losses = np.asarray(losses, np.float64)
    prior = np.asarray(prior, np.float64)
    if not (math.isfinite(rate) and rate > 0):
        raise ValueError(f"the learning rate must be finite and > 0, got {rate}")
    if losses.ndim < 2 or prior.shape != losses.shape[1:2]:
        raise ValueError(f"losses {losses.shape} are not (samples, {prior.size} experts, ...)")
    if not (np.isfinite(prior).all() and (prior > 0).all()):
        raise ValueError("the prior's probabilities must be finite and > 0")
    log_prior = np.log(prior / prior.sum()).reshape(-1, *[1] * (losses.ndim - 2))
    total, seen = np.zeros(losses.shape[1:]), 0
    out = np.empty_like(losses)
    for t, loss in enumerate(losses):
        z = log_prior - rate / math.sqrt(seen + 1) * (total - total.min(axis=0))
        p = np.exp(z - z.max(axis=0))
        out[t] = p / p.sum(axis=0)
        if np.isfinite(loss).all():
            total, seen = total + loss, seen + 1
    return out


def mixture_weight(probabilities: np.ndarray, rule_weight: np.ndarray | float) -> np.ndarray:
    """The handcrafted weight of Hedge's mixture of (model, handcrafted map, rule): its
    probabilities (3, ...) and the rule's weight (broadcast against them)."""
    p = np.asarray(probabilities, np.float64)
    return np.clip(p[1] + p[2] * np.asarray(rule_weight, np.float64), 0.0, 1.0)
