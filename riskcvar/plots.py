"""The paper's result figures from metric rows (seaborn), shared by TensorBoard and the report.

Rows are the per-sample metric rows of ``riskcvar.evaluate`` (one per method x sample x
alpha) with run columns added (``run``, ``label`` for the method's display name, ...).
Every function returns a matplotlib Figure; callers save it or log it.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
import seaborn as sns
from matplotlib.colors import LinearSegmentedColormap

# box plots put alpha on a categorical axis on purpose ("0.05" ... "0.95"); under Hydra's INFO
# logging matplotlib would say so for every axis of every figure
logging.getLogger("matplotlib.category").setLevel(logging.WARNING)

METRICS = (("implied_alpha", "implied α"), ("implied_alpha_rand", "implied α, ties at random"),
           ("var_r2", "VaR R²"), ("cvar_r2", "CVaR R²"),
           ("fz_skill", "joint (VaR, CVaR) score skill"))  # fmt: skip
#: Errors against the K draws' per-cell risk (pooled comparisons only; lower is better).
ORACLE_METRICS = (("var_oracle_mae", "VaR error vs the draws"),
                  ("cvar_oracle_mae", "CVaR error vs the draws"))  # fmt: skip
#: The paper's risk colours: white <= 0.1, yellow to red, black > 0.9.
RISK_CMAP = LinearSegmentedColormap.from_list(
    "risk", [(0.0, "white"), (0.1, "white"), (0.1001, "yellow"), (0.9, "red"),
             (0.9001, "black"), (1.0, "black")])  # fmt: skip


def _alpha_axis(ax: plt.Axes, metric: str, alphas: Sequence[float]) -> None:
    ax.set_xlabel("α")
    if metric.startswith("implied_alpha"):
        ax.plot(range(len(alphas)), alphas, ":", c="k", lw=1.5, label="ideal")
        ax.set_ylim(-0.02, 1.02)
    elif "oracle" in metric:
        ax.set_ylim(bottom=0.0)
    else:
        ax.axhline(0.0, c="0.5", lw=0.8)
        ax.set_ylim(-1.0, 1.02)


def metric_boxplots(rows: pd.DataFrame, hue: str | None = None, title: str = "") -> plt.Figure:
    """Box plots of per-sample implied alpha, VaR R2 and CVaR R2 against alpha (the paper's
    ID / per-environment / OOD figures), split by ``hue`` (e.g. ``env`` or ``split``)."""
    alphas = sorted(rows["alpha"].unique())
    order = [f"{a:g}" for a in alphas]
    rows = rows.assign(alpha_label=rows["alpha"].map("{:g}".format))  # categorical x axis
    fig, axes = plt.subplots(1, len(METRICS), figsize=(5 * len(METRICS), 4.2))
    for ax, (metric, name) in zip(axes, METRICS, strict=True):
        sns.boxplot(data=rows, x="alpha_label", y=metric, hue=hue, ax=ax, fliersize=1.5,
                    linewidth=0.8, order=order)  # fmt: skip
        _alpha_axis(ax, metric, alphas)
        ax.set_ylabel(name)
        if hue is not None and ax is not axes[-1] and ax.get_legend() is not None:
            ax.get_legend().remove()
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return fig


def method_comparison(table: pd.DataFrame, title: str = "") -> plt.Figure:
    """Pooled metrics against alpha, one line per method (the paper's baseline comparison:
    CVaR model, handcrafted, L1, NLL); the ideal implied alpha dotted. ``table`` is
    ``evaluate.pooled(rows, ["label", "alpha"])``; the oracle errors where the data have them."""
    metrics = METRICS + tuple(m for m in ORACLE_METRICS if table[m[0]].notna().any())
    fig, axes = plt.subplots(1, len(metrics), figsize=(4.6 * len(metrics), 4.2))
    alphas = sorted(table["alpha"].unique())
    for ax, (metric, name) in zip(axes, metrics, strict=True):
        for label, part in table.groupby("label", sort=False):
            part = part.sort_values("alpha")
            idx = [alphas.index(a) for a in part["alpha"]]
            ax.plot(idx, part[metric], "o-", ms=4, label=str(label))
        _alpha_axis(ax, metric, alphas)
        ax.set_xticks(range(len(alphas)), [f"{a:g}" for a in alphas])
        ax.set_ylabel(name)
    axes[0].legend(fontsize=8)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return fig


def network_outputs(previews: Sequence[dict]) -> plt.Figure:
    """The paper's network-output figure: per sample, the label, CVaR at alpha 0.1/0.5/0.9,
    CVaR_a - VaR_0.1 at the same alphas, and CVaR - VaR_0.1 for the radial alpha."""
    cols = 8
    fig, axes = plt.subplots(len(previews), cols, figsize=(2.1 * cols, 2.2 * len(previews)),
                             squeeze=False)  # fmt: skip
    for row, p in zip(axes, previews, strict=True):
        unknown = p["mask"] < 0.5
        panels = [("label", p["label"], RISK_CMAP)]
        panels += [(f"CVaR α={a:g}", c, RISK_CMAP) for a, c in zip(p["alphas"], p["cvar"],
                                                                  strict=True)]  # fmt: skip
        panels += [(f"CVaR{a:g} − VaR0.1", c - p["var_0.1"], "magma")
                   for a, c in zip(p["alphas"], p["cvar"], strict=True)]  # fmt: skip
        panels += [("radial − VaR0.1", p["radial_cvar"] - p["var_0.1"], "magma")]
        for ax, (name, img, cmap) in zip(row, panels, strict=True):
            shown = np.ma.masked_where(unknown, img)
            ax.imshow(shown, origin="lower", cmap=cmap, vmin=0, vmax=1, interpolation="nearest")
            ax.set_facecolor("0.75")
            ax.set_xticks([])
            ax.set_yticks([])
            ax.set_title(name, fontsize=8)
        row[0].set_ylabel(f"{p['env']} #{p['sample']}", fontsize=8)
    fig.tight_layout()
    return fig
