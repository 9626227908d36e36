"""Why the correction hurts where it does: the tables of WORK/diagnostic_tables.md from
WORK/cells.parquet (``cells``), WORK/features_by_env.npz and WORK/relative.parquet
(``features``) and the sweep's runs' metrics.

    python -m experiments.heldout diag logs/sweeps/ood outputs/heldout
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from riskcvar.channels import FEATURE_CHANNELS, HANDCRAFTED_COMPONENTS
from riskcvar.io.files import atomic_write_text

from .common import ENVS, metrics_rows

NAMES = {-1: "none", 0: "slope", 1: "step", 2: "roughness", 3: "negative", 4: "collision"}


def md(df, fmt=".4f"):
    return df.to_markdown(floatfmt=fmt) + "\n"


def build(sweep: Path, work: Path) -> str:
    """The tables as markdown, also written to WORK/diagnostic_tables.md."""
    work = Path(work)
    lines = []

    def emit(text):  # as print() to the file
        lines.append(f"{text}\n")

    pd.set_option("display.width", 250)
    c = pd.read_parquet(work / "cells.parquet")
    c["alpha"] = c["alpha"].astype(float).round(2)
    c["type"] = np.where(c.sigma <= 1e-6, "sigma=0", c.dominant.map(NAMES))
    c["an"] = c.alpha * c.n_draws.astype(float)
    den = {}
    for env in ENVS:
        j = metrics_rows(sweep, env)
        j = j[j.method == "handcrafted"]
        den[env] = j.assign(alpha=j.alpha.round(2)).groupby(["split", "alpha"]).fz_den.sum()

    def contrib(df, by):
        """Contribution of each group to the skill difference model - handcrafted (sums to
        it)."""
        x = df.groupby(["holdout", "split", "alpha", *by], observed=True).dS.sum()
        d = np.array([den[h][(s, a)] for h, s, a, *_ in x.index])
        return -x / d

    o = c[c.split == "ood"]
    emit(
        "## 1. Skill difference model - handcrafted per held-out env and alpha, summed from cells\n"
    )
    emit(md(contrib(o, []).droplevel(1).unstack()))

    emit(
        "## 2. By handcrafted sigma: share of cells, largest |model - handcrafted| VaR / CVaR, "
        "contribution (pooled over alpha 0.1..0.9: sum / 9)\n"
    )
    o = o.assign(s0=np.where(o.sigma <= 1e-6, "sigma=0", "sigma>0"))
    a5 = o[o.alpha == 0.5]
    z = o[o.s0 == "sigma=0"]
    t = pd.DataFrame(
        {
            "share sigma=0": a5.groupby("holdout").apply(lambda x: (x.s0 == "sigma=0").mean()),
            "mu on sigma=0 cells (min)": a5[a5.s0 == "sigma=0"].groupby("holdout").mu.min(),
            "max |dV| sigma=0": z.groupby("holdout").apply(lambda x: (x.Vm - x.Vh).abs().max()),
            "max |dC| sigma=0": z.groupby("holdout").apply(lambda x: (x.Cm - x.Ch).abs().max()),
            "contrib sigma=0": contrib(z, []).groupby("holdout").sum() / 9,
            "contrib sigma>0": contrib(o[o.s0 == "sigma>0"], []).groupby("holdout").sum() / 9,
        }
    )
    emit(md(t))

    emit("## 3. By dominant component cost (sigma > 0 cells; 'none': all components <= 0.01)\n")
    emit("share of known cells:\n")
    share = a5.groupby(["holdout", "type"]).size().unstack()
    emit(md(share.div(a5.groupby("holdout").size(), axis=0), ".3f"))
    emit("contribution to the skill difference at alpha 0.5:\n")
    emit(md(contrib(o[o.alpha == 0.5], ["type"]).droplevel([1, 2]).unstack()))
    emit("contribution pooled over alpha 0.3..0.7 (sum / 5):\n")
    mid = o[o.alpha.between(0.29, 0.71)]
    emit(md(contrib(mid, ["type"]).groupby(["holdout", "type"]).sum().unstack() / 5))
    emit("contribution pooled over alpha 0.8..0.9 (sum / 2):\n")
    high = contrib(o[o.alpha >= 0.79], ["type"])
    emit(md(high.groupby(["holdout", "type"]).sum().unstack() / 2))

    emit(
        "## 4. By distance from the robot and known 8-neighbours (sigma > 0), contribution "
        "pooled over alpha 0.3..0.7 (sum / 5)\n"
    )
    mid = mid[mid.type != "sigma=0"]
    mid = mid.assign(
        distance_m=pd.cut(mid.distance, [0, 5, 10, 15, 20, 100]),
        neighbours_known=pd.cut(mid.neighbours, [-1, 4, 7, 8], labels=["0-4", "5-7", "8"]),
    )
    for by in ("distance_m", "neighbours_known"):
        part = contrib(mid, [by]).groupby(["holdout", by], observed=True).sum()
        emit(md(part.unstack() / 5))

    emit(
        "## 5. SO at alpha 0.4 / 0.5: by component and direction of the VaR correction, against "
        "the K-draw oracle (Vo, Co: per-cell empirical VaR / CVaR of the 8 draws)\n"
    )
    e = o[(o.holdout == "SO") & o.alpha.isin([0.4, 0.5])]
    e = e.assign(
        direction=np.select(
            [e.Vm - e.Vh > 0.005, e.Vm - e.Vh < -0.005], ["VaR raised", "VaR lowered"], "VaR kept"
        )
    )
    g = e.groupby(["alpha", "type", "direction"])
    d = np.array([den["SO"][("ood", a)] for a in g.dS.sum().index.get_level_values(0)])
    t = pd.DataFrame(
        {
            "cells": g.size(),
            "contrib": -g.dS.sum() / d,
            "Vm-Vh": g.apply(lambda x: (x.Vm - x.Vh).mean()),
            "Vh-Vo": g.apply(lambda x: (x.Vh - x.Vo).mean()),
            "Vm-Vo": g.apply(lambda x: (x.Vm - x.Vo).mean()),
            "Cm-Ch": g.apply(lambda x: (x.Cm - x.Ch).mean()),
            "Ch-Co": g.apply(lambda x: (x.Ch - x.Co).mean()),
            "Cm-Co": g.apply(lambda x: (x.Cm - x.Co).mean()),
        }
    )
    emit(md(t[t.cells >= 300]))

    emit(
        "## 6. Where the VaR correction is large (alpha 0.5; |Vm - Vh| bins): share of cells, "
        "contribution, mean correction, bias of both maps against the oracle, share of cells "
        "where the correction moved VaR towards the oracle\n"
    )
    o5 = o[o.alpha == 0.5]
    a5 = o5.assign(
        size=pd.cut(
            (o5.Vm - o5.Vh).abs(),
            [-1, 0.01, 0.05, 0.1, 2],
            labels=["<0.01", "0.01-0.05", "0.05-0.1", ">0.1"],
        )
    )
    g = a5.groupby(["holdout", "size"], observed=True)
    d = np.array([den[h][("ood", 0.5)] for h, _ in g.size().index])
    per_env = a5.groupby("holdout").size().reindex(g.size().index.get_level_values(0)).values
    t = pd.DataFrame(
        {
            "share": g.size() / per_env,
            "contrib": -g.dS.sum() / d,
            "Vm-Vh": g.apply(lambda x: (x.Vm - x.Vh).mean()),
            "Vh-Vo": g.apply(lambda x: (x.Vh - x.Vo).mean()),
            "Vm-Vo": g.apply(lambda x: (x.Vm - x.Vo).mean()),
            "towards oracle": g.apply(lambda x: ((x.Vm - x.Vo).abs() < (x.Vh - x.Vo).abs()).mean()),
        }
    )
    emit(md(t))

    emit(
        "## 7. Calibration: contribution of each cell type to (implied alpha - alpha), model and "
        "handcrafted (sums to the env's implied alpha - alpha)\n"
    )
    for env, alphas in (("SA", [0.5, 0.6, 0.7]), ("TB", [0.4, 0.5]), ("SO", [0.6])):
        e = o[(o.holdout == env) & o.alpha.isin(alphas)]
        s = e.groupby(["alpha", "type"])[["n_draws", "below_m", "below_h", "an"]].sum()
        n = e.groupby("alpha").n_draws.sum().astype(float).reindex(s.index.get_level_values(0))
        n = n.values
        t = pd.DataFrame(
            {
                "share": s.n_draws / n,
                "implied model": s.below_m / s.n_draws,
                "implied hand": s.below_h / s.n_draws,
                "contrib model": (s.below_m - s.an) / n,
                "contrib hand": (s.below_h - s.an) / n,
            }
        )
        emit(f"{env}:\n")
        emit(md(t, ".3f"))

    emit(
        "### Flat-floor cells (sigma > 0, mu <= 0.02): per run and split, share of known cells, "
        "share of label draws at 0 (<= 0.01), mean handcrafted sigma, mean model / handcrafted "
        "VaR at 0.5 and 0.7, empirical 0.7-quantile of the draws, implied alpha at 0.5 / 0.7\n"
    )
    f = c[(c.sigma > 1e-6) & (c.mu <= 0.02) & c.alpha.isin([0.5, 0.7])]
    rows = []
    for (h, s), g in f.groupby(["holdout", "split"]):
        g5, g7 = g[g.alpha == 0.5], g[g.alpha == 0.7]
        tot = c[(c.holdout == h) & (c.split == s) & (c.alpha == 0.5)]
        rows.append(
            {
                "run (held out)": h,
                "split": s,
                "share": len(g5) / len(tot),
                "sigma": g5.sigma.mean(),
                "Vm@0.5": g5.Vm.mean(),
                "Vh@0.5": g5.Vh.mean(),
                "Vm@0.7": g7.Vm.mean(),
                "Vh@0.7": g7.Vh.mean(),
                "Vo@0.7": g7.Vo.mean(),
                "implied m@0.5": g5.below_m.sum() / g5.n_draws.sum(),
                "implied h@0.5": g5.below_h.sum() / g5.n_draws.sum(),
                "implied m@0.7": g7.below_m.sum() / g7.n_draws.sum(),
                "implied h@0.7": g7.below_h.sum() / g7.n_draws.sum(),
            }
        )
    emit(md(pd.DataFrame(rows).set_index(["run (held out)", "split"]), ".3f"))
    emit(
        "### Flat-floor cells by distance from the robot (m), each environment held out by its "
        "own run: the draws' empirical VaR at 0.7 (Vo), the model's (Vm), the model's implied "
        "alpha at 0.7 and the share of the environment's flat cells\n"
    )
    g7 = f[(f.alpha == 0.7) & (f.split == "ood")]
    g7 = g7.assign(distance=pd.cut(g7.distance, [0, 2, 4, 6, 8, 12, 20]))
    by = g7.groupby(["env", "distance"], observed=True)
    t = pd.DataFrame({"Vo": by.Vo.mean(), "Vm": by.Vm.mean(),
                      "implied m": by.below_m.sum() / by.n_draws.sum(),
                      "share": by.size() / g7.groupby("env").size()})  # fmt: skip
    emit(md(t.unstack(0).swaplevel(axis=1).sort_index(axis=1), ".3f"))
    del c, o

    emit(
        "## 8. Inputs per environment (known cells of all its samples): the 9 BEV channels but "
        "the known mask, the 5 components, mu, sigma\n"
    )
    cols = [*FEATURE_CHANNELS[:9], *HANDCRAFTED_COMPONENTS, "mu", "sigma"]
    X = dict(np.load(work / "features_by_env.npz"))
    emit("mean:\n")
    emit(md(pd.DataFrame({e: X[e].mean(0) for e in ENVS}, index=cols).T, ".3f"))
    emit("95th percentile:\n")
    q95 = {e: np.quantile(X[e], 0.95, axis=0) for e in ENVS}
    emit(md(pd.DataFrame(q95, index=cols).T, ".2f"))
    smd, oor = {}, {}
    for e in ENVS:
        other = np.concatenate([X[k] for k in ENVS if k != e])
        sd = other.std(0)
        sd[sd == 0] = 1
        smd[e] = (X[e].mean(0) - other.mean(0)) / sd
        lo, hi = np.quantile(other, [0.001, 0.999], axis=0)
        oor[e] = ((X[e] < lo) | (X[e] > hi)).mean(0)
    emit("standardised mean difference to the other five (training) environments:\n")
    emit(md(pd.DataFrame(smd, index=cols).T, ".2f"))
    emit("share of cells outside the other five's [0.1 %, 99.9 %] range:\n")
    emit(md(pd.DataFrame(oor, index=cols).T, ".3f"))
    emit(
        "### Unfamiliar score (relative: score / threshold, > 1 unfamiliar; the run's input "
        "density)\n"
    )
    rel = pd.read_parquet(work / "relative.parquet")
    t = rel.groupby(["run", "split"]).relative.describe(percentiles=[0.1, 0.5, 0.9])
    t["share > 1"] = rel.groupby(["run", "split"]).relative.apply(lambda x: (x > 1).mean())
    emit(md(t.drop(columns=["std", "min", "max"]), ".2f"))
    text = "".join(lines)
    atomic_write_text(work / "diagnostic_tables.md", text)
    print(text, end="")
    return text
