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
    fz_terms,
    implied_alpha_terms,
    r2_from_terms,
    randomized_below,
    safe_ratio,
    var_r2_terms,
)
from riskcvar.risk import empirical_var_cvar

#: Columns of every metrics row, after the identifying ones (method, split, env, sample, alpha).
METRIC_COLUMNS: tuple[str, ...] = (
    "n_known", "implied_alpha", "n_below", "implied_alpha_rand", "n_below_rand",
    "var_r2", "var_r2_num", "var_r2_den",
    "cvar_r2", "cvar_r2_num", "cvar_r2_den",
    "fz_skill", "fz_num", "fz_den",
    "n_oracle", "var_oracle_mae", "cvar_oracle_mae", "var_oracle_noise", "cvar_oracle_noise",
    "truth_above_cvar", "cvar_truth_mae",
)  # fmt: skip

#: Bootstrap resamples of the K draws that estimate the oracle's own sampling error.
ORACLE_BOOTSTRAP = 8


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


def _draws(labels: np.ndarray) -> np.ndarray:
    """Label draws as float64 (K, H, W); one map (H, W) is one draw."""
    labels = np.asarray(labels, np.float64)
    return labels[None] if labels.ndim == 2 else labels


def _prepared(
    labels: np.ndarray, mask: np.ndarray, var: np.ndarray, cvar: np.ndarray, alphas: np.ndarray
) -> tuple[np.ndarray, ...]:
    """float64 ``labels`` (K, P), ``alphas``, ``var``, ``cvar`` (A, P) on the P cells of the
    input's known ``mask`` (the metrics never look elsewhere); the per-draw known map (K, P);
    labels with 0 for NaN as (K, 1, P) -- shapes checked."""
    labels = _draws(labels)
    alphas = np.asarray(alphas, np.float64)
    var, cvar = np.asarray(var, np.float64), np.asarray(cvar, np.float64)
    if var.shape != (len(alphas), *labels.shape[1:]) or cvar.shape != var.shape:
        raise ValueError(f"predictions {var.shape}/{cvar.shape} do not match "
                         f"{len(alphas)} alphas x {labels.shape[1:]}")  # fmt: skip
    m = np.asarray(mask) > 0.5
    labels, var, cvar = labels[:, m], var[:, m], cvar[:, m]
    known = np.isfinite(labels)  # (K, P): per draw
    r = np.where(known, labels, 0.0)[:, None]  # (K, 1, P)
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
    a4 = alphas[None, :, None]
    vbar, cbar = ref.at(alphas)
    vbar4, cbar4 = vbar[None, :, None], cbar[None, :, None]
    axes = (0, 2)
    below, n_known = implied_alpha_terms(r, var[None], kmask, axes)
    v_num, v_den = var_r2_terms(r, var[None], a4, vbar4, kmask, axes)
    c_num, c_den = cvar_r2_terms(r, var[None], cvar[None], a4, vbar4, cbar4, kmask, axes)
    f_num, f_den = fz_terms(r, var[None], cvar[None], a4, vbar4, cbar4, kmask, axes)
    return {"n_known": n_known, "n_below": below, "var_r2_num": v_num, "var_r2_den": v_den,
            "cvar_r2_num": c_num, "cvar_r2_den": c_den,
            "fz_num": f_num, "fz_den": f_den}  # fmt: skip


