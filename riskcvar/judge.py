"""The judge of a risk map: the joint (VaR, CVaR) score's skill of each method and, for each
model, the difference to the handcrafted map's skill with a paired bootstrap over test samples.

The skill is ``1 - sum S(method) / sum S(constants)`` of the strictly consistent
Fissler-Ziegel score (``riskcvar.metrics.fz_terms``; ``fz_num`` / ``fz_den`` of the metric
rows), pooled over a group's samples. It rewards the risk under what the robot knows, which is
what a planner needs, and stays defined where the paper's CVaR R2 is not. Methods are compared
on the same samples; the bootstrap resamples those samples (with replacement, ``BOOTSTRAP``
times, seed fixed) and recomputes both pooled skills each time, so the interval of their
difference carries the spread between test samples, which dominates here. The oracle errors
stay a diagnostic beside it (``riskcvar.evaluate``).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pandas as pd

#: Bootstrap resamples of the test samples, the seed, and the interval's percentiles.
BOOTSTRAP = 400
SEED = 0
LOW, HIGH = 0.05, 0.95
#: Where the claims are made: alpha 0.1 .. 0.9.
BAR_RANGE = (0.1 - 1e-9, 0.9 + 1e-9)
#: What identifies a test sample within a split (its environment and manifest row).
SAMPLE_KEYS = ["env", "sample"]
#: The split of a holdout run that holds its held-out environment's samples.
OOD_SPLIT = "ood"
#: The method name of a deployed variant's metric rows (the fallback blend, a shrink, ...) and
#: the file ``riskcvar-study fallback`` writes them to, which ``riskcvar-report`` judges.
DEPLOYED, DEPLOYED_ROWS = "deployed", "deployed.parquet"


def bootstrap_difference(
    terms: np.ndarray, n_boot: int = BOOTSTRAP, seed: int = SEED
) -> tuple[float, float, float, float]:
    """``terms`` (N, 4): per sample the model's score sum and reference sum, then the
    baseline's. Returns (model skill, baseline skill, LOW and HIGH percentiles of the
    bootstrapped difference model - baseline)."""
    terms = np.asarray(terms, np.float64)
    skill = 1 - terms[:, 0].sum() / terms[:, 1].sum()
    base = 1 - terms[:, 2].sum() / terms[:, 3].sum()
    if len(terms) < 2:
        return float(skill), float(base), float("nan"), float("nan")
    rng = np.random.default_rng(seed)
    s = terms[rng.integers(0, len(terms), size=(n_boot, len(terms)))].sum(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        diff = (1 - s[:, 0] / s[:, 1]) - (1 - s[:, 2] / s[:, 3])
    lo, hi = np.nanquantile(diff, [LOW, HIGH])
    return float(skill), float(base), float(lo), float(hi)


def skill_differences(
    rows: pd.DataFrame,
    by: Sequence[str] = ("split", "alpha"),
    baseline: str = "handcrafted",
    n_boot: int = BOOTSTRAP,
    seed: int = SEED,
) -> pd.DataFrame:
    """Per group of ``by`` and per method other than ``baseline``: both pooled skills, their
    difference and its bootstrap interval (``lo``, ``hi``), on the samples both methods were
    scored on. ``by`` without ``alpha`` pools the alphas of ``BAR_RANGE``: each sample's score
    sums over them (the difference pooled over alpha)."""
    by = list(by)
    if "alpha" not in by:
        rows = rows[rows["alpha"].between(*BAR_RANGE)]
    keys = [k for k in SAMPLE_KEYS if k in rows]
    summed = rows.groupby([*by, "method", *keys], dropna=False)[["fz_num", "fz_den"]].sum()
    summed = summed.reset_index()
    base = summed[summed["method"] == baseline].drop(columns="method")
    out = []
    for method in sorted(set(summed["method"]) - {baseline}):
        mine = summed[summed["method"] == method].drop(columns="method")
        joined = mine.merge(base, on=[*by, *keys], suffixes=("_m", "_b")).dropna()
        for group, part in joined.groupby(by, dropna=False) if by else [((), joined)]:
            terms = part[["fz_num_m", "fz_den_m", "fz_num_b", "fz_den_b"]].to_numpy()
            skill, base_skill, lo, hi = bootstrap_difference(terms, n_boot, seed)
            group = group if isinstance(group, tuple) else (group,)
            out.append({**dict(zip(by, group, strict=True)), "method": method,
                        "skill": skill, "baseline_skill": base_skill,
                        "difference": skill - base_skill, "lo": lo, "hi": hi,
                        "n_samples": len(part)})  # fmt: skip
    return pd.DataFrame(out)


def _pair(a: float, b: float) -> str:
    return f"{a:.3f} / {b:.3f}"


def judge_table(judge: pd.DataFrame, table: pd.DataFrame, split: str) -> pd.DataFrame:
    """One split's per-alpha table, model against the handcrafted map: the joint skills, their
    difference with its bootstrap interval (``skill_differences``), the randomized implied
    alpha, and the oracle errors beside the oracle's own noise (``table``: the pooled metrics
    of ``riskcvar.evaluate.pooled`` by split, method and alpha)."""
    j = judge[(judge["split"] == split) & (judge["method"] == "model")].set_index("alpha")
    t = table[table["split"] == split]
    model = t[t["method"] == "model"].set_index("alpha")
    hand = t[t["method"] == "handcrafted"].set_index("alpha")
    rows = []
    for a in j.index:
        m, h, r = model.loc[a], hand.loc[a], j.loc[a]
        rows.append({
            "alpha": a,
            "joint skill: model / handcrafted": _pair(r["skill"], r["baseline_skill"]),
            "difference [5 %, 95 %]": f"{r['difference']:+.3f} [{r['lo']:+.3f}, {r['hi']:+.3f}]",
            "implied alpha (random ties)": f"{m['implied_alpha_rand']:.3f}",
            "VaR error: model / handcrafted": _pair(m["var_oracle_mae"], h["var_oracle_mae"]),
            "CVaR error: model / handcrafted": _pair(m["cvar_oracle_mae"], h["cvar_oracle_mae"]),
            "oracle noise VaR / CVaR": _pair(m["var_oracle_noise"], m["cvar_oracle_noise"]),
        })  # fmt: skip
    return pd.DataFrame(rows)
