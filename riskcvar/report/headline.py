"""The headline tables of ``make results``: per recipe, the mean and spread over its seeds of
the judge's figures, beside the handcrafted costmap on the same samples.

A recipe is a run's data and loss (``RECIPES`` names the ones ``make results`` trains); each
run gives, on one split: the joint-score skill at alpha 0.1, 0.5 and 0.9 (``riskcvar.judge``),
the mean oracle VaR and CVaR errors over alpha 0.1..0.9 (a diagnostic), the calibration error
(the largest |randomized implied alpha - alpha| over 0.1..0.9), the share of alphas whose
paired-bootstrap 5th percentile of the skill difference to the handcrafted map is above 0, and
its fitting time. A cell reads ``mean ± half the range`` over the seeds.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from riskcvar.evaluate import pooled
from riskcvar.judge import BAR_RANGE, judge_table, skill_differences

#: (data, loss) of a run -> its row's name and the command that trains it
RECIPES = {
    ("small", "cvar_mean"): ("make train's model", "make train"),
    ("small", "l1"): ("L1 loss, same network", "riskcvar-train loss=l1"),
    ("small", "gaussian_nll"): ("Gaussian NLL, same network", "riskcvar-train loss=gaussian_nll"),
    ("medium", "cvar_mean"): ("make train-full's model", "make train-full"),
}
#: the handcrafted row's name
HANDCRAFTED = "handcrafted costmap (Gaussian of mu, sigma)"
SKILL_ALPHAS = (0.1, 0.5, 0.9)


def run_figures(rows: pd.DataFrame, split: str) -> dict[str, dict[str, float]]:
    """One run's figures on ``split``, for its model and its handcrafted baseline."""
    rows = rows[rows["split"] == split]
    table = pooled(rows, ["method", "alpha"])
    table = table[table["alpha"].between(*BAR_RANGE)].set_index("alpha")
    judge = skill_differences(rows.assign(split=split))
    judge = judge[judge["alpha"].between(*BAR_RANGE)]
    out = {}
    for method, part in table.groupby("method"):
        fig = {f"skill@{a:g}": float(part.loc[np.isclose(part.index, a), "fz_skill"].iloc[0])
               for a in SKILL_ALPHAS}  # fmt: skip
        fig["var_error"] = float(part["var_oracle_mae"].mean())
        fig["cvar_error"] = float(part["cvar_oracle_mae"].mean())
        fig["calibration"] = float((part["implied_alpha_rand"] - part.index).abs().max())
        if method != "handcrafted":
            fig["beats"] = float((judge["lo"] > 0).mean())
        out[method] = fig
    return out


def recipe_of(run: pd.DataFrame) -> tuple[str, str]:
    data = str(run["data_name"].iloc[0]) if "data_name" in run else ""
    loss = str(run["loss_name"].iloc[0])
    return RECIPES.get((data, loss), (f"{loss}, data={data}", "riskcvar-train"))


def _cell(values: list[float]) -> str:
    v = np.asarray(values, np.float64)
    if len(v) == 1:
        return f"{v[0]:.3f}"
    return f"{v.mean():.3f} ± {(v.max() - v.min()) / 2:.3f}"


def headline(rows: pd.DataFrame, split: str = "worlds") -> pd.DataFrame:
    """The table: the handcrafted costmap (on the samples of make train's runs, one per seed)
    and one row per recipe, each over its seeds."""
    per: dict[tuple[str, str], list] = {}
    hand: dict[tuple[str, int], dict[str, float]] = {}  # (data, seed): one split each
    for _, run in rows.groupby("run_dir", sort=True):
        if split not in set(run["split"]):
            continue
        figs = run_figures(run, split)
        name, command = recipe_of(run)
        fit = run["fit_seconds"].iloc[0] if "fit_seconds" in run else np.nan
        per.setdefault((name, command), []).append({**figs["model"], "fit_min": fit / 60})
        data = str(run["data_name"].iloc[0]) if "data_name" in run else ""
        hand.setdefault((data, int(run["seed"].iloc[0])), figs["handcrafted"])
    first = min({d for d, _ in hand}, key=lambda d: d != "small", default="")  # make train's
    order = [v for v in RECIPES.values() if v in per]
    order += [k for k in per if k not in RECIPES.values()]
    base = [f for (d, _), f in sorted(hand.items()) if d == first]
    lines = [(HANDCRAFTED, "", base), *((n, c, per[(n, c)]) for n, c in order)]
    out = []
    for name, command, figs in lines:
        row = {"method": name, "command": f"`{command}`" if command else "", "seeds": len(figs)}
        for a in SKILL_ALPHAS:
            row[f"joint skill @{a:g}"] = _cell([f[f"skill@{a:g}"] for f in figs])
        row["VaR error"] = _cell([f["var_error"] for f in figs])
        row["CVaR error"] = _cell([f["cvar_error"] for f in figs])
        row["calibration error"] = _cell([f["calibration"] for f in figs])
        beats = [f["beats"] for f in figs if "beats" in f]
        row["alphas above handcrafted"] = f"{np.mean(beats):.0%}" if beats else ""
        fits = [f["fit_min"] for f in figs if np.isfinite(f.get("fit_min", np.nan))]
        row["fit (min)"] = f"{np.mean(fits):.0f}" if fits else ""
        out.append(row)
    return pd.DataFrame(out)


def per_alpha(rows: pd.DataFrame, split: str) -> pd.DataFrame:
    """One run's per-alpha judge table on ``split`` (``riskcvar.judge.judge_table``)."""
    rows = rows[rows["split"] == split]
    return judge_table(skill_differences(rows), pooled(rows, ["split", "method", "alpha"]), split)


#: the splits the tables are written for, and how the docs name them
SPLITS = {"worlds": "held-out worlds", "id": "random split's test"}


def tables(rows: pd.DataFrame) -> dict[str, str]:
    """The docs' tables these runs give (``riskcvar.report.docs`` renders them into the pages):
    ``headline`` / ``headline-id`` over every recipe's seeds, and the per-alpha judge tables of
    the seed-0 (lowest seed) run of make train (``train-worlds``, ``train-id``) and of make
    train-full (``train-full-worlds``)."""
    out = {}
    n_runs = rows["run_dir"].nunique()
    for split, suffix in (("worlds", ""), ("id", "-id")):
        if split not in set(rows["split"]):
            continue
        table = headline(rows, split)
        out[f"headline{suffix}"] = (
            f"{SPLITS[split]}; {n_runs} runs, `riskcvar-report` over `make results`'s runs; a cell "
            "is the mean ± half the range over the seeds:\n\n" + table.to_markdown(index=False)
        )
    for key, name in ((("small", "cvar_mean"), "train"), (("medium", "cvar_mean"), "train-full")):
        runs = [r for _, r in rows.groupby("run_dir") if recipe_of(r) == RECIPES[key]]
        if not runs:
            continue
        run = min(runs, key=lambda r: int(r["seed"].iloc[0]))
        seed = int(run["seed"].iloc[0])
        for split in SPLITS:
            if split in set(run["split"]) and (name != "train-full" or split == "worlds"):
                n = run[run["split"] == split]["sample"].nunique()
                caption = f"`{RECIPES[key][1]}`, seed {seed}, {SPLITS[split]} ({n} samples):\n\n"
                out[f"{name}-{split}"] = caption + per_alpha(run, split).to_markdown(index=False)
    return out
