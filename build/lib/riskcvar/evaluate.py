"""Per-sample evaluation rows: the paper's metrics, plus oracle errors only a simulator allows.

For one sample and a set of alphas, ``sample_metrics`` scores VaR/CVaR maps against the
sample's K label draws (each draw one sample of R; pooled over draws and known pixels) and
returns one value per alpha for: implied alpha, VaR and CVaR pseudo-R2 (with their numerators
and denominators, so runs can be pooled exactly later: a pooled R2 is a ratio of sums), and
oracle errors -- predicted VaR/CVaR against the empirical per-pixel VaR/CVaR of the K draws,
and against the noise-free truth cost.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from riskcvar.metrics import (
    constant_risk,
    cvar_r2_terms,
    implied_alpha_terms,
    r2_from_terms,
    randomized_below,
    safe_ratio,
    var_r2_terms,
)
from riskcvar.risk import empirical_cvar, empirical_var

#: Columns of every metrics row, after the identifying ones (method, split, env, sample, alpha).
METRIC_COLUMNS: tuple[str, ...] = (
    "n_known", "implied_alpha", "n_below", "implied_alpha_rand", "n_below_rand",
    "var_r2", "var_r2_num", "var_r2_den",
    "cvar_r2", "cvar_r2_num", "cvar_r2_den",
    "var_oracle_mae", "cvar_oracle_mae", "truth_above_cvar", "cvar_truth_mae",
)  # fmt: skip


#: Costs closer than this (in cost units, 0..1) count as tied in ``implied_alpha_rand``.
TIE_TOLERANCE = 0.01


@dataclass(frozen=True)
class RiskReference:
    """The constant training-label alpha-VaR and alpha-CVaR: the pseudo-R2s' reference model."""

    alphas: tuple[float, ...]
    var_bar: tuple[float, ...]
    cvar_bar: tuple[float, ...]

    @classmethod
    def from_labels(
        cls, labels: np.ndarray, mask: np.ndarray | None, alphas: tuple[float, ...]
    ) -> RiskReference:
        """From training label draws (N, K, H, W) or any shape, over known finite values."""
        var_bar, cvar_bar = constant_risk(labels, np.asarray(alphas), mask)
        return cls(tuple(alphas), tuple(map(float, var_bar)), tuple(map(float, cvar_bar)))

    def at(self, alphas: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        idx = [self.alphas.index(float(a)) for a in alphas]
        return np.asarray(self.var_bar)[idx], np.asarray(self.cvar_bar)[idx]


def _prepared(
    labels: np.ndarray, mask: np.ndarray, var: np.ndarray, cvar: np.ndarray, alphas: np.ndarray
) -> tuple[np.ndarray, ...]:
    """float64 ``labels`` (K, H, W), ``alphas``, ``var``, ``cvar``; the per-draw known map
    (K, H, W); labels with 0 for NaN as (K, 1, H, W) -- shapes checked."""
    labels = np.asarray(labels, np.float64)
    if labels.ndim == 2:
        labels = labels[None]
    alphas = np.asarray(alphas, np.float64)
    var, cvar = np.asarray(var, np.float64), np.asarray(cvar, np.float64)
    if var.shape != (len(alphas), *labels.shape[1:]) or cvar.shape != var.shape:
        raise ValueError(f"predictions {var.shape}/{cvar.shape} do not match "
                         f"{len(alphas)} alphas x {labels.shape[1:]}")  # fmt: skip
    finite = np.isfinite(labels)
    known = (np.asarray(mask) > 0.5)[None] & finite  # (K, H, W): per draw
    r = np.where(finite, labels, 0.0)[:, None]  # (K, 1, H, W)
    return labels, alphas, var, cvar, known, r


def _summed_terms(
    r: np.ndarray,
    known: np.ndarray,
    var: np.ndarray,
    cvar: np.ndarray,
    alphas: np.ndarray,
    ref: RiskReference,
) -> dict[str, np.ndarray]:
    """Per alpha: known pixels x draws, those at or below the VaR, and the VaR / CVaR R2
    numerators and denominators -- the terms that pool by summing."""
    kmask = known[:, None]
    a4 = alphas[None, :, None, None]
    vbar, cbar = ref.at(alphas)
    vbar4, cbar4 = vbar[None, :, None, None], cbar[None, :, None, None]
    axes = (0, 2, 3)
    below, n_known = implied_alpha_terms(r, var[None], kmask, axes)
    v_num, v_den = var_r2_terms(r, var[None], a4, vbar4, kmask, axes)
    c_num, c_den = cvar_r2_terms(r, var[None], cvar[None], a4, vbar4, cbar4, kmask, axes)
    return {"n_known": n_known, "n_below": below, "var_r2_num": v_num, "var_r2_den": v_den,
            "cvar_r2_num": c_num, "cvar_r2_den": c_den}  # fmt: skip


def sample_terms(
    labels: np.ndarray,
    mask: np.ndarray,
    var: np.ndarray,
    cvar: np.ndarray,
    alphas: np.ndarray,
    ref: RiskReference,
) -> dict[str, np.ndarray]:
    """Only the summable terms of ``sample_metrics`` (``n_known``, ``n_below``,
    ``var_r2_num/den``, ``cvar_r2_num/den``), for validation, which pools them over an epoch
    and needs no oracle errors or randomized ties."""
    _, alphas, var, cvar, known, r = _prepared(labels, mask, var, cvar, alphas)
    terms = _summed_terms(r, known, var, cvar, alphas, ref)
    return {k: np.broadcast_to(np.asarray(v, np.float64), alphas.shape) for k, v in terms.items()}


def sample_metrics(
    labels: np.ndarray,
    mask: np.ndarray,
    var: np.ndarray,
    cvar: np.ndarray,
    alphas: np.ndarray,
    ref: RiskReference,
    truth: np.ndarray | None = None,
    tie_tolerance: float = TIE_TOLERANCE,
) -> dict[str, np.ndarray]:
    """Metrics of one sample, one entry per alpha.

    labels (K, H, W) draws (NaN where a draw saw nothing); mask (H, W) the input's known mask;
    var, cvar (A, H, W) predictions at constant, sorted ``alphas`` (A,); truth (H, W) or None.
    ``implied_alpha_rand`` breaks ties ``|R - V| <= tie_tolerance`` at random
    (``metrics.randomized_below``): costs have atoms at 0 and 1.
    """
    labels, alphas, var, cvar, known, r = _prepared(labels, mask, var, cvar, alphas)
    t = _summed_terms(r, known, var, cvar, alphas, ref)
    rand = randomized_below(r, var[None], alphas, tie_tolerance, alpha_axis=1)
    below_rand = np.where(known[:, None], rand, 0.0).sum(axis=(0, 2, 3))
    out = {
        "n_known": t["n_known"], "implied_alpha": safe_ratio(t["n_below"], t["n_known"]),
        "n_below": t["n_below"], "implied_alpha_rand": safe_ratio(below_rand, t["n_known"]),
        "n_below_rand": below_rand,
        "var_r2": r2_from_terms(t["var_r2_num"], t["var_r2_den"]),
        "var_r2_num": t["var_r2_num"], "var_r2_den": t["var_r2_den"],
        "cvar_r2": r2_from_terms(t["cvar_r2_num"], t["cvar_r2_den"]),
        "cvar_r2_num": t["cvar_r2_num"], "cvar_r2_den": t["cvar_r2_den"],
    }  # fmt: skip
    out.update(_oracle_errors(labels, known.all(axis=0), var, cvar, alphas, truth, mask))
    return {k: np.broadcast_to(np.asarray(v, np.float64), alphas.shape) for k, v in out.items()}


def _oracle_errors(
    labels: np.ndarray,
    all_known: np.ndarray,
    var: np.ndarray,
    cvar: np.ndarray,
    alphas: np.ndarray,
    truth: np.ndarray | None,
    mask: np.ndarray,
) -> dict[str, np.ndarray]:
    """Errors against the per-pixel empirical VaR/CVaR of the K draws and the truth cost."""
    n = all_known.sum()
    nan = np.full(alphas.shape, np.nan)
    out = {"var_oracle_mae": nan, "cvar_oracle_mae": nan,
           "truth_above_cvar": nan, "cvar_truth_mae": nan}  # fmt: skip
    if n and labels.shape[0] > 1:
        draws = labels[:, all_known]  # (K, P)
        k, p = draws.shape
        a = np.broadcast_to(alphas[:, None], (len(alphas), p))
        stacked = np.broadcast_to(draws[:, None, :], (k, len(alphas), p))
        emp_var = empirical_var(stacked, a, axis=0)  # (A, P)
        emp_cvar = empirical_cvar(stacked, a, axis=0)
        out["var_oracle_mae"] = np.abs(var[:, all_known] - emp_var).mean(axis=1)
        out["cvar_oracle_mae"] = np.abs(cvar[:, all_known] - emp_cvar).mean(axis=1)
    if truth is not None:
        tk = (np.asarray(mask) > 0.5) & np.isfinite(truth)
        if tk.any():
            t = np.asarray(truth, np.float64)[tk]
            out["truth_above_cvar"] = (t[None] > cvar[:, tk]).mean(axis=1)
            out["cvar_truth_mae"] = np.abs(cvar[:, tk] - t[None]).mean(axis=1)
    return out


def pooled(rows: pd.DataFrame, by: list[str]) -> pd.DataFrame:
    """Pool per-sample rows into one value per group: implied alpha and both pseudo-R2s as
    ratios of summed terms (the paper's sums over D), oracle errors as pixel-weighted means."""
    g = rows.assign(
        _w_var=rows["var_oracle_mae"] * rows["n_known"],
        _w_cvar=rows["cvar_oracle_mae"] * rows["n_known"],
    ).groupby(by, sort=True, dropna=False)
    summed = ["n_known", "n_below", "n_below_rand", "var_r2_num", "var_r2_den", "cvar_r2_num",
              "cvar_r2_den", "_w_var", "_w_cvar"]  # fmt: skip
    s = g[summed].sum(min_count=1)
    out = pd.DataFrame(index=s.index)
    out["n_samples"] = g.size()
    out["implied_alpha"] = safe_ratio(s["n_below"].to_numpy(), s["n_known"].to_numpy())
    out["implied_alpha_rand"] = safe_ratio(s["n_below_rand"].to_numpy(), s["n_known"].to_numpy())
    out["var_r2"] = r2_from_terms(s["var_r2_num"].to_numpy(), s["var_r2_den"].to_numpy())
    out["cvar_r2"] = r2_from_terms(s["cvar_r2_num"].to_numpy(), s["cvar_r2_den"].to_numpy())
    out["var_oracle_mae"] = safe_ratio(s["_w_var"].to_numpy(), s["n_known"].to_numpy())
    out["cvar_oracle_mae"] = safe_ratio(s["_w_cvar"].to_numpy(), s["n_known"].to_numpy())
    out["truth_above_cvar"] = g["truth_above_cvar"].mean()
    return out.reset_index()