def sample_terms(
    labels: np.ndarray,
    mask: np.ndarray,
    var: np.ndarray,
    cvar: np.ndarray,
    alphas: np.ndarray,
    ref: RiskReference,
) -> dict[str, np.ndarray]:
    """Only the summable terms of ``sample_metrics`` (``n_known``, ``n_below``,
    ``var_r2_num/den``, ``cvar_r2_num/den``, ``fz_num/den``), for validation, which pools
    them over an epoch and needs no oracle errors or randomized ties."""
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
    oracle: OracleRisk | None = None,
) -> dict[str, np.ndarray]:
    """Metrics of one sample, one entry per alpha.

    labels (K, H, W) draws (NaN where a draw saw nothing); mask (H, W) the input's known mask;
    var, cvar (A, H, W) predictions at constant, sorted ``alphas`` (A,); truth (H, W) or None.
    ``implied_alpha_rand`` breaks ties ``|R - V| <= tie_tolerance`` at random
    (``metrics.randomized_below``): costs have atoms at 0 and 1. ``oracle``: the sample's
    ``oracle_risk`` at the same alphas, computed once when several methods score one sample
    (its bootstrap is the costly part); computed here when None.
    """
    if oracle is None:
        oracle = oracle_risk(labels, mask, alphas)
    elif oracle.alphas.shape != np.shape(alphas) or not np.allclose(oracle.alphas, alphas):
        raise ValueError(f"oracle at alphas {oracle.alphas} scores predictions at {alphas}")
    labels, alphas, var, cvar, known, r = _prepared(labels, mask, var, cvar, alphas)
    t = _summed_terms(r, known, var, cvar, alphas, ref)
    rand = randomized_below(r, var[None], alphas, tie_tolerance, alpha_axis=1)
    below_rand = np.where(known[:, None], rand, 0.0).sum(axis=(0, 2))
    out = {
        "n_known": t["n_known"], "implied_alpha": safe_ratio(t["n_below"], t["n_known"]),
        "n_below": t["n_below"], "implied_alpha_rand": safe_ratio(below_rand, t["n_known"]),
        "n_below_rand": below_rand,
        "var_r2": r2_from_terms(t["var_r2_num"], t["var_r2_den"]),
        "var_r2_num": t["var_r2_num"], "var_r2_den": t["var_r2_den"],
        "cvar_r2": r2_from_terms(t["cvar_r2_num"], t["cvar_r2_den"]),
        "cvar_r2_num": t["cvar_r2_num"], "cvar_r2_den": t["cvar_r2_den"],
        "fz_skill": r2_from_terms(t["fz_num"], t["fz_den"]),
        "fz_num": t["fz_num"], "fz_den": t["fz_den"],
    }  # fmt: skip
    if truth is not None:
        truth = np.asarray(truth, np.float64)[np.asarray(mask) > 0.5]
    out.update(_oracle_errors(oracle, var, cvar, alphas, truth))
    return {k: np.broadcast_to(np.asarray(v, np.float64), alphas.shape) for k, v in out.items()}


@dataclass(frozen=True)
class OracleRisk:
    """The per-cell target of one sample: the empirical VaR / CVaR (A, P) of its K draws at
    ``alphas`` on the ``n`` cells every draw knows (``cells``, a mask of the input's known
    cells), and the bootstrap estimate of its own sampling error (A,) per risk."""

    alphas: np.ndarray
    cells: np.ndarray
    var: np.ndarray
    cvar: np.ndarray
    var_noise: np.ndarray
    cvar_noise: np.ndarray

    @property
    def n(self) -> int:
        return int(self.cells.sum())


def oracle_risk(labels: np.ndarray, mask: np.ndarray, alphas: np.ndarray) -> OracleRisk:
    """The K-draw oracle of one sample (labels (K, H, W), the input's known mask (H, W)).

    The noise is the mean |empirical risk of the K draws resampled with replacement - that of
    the K draws| over ``ORACLE_BOOTSTRAP`` resamples (seed 0): how far the K-draw oracle lies
    from the true risk. One draw (K = 1) gives no oracle (n = 0)."""
    labels = _draws(labels)[:, np.asarray(mask) > 0.5]  # (K, P) on the known cells
    alphas = np.asarray(alphas, np.float64)
    cells = np.isfinite(labels).all(axis=0) & (labels.shape[0] > 1)
    nan = np.full(alphas.shape, np.nan)
    empty = np.zeros((len(alphas), 0))
    if not cells.any():
        return OracleRisk(alphas, cells, empty, empty, nan, nan)
    draws = labels[:, cells]  # (K, P)
    emp_var, emp_cvar = empirical_risk(draws, alphas)
    rng = np.random.default_rng(0)
    k = draws.shape[0]
    noise_v, noise_c = np.zeros(alphas.shape), np.zeros(alphas.shape)
    for _ in range(ORACLE_BOOTSTRAP):
        pick = rng.integers(0, k, size=draws.shape)
        bv, bc = empirical_risk(np.take_along_axis(draws, pick, axis=0), alphas)
        noise_v += np.abs(bv - emp_var).mean(axis=1) / ORACLE_BOOTSTRAP
        noise_c += np.abs(bc - emp_cvar).mean(axis=1) / ORACLE_BOOTSTRAP
    return OracleRisk(alphas, cells, emp_var, emp_cvar, noise_v, noise_c)


