"""Collect every run under a run or sweep directory and render the paper's figures.

``riskcvar-report DIR [--out OUT]`` reads each ``metrics.parquet`` (and
``run.json``) below DIR into one pandas table and writes, to OUT (default ``DIR/report``):

* ``id_boxplots.png``: per-sample implied alpha, VaR R2 and CVaR R2 against alpha, ID test;
* ``id_per_env.png``: the same per environment;
* ``ood_<ENV>.png``: for each held-out environment, its OOD metrics against ID (the held-out
  environment's samples seen by a model trained on all, when such a run is present; else
  the holdout run's own ID split);
* ``worlds_per_env.png``: the per-sample metrics on the held-out worlds, per environment;
* ``baselines.png`` / ``baselines_worlds.png``: pooled metrics per method -- CVaR model(s),
  handcrafted, L1, NLL -- on the ID test and on the held-out worlds;
* ``network_outputs.png``: the network-output figure of the first run that has one;
* ``summary.md`` and ``metrics.parquet``: the runs, their times and pooled tables (and the
  sections of ``riskcvar-study calibration`` / ``unfamiliar`` / ``fallback`` written to
  ``OUT/calibration`` / ``OUT/unfamiliar`` / ``OUT/fallback``, as ``make sweep`` does);
* where runs held an environment out (split ``ood``), the held-out environments' table of
  ``riskcvar.report.ood``: ``tables/ood.md`` (the docs' ``sweep-ood`` block) and ``ood.parquet``;
* where runs were planned on (``riskcvar-plan DIR``), the planning section of
  ``riskcvar.report.planning``: ``planning.md``, ``planning_tradeoff.png``, ``planning_paths.png``.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import matplotlib.pyplot as plt
import pandas as pd

from riskcvar import plots
from riskcvar.cli import check_output_dir
from riskcvar.evaluate import pooled
from riskcvar.io.files import atomic_path, atomic_write_text
from riskcvar.judge import BAR_RANGE, DEPLOYED_ROWS, skill_differences
from riskcvar.report.headline import tables
from riskcvar.report.labels import method_label
from riskcvar.report.ood import ood_section, with_deployed
from riskcvar.report.planning import planning_section


def collect(root: Path) -> pd.DataFrame:
    """All metric rows below ``root``, with run directory and timing columns."""
    frames = []
    for path in sorted(root.rglob("metrics.parquet")):
        if "report" in path.relative_to(root).parts[:-1]:
            continue
        df = pd.read_parquet(path).assign(run_dir=str(path.parent))
        info = path.parent / "run.json"
        if info.exists():
            meta = json.loads(info.read_text())
            df = df.assign(fit_seconds=meta.get("fit_seconds"))
        frames.append(df)
    if not frames:
        raise FileNotFoundError(f"no metrics.parquet below {root}: run riskcvar.job first")
    rows = pd.concat(frames, ignore_index=True)
    return rows.assign(
        label=[
            method_label(m, loss) for m, loss in zip(rows["method"], rows["loss_name"], strict=True)
        ]
    )


def one_handcrafted(rows: pd.DataFrame) -> pd.DataFrame:
    """Every model row, and the handcrafted baseline's rows of one run per (split, holdout):
    all runs on the same split score it on the same samples, so copies would only repeat."""
    hand = rows[rows["method"] == "handcrafted"]
    first = hand.groupby(["split", "holdout"])["run_dir"].transform("first")
    return pd.concat([rows[rows["method"] != "handcrafted"], hand[hand["run_dir"] == first]],
                     ignore_index=True)  # fmt: skip


def _baselines(rows: pd.DataFrame, split: str = "id") -> pd.DataFrame:
    """A split's rows of every model plus one copy of the handcrafted baseline."""
    return one_handcrafted(rows[rows["split"] == split])


