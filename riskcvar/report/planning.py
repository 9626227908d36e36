"""The planning section of a report: every ``planning.parquet`` below a run or sweep directory
pooled into one table (per split x method x alpha) and two figures.

* ``planning.md``: goals, share unreachable, failures and failure rate (share of planned
  paths that cross lethal truth), mean path length relative to the oracle's, realised risk
  (CVaR over the draws of the path's max and summed cost, mean over paths) and the truth's
  max along them;
* ``planning_tradeoff.png``: failure rate against relative path length and against the share
  of unreachable goals, one point per alpha and method (the radial pattern a star), ID and
  OOD side by side;
* ``planning_paths.png``: paths of each method drawn over the truth map for a few samples,
  one column per alpha;
* ``planning.parquet``: the pooled rows.

The handcrafted baseline and the oracle do not depend on the run: one copy of each per
(split, holdout) is kept, as ``riskcvar.report.runs`` keeps one handcrafted copy.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from matplotlib.colors import ListedColormap

from riskcvar.data.store import Dataset
from riskcvar.io.files import atomic_path, atomic_write_text
from riskcvar.plan.run import PLANNING
from riskcvar.plots import RISK_CMAP
from riskcvar.report.labels import LOSS_LABELS, method_label

#: Methods that depend on the sample alone, not on the run's model.
RUN_FREE = ("handcrafted", "oracle")
ORDER = ("oracle", "handcrafted", *LOSS_LABELS.values())
COLOURS = {"oracle": "black", "handcrafted": "tab:orange", "CVaR model (l1 fit)": "tab:blue",
           "CVaR model (mean fit)": "tab:cyan", "L1 model": "tab:green",
           "Gaussian NLL model": "tab:purple"}  # fmt: skip


def collect_planning(root: str | Path) -> pd.DataFrame | None:
    """Every planning row below ``root`` (None when no run has been planned on), with a
    ``label`` per method and one copy of the run-free methods per (split, holdout)."""
    root = Path(root)
    paths = [p for p in sorted(root.rglob(PLANNING))
             if "report" not in p.relative_to(root).parts[:-1]]  # fmt: skip
    frames = [pd.read_parquet(p) for p in paths]
    frames = [f for f in frames if len(f)]
    if not frames:
        return None
    configs = sorted({f.attrs.get("config", "unrecorded") for f in frames})
    rows = pd.concat(frames, ignore_index=True)
    free = rows["method"].isin(RUN_FREE)
    first = rows[free].groupby(["split", "holdout"], dropna=False)["run_dir"].transform("first")
    rows = pd.concat([rows[~free], rows[free][rows.loc[free, "run_dir"] == first]],
                     ignore_index=True)  # fmt: skip
    labels = [m if m == "oracle" else method_label(m, loss)
              for m, loss in zip(rows["method"], rows["loss_name"], strict=True)]  # fmt: skip
    rows = rows.assign(label=labels, alpha_label=_alpha_labels(rows))
    rows.attrs = {"configs": configs}  # the PlanConfigs the runs were planned with, as JSON
    return rows


def _alpha_labels(rows: pd.DataFrame) -> list[str]:
    return [p if p != "constant" else f"{a:g}"
            for p, a in zip(rows["pattern"], rows["alpha"], strict=True)]  # fmt: skip


def planning_table(rows: pd.DataFrame) -> pd.DataFrame:
    """Per split x method x alpha: goals, unreachable share, and over the planned paths the
    failure rate, mean relative length, realised risk and truth max."""
    reached = rows[rows["reached"]]
    keys = ["split", "label", "alpha_label"]
    table = rows.groupby(keys).agg(goals=("reached", "size"), unreachable=("reached", "mean"))
    table["unreachable"] = 1.0 - table["unreachable"]
    stats = reached.groupby(keys).agg(
        failures=("failure", "sum"),
        failure=("failure", "mean"),
        rel_length=("rel_length", "mean"),
        risk_max=("risk_max", "mean"),
        risk_sum=("risk_sum", "mean"),
        truth_max=("truth_max", "mean"),
    )
    table = table.join(stats).reset_index()
    table["failures"] = table["failures"].astype("Int64")  # a count (missing: none planned)
    rank = {k: i for i, k in enumerate(ORDER)}
    table["_m"] = table["label"].map(lambda s: rank.get(s, len(rank)))
    table["_a"] = table["alpha_label"].map(lambda s: float(s) if s[0].isdigit() else 2.0)
    table = table.sort_values(["split", "_m", "_a"]).drop(columns=["_m", "_a"])
    return table.rename(columns={"label": "method", "alpha_label": "alpha"}).reset_index(drop=True)


def tradeoff_figure(table: pd.DataFrame) -> plt.Figure:
    """Failure rate against relative path length (top) and against the share of goals found
    unreachable (bottom) per method, one point per alpha (the radial pattern a star)."""
    splits = sorted(table["split"].unique())
    fig, axes = plt.subplots(2, len(splits), figsize=(6.2 * len(splits), 9.0), squeeze=False)
    prices = (("rel_length", "path length / oracle's (mean over planned paths)"),
              ("unreachable", "share of goals found unreachable"))  # fmt: skip
    for col, split in enumerate(splits):
        part = table[table["split"] == split]
        for ax, (price, xlabel) in zip(axes[:, col], prices, strict=True):
            for method, m in part.groupby("method", sort=False):
                colour = COLOURS.get(method)
                constant = m["alpha"].str[0].str.isdigit()
                if method == "oracle":
                    ax.plot(m[price], m["failure"], "x", c=colour, ms=10, label=method)
                    continue
                const, radial = m[constant], m[~constant]
                ax.plot(const[price], const["failure"], "o-", c=colour, label=method, ms=5)
                for _, r in const.iterrows():
                    ax.annotate(f"α={r['alpha']}", (r[price], r["failure"]), xytext=(3, 3),
                                textcoords="offset points", fontsize=7, color=colour)  # fmt: skip
                ax.plot(radial[price], radial["failure"], "*", c=colour, ms=11,
                        label=f"{method}, radial α")  # fmt: skip
            ax.set_xlabel(xlabel)
            ax.set_ylabel("failure rate (planned paths crossing lethal truth)")
            ax.set_title(f"{split} test: {int(part['goals'].max())} goals")
            ax.grid(alpha=0.3)
        axes[0, col].legend(fontsize=7)
    fig.tight_layout()
    return fig


def _pick_samples(rows: pd.DataFrame, split: str, n: int) -> list[tuple[str, int]]:
    """Up to ``n`` (data root, sample) of ``split`` where the methods' plans differ most (most
    failed plans, then most goals)."""
    part = rows[rows["split"] == split]
    score = part.groupby(["data_root", "sample"]).agg(
        fails=("failure", lambda f: float(np.nansum(f))), goals=("goal", "nunique")
    )
    score = score.sort_values(["fails", "goals"], ascending=False)
    return list(score.index[:n])


def paths_figure(rows: pd.DataFrame, samples_per_split: int = 2, margin: int = 8) -> plt.Figure:
    """Each method's paths over the truth map (risk colours; unseen cells grey), one row per
    sample and one column per alpha, zoomed onto the paths (``margin`` cells around them); the
    oracle's path dashed in every panel, goals as cyan circles, the robot a green triangle."""
    picks = [(s, *rs) for s in sorted(rows["split"].unique())
             for rs in _pick_samples(rows, s, samples_per_split)]  # fmt: skip
    alphas = sorted(rows.loc[rows["method"] != "oracle", "alpha_label"].unique(),
                    key=lambda s: float(s) if s[0].isdigit() else 2.0)  # fmt: skip
    fig, axes = plt.subplots(len(picks), len(alphas), squeeze=False,
                             figsize=(3.6 * len(alphas), 3.6 * len(picks)))  # fmt: skip
    unseen = ListedColormap([(0.6, 0.6, 0.6, 0.55)])
    for i, (split, root, sample) in enumerate(picks):
        arrays = Dataset(root, verify=False)[int(sample)]
        truth, known = np.asarray(arrays["truth"], np.float32), np.asarray(arrays["known"], bool)
        mine = rows[(rows["split"] == split) & (rows["data_root"] == root)
                    & (rows["sample"] == sample)]  # fmt: skip
        env, h = mine["env"].iloc[0], truth.shape[0]
        for j, alpha in enumerate(alphas):
            ax = axes[i, j]
            ax.imshow(truth, origin="lower", cmap=RISK_CMAP, vmin=0, vmax=1)
            ax.imshow(np.ma.masked_where(known, np.ones_like(truth)), origin="lower",
                      cmap=unseen)  # fmt: skip
            here = mine[(mine["alpha_label"] == alpha) | (mine["method"] == "oracle")]
            for label, part in here[here["reached"]].groupby("label", sort=False):
                for first, (_, r) in enumerate(part.iterrows()):
                    ax.plot(r["path_cols"], r["path_rows"], "--" if label == "oracle" else "-",
                            c=COLOURS.get(label), lw=1.4 if label == "oracle" else 1.1,
                            label=label if first == 0 else None)  # fmt: skip
            goals = mine.drop_duplicates("goal")
            ax.plot(goals["goal_col"], goals["goal_row"], "o", mfc="none", mec="cyan", ms=6)
            ax.plot([h // 2], [h // 2], "^", c="lime", ms=7)
            paths = zip(mine["path_rows"].dropna(), mine["path_cols"].dropna(), strict=True)
            cells = [(r, c) for rr, cc in paths for r, c in zip(rr, cc, strict=True)]
            cells = np.array(cells or [(h // 2, h // 2)])
            lo = np.maximum(cells.min(0) - margin, 0)  # zoom onto the paths
            hi = np.minimum(cells.max(0) + margin, np.array(truth.shape) - 1)
            side = max(hi - lo)
            ax.set_xlim(lo[1] - 0.5, lo[1] + side + 0.5)
            ax.set_ylim(lo[0] - 0.5, lo[0] + side + 0.5)
            ax.set_xticks([])
            ax.set_yticks([])
            ax.set_title(f"{split} {env} #{sample}, α={alpha}", fontsize=9)
    handles = {h.get_label(): h for ax in axes.flat for h in ax.get_lines()
               if not h.get_label().startswith("_")}  # fmt: skip
    order = [k for k in ORDER if k in handles] + [k for k in handles if k not in ORDER]
    fig.legend([handles[k] for k in order], order, loc="lower center", ncol=len(order))
    fig.tight_layout(rect=(0, 0.04, 1, 1))
    return fig


def planning_section(root: str | Path, out: str | Path) -> tuple[list[Path], pd.DataFrame]:
    """Write the planning table, figures and pooled rows of every planned run below ``root``
    into ``out``; returns (paths written, table). Nothing is written when no run was planned
    on (``riskcvar-plan DIR`` plans)."""
    rows = collect_planning(root)
    if rows is None:
        return [], pd.DataFrame()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    table = planning_table(rows)
    written = []
    for name, fig in (("planning_tradeoff.png", tradeoff_figure(table)),
                      ("planning_paths.png", paths_figure(rows))):  # fmt: skip
        with atomic_path(out / name) as tmp:
            fig.savefig(tmp, dpi=110)
        plt.close(fig)
        written.append(out / name)
    configs = rows.attrs.get("configs", [])
    note = "one PlanConfig" if len(configs) == 1 else f"{len(configs)} PlanConfigs (runs differ!)"
    body = table.to_markdown(index=False, floatfmt=".3f")
    atomic_write_text(out / "planning.md",
                      "# Planning on the costmaps, judged by the truth\n\n" + body
                      + f"\n\nPlanned with {note}:\n\n"
                      + "\n".join(f"    {c}" for c in configs) + "\n")  # fmt: skip
    # the docs' block (riskcvar.report.docs): ``sweep-planning`` with make docs-results' prefix
    atomic_write_text(out / "tables" / "planning.md", body + "\n")
    with atomic_path(out / PLANNING) as tmp:
        rows.to_parquet(tmp, index=False)
    return [*written, out / "planning.md", out / "tables" / "planning.md", out / PLANNING], table