def _oracle_errors(
    oracle: OracleRisk,
    var: np.ndarray,
    cvar: np.ndarray,
    alphas: np.ndarray,
    truth: np.ndarray | None,
) -> dict[str, np.ndarray]:
    """Errors of predictions (A, P) on the input's known cells against the oracle (on the
    ``n_oracle`` cells every draw knows), its noise, and errors against the truth (P,)."""
    n = oracle.n
    nan = np.full(alphas.shape, np.nan)
    out = {"n_oracle": np.full(alphas.shape, float(n)), "var_oracle_mae": nan,
           "cvar_oracle_mae": nan, "var_oracle_noise": nan, "cvar_oracle_noise": nan,
           "truth_above_cvar": nan, "cvar_truth_mae": nan}  # fmt: skip
    if n:
        cells = oracle.cells
        out["var_oracle_mae"] = np.abs(var[:, cells] - oracle.var).mean(axis=1)
        out["cvar_oracle_mae"] = np.abs(cvar[:, cells] - oracle.cvar).mean(axis=1)
        out["var_oracle_noise"], out["cvar_oracle_noise"] = oracle.var_noise, oracle.cvar_noise
    if truth is not None:
        tk = np.isfinite(truth)
        if tk.any():
            t = truth[tk]
            out["truth_above_cvar"] = (t[None] > cvar[:, tk]).mean(axis=1)
            out["cvar_truth_mae"] = np.abs(cvar[:, tk] - t[None]).mean(axis=1)
    return out


def empirical_risk(draws: np.ndarray, alphas: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-pixel empirical VaR and CVaR (A, P) of draws (K, P) at each alpha."""
    k, p = draws.shape
    a = np.broadcast_to(alphas[:, None], (len(alphas), p))
    stacked = np.broadcast_to(draws[:, None, :], (k, len(alphas), p))
    return empirical_var_cvar(stacked, a, axis=0)


def pooled(rows: pd.DataFrame, by: list[str]) -> pd.DataFrame:
    """Pool per-sample rows into one value per group: implied alpha and both pseudo-R2s as
    ratios of summed terms (the paper's sums over D), oracle errors and their noise as means
    over the cells every draw knows."""
    weighted = ["var_oracle_mae", "cvar_oracle_mae", "var_oracle_noise", "cvar_oracle_noise"]
    g = rows.assign(**{f"_w_{c}": rows[c] * rows["n_oracle"] for c in weighted}).groupby(
        by, sort=True, dropna=False
    )
    summed = [
        "n_known",
        "n_below",
        "n_below_rand",
        "var_r2_num",
        "var_r2_den",
        "cvar_r2_num",
        "cvar_r2_den",
        "fz_num",
        "fz_den",
        "n_oracle",
        *[f"_w_{c}" for c in weighted],
    ]
    s = g[summed].sum(min_count=1)
    out = pd.DataFrame(index=s.index)
    out["n_samples"] = g.size()
    out["implied_alpha"] = safe_ratio(s["n_below"].to_numpy(), s["n_known"].to_numpy())
    out["implied_alpha_rand"] = safe_ratio(s["n_below_rand"].to_numpy(), s["n_known"].to_numpy())
    out["var_r2"] = r2_from_terms(s["var_r2_num"].to_numpy(), s["var_r2_den"].to_numpy())
    out["cvar_r2"] = r2_from_terms(s["cvar_r2_num"].to_numpy(), s["cvar_r2_den"].to_numpy())
    out["fz_skill"] = r2_from_terms(s["fz_num"].to_numpy(), s["fz_den"].to_numpy())
    n_oracle = s["n_oracle"].to_numpy()
    for c in weighted:  # means over the cells every draw knows, pooled over samples
        out[c] = safe_ratio(np.nan_to_num(s[f"_w_{c}"].to_numpy()), n_oracle)
    out["truth_above_cvar"] = g["truth_above_cvar"].mean()
    return out.reset_index()