def render(rows: pd.DataFrame, out: Path) -> list[Path]:
    """Write every figure the rows allow; returns the paths written."""
    out.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []

    def save(fig: plt.Figure, name: str) -> None:
        with atomic_path(out / name) as tmp:
            fig.savefig(tmp, dpi=110)
        plt.close(fig)
        written.append(out / name)

    cvar_models = rows[(rows["method"] == "model") & rows["loss_name"].str.startswith("cvar")]
    id_rows = cvar_models[cvar_models["split"] == "id"]
    if len(id_rows):
        save(plots.metric_boxplots(id_rows, title="ID test, CVaR model"), "id_boxplots.png")
        save(plots.metric_boxplots(id_rows, hue="env", title="ID test per environment"),
             "id_per_env.png")  # fmt: skip
    for env in sorted(cvar_models.loc[cvar_models["split"] == "ood", "env"].unique()):
        ood = cvar_models[(cvar_models["split"] == "ood") & (cvar_models["env"] == env)]
        trained_on_all = id_rows[(id_rows["env"] == env) & (id_rows["holdout"] == "")]
        ref = trained_on_all if len(trained_on_all) else id_rows[id_rows["holdout"] == env]
        name = "ID (trained on all)" if len(trained_on_all) else "ID (other environments)"
        both = pd.concat([ood.assign(test=f"OOD {env}"), ref.assign(test=name)])
        save(plots.metric_boxplots(both, hue="test", title=f"held out: {env}"), f"ood_{env}.png")
    worlds = cvar_models[cvar_models["split"] == "worlds"]
    if len(worlds):
        save(plots.metric_boxplots(worlds, hue="env", title="held-out worlds per environment"),
             "worlds_per_env.png")  # fmt: skip
    for split, name, title in (
        ("id", "baselines.png", "ID test, pooled"),
        ("worlds", "baselines_worlds.png", "held-out worlds, pooled"),
    ):
        base = _baselines(rows, split)
        if base["label"].nunique() > 1:
            table = pooled(base, ["label", "alpha"])
            save(plots.method_comparison(table, title=title), name)
    for run_dir in rows["run_dir"].unique():
        src = Path(run_dir) / "network_outputs_id.png"
        if src.exists():
            shutil.copy(src, out / "network_outputs.png")
            written.append(out / "network_outputs.png")
            break
    return written


def summary_markdown(rows: pd.DataFrame) -> str:
    runs = rows.groupby("run_dir", sort=True).agg(
        run=("run", "first"),
        model=("model_name", "first"),
        loss=("loss_name", "first"),
        holdout=("holdout", "first"),
        fit_seconds=("fit_seconds", "first"),
    )
    lines = ["# riskcvar report", "", "## Runs", "", runs.to_markdown(index=False), ""]
    lines += ["## The judge: joint-score skill, model - handcrafted", "",
              judge_summary(rows).to_markdown(index=False, floatfmt="+.3f"), ""]  # fmt: skip
    table = pooled(one_handcrafted(rows), ["label", "split", "alpha"])
    for (label, split), part in table.groupby(["label", "split"]):
        lines += [f"## {label}, {split} test (pooled)", "",
                  part[["alpha", "n_samples", "implied_alpha", "implied_alpha_rand", "var_r2",
                        "cvar_r2", "fz_skill", "var_oracle_mae", "cvar_oracle_mae",
                        "var_oracle_noise", "cvar_oracle_noise"]].to_markdown(
                      index=False, floatfmt=".3f"), ""]  # fmt: skip
    return "\n".join(lines)


def judge_summary(rows: pd.DataFrame) -> pd.DataFrame:
    """Per run and split: the model's joint-score skill minus the handcrafted map's, pooled
    over alpha 0.1..0.9 with its paired-bootstrap interval, and how many of the alphas have the
    interval's 5th percentile above 0 (``riskcvar.judge``)."""
    out = []
    for run_dir, run in rows.groupby("run_dir", sort=True):
        over = skill_differences(run, ["split"])
        per = skill_differences(run, ["split", "alpha"])
        per = per[per["alpha"].between(*BAR_RANGE)]
        for r in over[over["method"] == "model"].to_dict("records"):
            mine = per[(per["split"] == r["split"]) & (per["method"] == "model")]
            above = f"{int((mine['lo'] > 0).sum())} of {len(mine)}"
            out.append({"run": Path(run_dir).name, "split": r["split"],
                        "difference": r["difference"], "5 %": r["lo"], "95 %": r["hi"],
                        "alphas above": above})  # fmt: skip
    return pd.DataFrame(out)


def report(runs: Path, out: Path | None = None) -> Path:
    """Collect every run under ``runs`` into ``out`` (default ``runs/report``)."""
    out = check_output_dir(out or runs / "report", what="report")
    rows = collect(runs)
    written = render(rows, out)
    written += planning_section(runs, out)[0]  # runs planned on (riskcvar-plan)
    with atomic_path(out / "metrics.parquet") as tmp:
        rows.to_parquet(tmp, index=False)
    text = summary_markdown(rows)
    for part in ("calibration", "unfamiliar", "fallback"):  # riskcvar-study's, in OUT/<study>
        extra = out / part / "summary.md"
        text += "\n" + extra.read_text() if extra.is_file() else ""
    atomic_write_text(out / "summary.md", text)
    for name, table in tables(rows).items():  # the docs' tables (riskcvar.report.docs)
        written.append(atomic_write_text(out / "tables" / f"{name}.md", table + "\n"))
    # leave-one-environment-out runs: tables/ood.md, the deployed map from the fallback study
    written += ood_section(with_deployed(rows, out / "fallback" / DEPLOYED_ROWS), out)
    print(f"{rows['run_dir'].nunique()} run(s), {len(rows)} rows -> {out}")
    for path in written:
        print(f"  {path}")
    return out
