"""The held-out environments' table: is the deployed label-free map ever worse than the
handcrafted one where the robot has never been?

For every leave-one-environment-out run (its ``ood`` split: the held-out environment's
samples) and every alpha of ``BAR_RANGE`` (0.1 .. 0.9), plus one row pooled over those alphas:
the joint-score skill of the model, the handcrafted map and the deployed map; the paired
bootstrap 5th-95th percentile interval of each map's skill minus the handcrafted map's
(``riskcvar.judge.skill_differences``, the judge's own resampling); the oracle VaR / CVaR errors
beside the oracle's own noise (a diagnostic); and the calibration error, |randomized implied
alpha - alpha|. The deployed map is what ``riskcvar-costmap`` serves with no labels: the
fallback blend (``riskcvar.fallback``) with a rule fitted on the *other* runs, scored by
``riskcvar-study fallback`` on the same samples (its ``deployed.parquet``, which ``with_deployed``
joins to the runs' rows), or the model itself where no such rows exist.

Why recompute from ``metrics.parquet`` rather than read ``judge.parquet``: the latter holds the
model's difference only, and the bootstrap (same seed, same samples) gives the same interval.

Three bars, on the deployed map (``ood_bars``): per environment and alpha, the 95th percentile
of its difference to the handcrafted map is >= 0 (not below it by more than the bootstrap
noise); pooled over alpha, the 5th percentile is > 0 in at least ``BETTER_SHARE`` of the
environments; the largest calibration error over the alphas is <= ``CALIBRATION_BAR`` in every
environment.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd

from riskcvar.evaluate import pooled
from riskcvar.io.files import atomic_path, atomic_write_text
from riskcvar.judge import BAR_RANGE, BOOTSTRAP, DEPLOYED, OOD_SPLIT, skill_differences

BASELINE = "handcrafted"
#: The largest |randomized implied alpha - alpha| a calibrated map may show.
CALIBRATION_BAR = 0.05
#: The share of held-out environments in which the deployed map must beat the handcrafted one
#: pooled over alpha (4 of 6).
BETTER_SHARE = 2 / 3
#: The table's columns per map: joint skill, difference to the handcrafted map and its
#: interval, oracle errors, calibration error.
MAPS = ("model", "handcrafted", "deployed")


def sweep_rows(sweep: Path) -> pd.DataFrame:
    """Every metric row below ``sweep`` (each run's ``metrics.parquet``, report folders
    skipped), with its run directory: the input of ``ood_table``."""
    sweep = Path(sweep)
    frames = [pd.read_parquet(p).assign(run_dir=str(p.parent))
              for p in sorted(sweep.rglob("metrics.parquet"))
              if "report" not in p.relative_to(sweep).parts[:-1]]  # fmt: skip
    if not frames:
        raise FileNotFoundError(f"no metrics.parquet below {sweep}")
    return pd.concat(frames, ignore_index=True)


def with_deployed(rows: pd.DataFrame, path: Path) -> pd.DataFrame:
    """``rows`` (the runs' metric rows) and, where ``path`` exists, the deployed map's rows of
    ``riskcvar-study fallback``, each on its run's ``run_dir`` (matched by the run folder's
    name) with the reference score ``fz_den`` of the run's own handcrafted row of the same
    sample and alpha: the skill's denominator is the job's, so the pairs match."""
    path = Path(path)
    if not path.is_file():
        return rows
    extra = pd.read_parquet(path)
    dirs = {Path(str(d)).name: d for d in rows["run_dir"].unique()}
    extra = extra.assign(run_dir=[dirs.get(Path(str(d)).name) for d in extra["run_dir"]])
    extra = extra[extra["run_dir"].notna()].drop(columns="fz_den")
    keys = ["run_dir", "split", "env", "sample", "alpha"]
    hand = rows[rows["method"] == BASELINE][[*keys, "fz_den"]]
    extra = extra.assign(alpha=extra["alpha"].round(6)).merge(
        hand.assign(alpha=hand["alpha"].round(6)), on=keys, how="inner"
    )
    return pd.concat([rows, extra[[c for c in extra if c in rows]]], ignore_index=True)


def deployed_method(methods: pd.Series) -> str:
    """The method that stands for the deployed map in a run's rows: ``deployed`` where
    scored, else the model (no fallback is applied unless asked for)."""
    return DEPLOYED if (methods == DEPLOYED).any() else "model"


def _run_table(run: pd.DataFrame, n_boot: int) -> pd.DataFrame:
    """One run's ood rows -> per alpha of ``BAR_RANGE`` and pooled (alpha NaN) rows."""
    deployed = deployed_method(run["method"])
    run = run[run["method"].isin(["model", BASELINE, deployed])]
    run = run[run["alpha"].between(*BAR_RANGE)]
    per = skill_differences(run, ["alpha"], BASELINE, n_boot)
    over = skill_differences(run, [], BASELINE, n_boot).assign(alpha=np.nan)
    diffs = pd.concat([per, over], ignore_index=True)
    stats = pooled(run, ["method", "alpha"]).set_index(["method", "alpha"])
    stats["calibration"] = (stats["implied_alpha_rand"] - stats.index.get_level_values(1)).abs()
    out = []
    for alpha in [*sorted(per["alpha"].unique()), np.nan]:
        row: dict[str, object] = {"alpha": alpha, "deployed_is": deployed}
        for name in MAPS:
            method = deployed if name == "deployed" else name
            if name != BASELINE:
                d = diffs[(diffs["method"] == method) & _same(diffs["alpha"], alpha)].iloc[0]
                row["n_samples"] = int(d["n_samples"])
                row[f"skill_{name}"] = d["skill"]
                row[f"skill_{BASELINE}"] = d["baseline_skill"]
                row[f"diff_{name}"], row[f"lo_{name}"], row[f"hi_{name}"] = (
                    d["difference"], d["lo"], d["hi"])  # fmt: skip
            s = stats.loc[method]
            s = s if np.isnan(alpha) else s[np.isclose(s.index, alpha)]
            # pooled over alpha: mean oracle error, worst calibration
            row[f"var_err_{name}"] = float(s["var_oracle_mae"].mean())
            row[f"cvar_err_{name}"] = float(s["cvar_oracle_mae"].mean())
            row[f"calibration_{name}"] = float(s["calibration"].max())
        s = stats.loc["model"]
        s = s if np.isnan(alpha) else s[np.isclose(s.index, alpha)]
        row["var_noise"] = float(s["var_oracle_noise"].mean())
        row["cvar_noise"] = float(s["cvar_oracle_noise"].mean())
        out.append(row)
    return pd.DataFrame(out)


def _same(values: pd.Series, alpha: float) -> pd.Series:
    return values.isna() if np.isnan(alpha) else np.isclose(values, alpha)


def ood_table(rows: pd.DataFrame, n_boot: int = BOOTSTRAP) -> pd.DataFrame:
    """Per held-out environment (``env``) and run, per alpha of ``BAR_RANGE`` and pooled over
    them (``alpha`` NaN): the skills, differences to the handcrafted map with their bootstrap
    ``lo`` / ``hi``, oracle errors with the oracle noise, and calibration errors of the model,
    the handcrafted map and the deployed map (``deployed_is`` says which method stands for it).
    Empty when ``rows`` hold no ``ood`` split."""
    rows = rows[rows["split"] == OOD_SPLIT]
    if rows.empty:
        return pd.DataFrame()
    if "run_dir" not in rows:
        rows = rows.assign(run_dir=rows.get("run", ""))
    if "holdout" not in rows:
        rows = rows.assign(holdout=rows["env"])
    out = []
    for (env, run_dir), run in rows.groupby(["holdout", "run_dir"], sort=True):
        table = _run_table(run, n_boot)
        table.insert(0, "run", Path(str(run_dir)).name)
        table.insert(0, "env", env)
        out.append(table)
    return pd.concat(out, ignore_index=True)


def ood_bars(table: pd.DataFrame) -> list[dict[str, object]]:
    """The three bars on the deployed map: name, passed, and the cases that decide it."""
    per = table[table["alpha"].notna()]
    over = table[table["alpha"].isna()]
    worse = per[~(per["hi_deployed"] >= 0)]
    n_env = len(over)
    need = math.ceil(BETTER_SHARE * n_env - 1e-9)
    better = over[over["lo_deployed"] > 0]
    off = over[~(over["calibration_deployed"] <= CALIBRATION_BAR)]

    def cases(part: pd.DataFrame, column: str, alpha: bool, sign: str = "+") -> str:
        return ", ".join(
            f"{r['env']}" + (f"@{r['alpha']:g}" if alpha else "") + f" {r[column]:{sign}.4f}"
            for _, r in part.iterrows()
        )

    return [
        {"bar": "never worse: 95th pct of (deployed - handcrafted) >= 0 at every env and alpha",
         "passed": worse.empty,
         "detail": f"{len(per) - len(worse)} of {len(per)} cells"
                   + (f"; below: {cases(worse, 'hi_deployed', True)}" if len(worse) else "")},
        {"bar": f"better in most: pooled 5th pct > 0 in >= {need} of {n_env} envs",
         "passed": len(better) >= need,
         "detail": f"{len(better)} of {n_env}: {cases(over, 'lo_deployed', False)}"},
        {"bar": f"calibrated: max |implied alpha (random ties) - alpha| <= {CALIBRATION_BAR:g} "
                "in every env",
         "passed": off.empty,
         "detail": cases(over, "calibration_deployed", False, "")},
    ]  # fmt: skip


def _interval(r: pd.Series, name: str) -> str:
    return f"{r[f'diff_{name}']:+.3f} [{r[f'lo_{name}']:+.3f}, {r[f'hi_{name}']:+.3f}]"


def ood_markdown(table: pd.DataFrame) -> str:
    """The table as markdown (one line per env and alpha, ``pooled`` over alpha last per env),
    with a PASS / FAIL line per bar under it."""
    same = (table["deployed_is"] == "model").all()
    several = table.groupby("env")["run"].nunique().max() > 1
    lines = []
    for _, r in table.iterrows():
        row = {"env": r["env"], **({"run": r["run"]} if several else {}),
               "alpha": "pooled" if np.isnan(r["alpha"]) else f"{r['alpha']:g}",
               "n": int(r["n_samples"]),
               "joint skill: model / hand / deployed": " / ".join(
                   f"{r[f'skill_{m}']:.3f}" for m in MAPS)}  # fmt: skip
        if same:
            row["deployed (= model) - hand [5 %, 95 %]"] = _interval(r, "deployed")
        else:
            row["model - hand [5 %, 95 %]"] = _interval(r, "model")
            row["deployed - hand [5 %, 95 %]"] = _interval(r, "deployed")
        for risk, label in (("var", "VaR"), ("cvar", "CVaR")):
            row[f"{label} error: model / hand (noise)"] = (
                f"{r[f'{risk}_err_model']:.3f} / {r[f'{risk}_err_handcrafted']:.3f} "
                f"({r[f'{risk}_noise']:.3f})")  # fmt: skip
        row["calibration error: model / hand / deployed"] = " / ".join(
            f"{r[f'calibration_{m}']:.3f}" for m in MAPS
        )
        lines.append(row)
    deployed = ("the model (no fallback)" if same
                else "the fallback blend with the rule fitted on the other runs "
                     "(`riskcvar-study fallback`)")  # fmt: skip
    text = (
        f"held-out environments: `riskcvar-report` over {table['run'].nunique()} "
        f"leave-one-environment-out runs (split `{OOD_SPLIT}`), {table['env'].nunique()} "
        f"environments; deployed map: {deployed}. Joint-score skill, "
        "difference to the handcrafted map with its paired-bootstrap 5th-95th percentiles, "
        "oracle errors (mean over alpha in `pooled`) and calibration error |randomized implied "
        "alpha - alpha| (the largest over alpha 0.1..0.9 in `pooled`):\n\n"
        + pd.DataFrame(lines).to_markdown(index=False)
        + "\n\n"
    )
    for bar in ood_bars(table):
        text += f"- **{'PASS' if bar['passed'] else 'FAIL'}** {bar['bar']} ({bar['detail']})\n"
    return text


def ood_section(rows: pd.DataFrame, out: Path, n_boot: int = BOOTSTRAP) -> list[Path]:
    """``out/tables/ood.md`` (the docs' ``sweep-ood`` block: ``make docs-results`` reads the
    sweep's report with the prefix ``sweep``) and ``out/ood.parquet`` from metric rows
    (``riskcvar.report.runs.collect`` or ``sweep_rows``); the paths written, none without an
    ``ood`` split."""
    table = ood_table(rows, n_boot)
    if table.empty:
        return []
    out = Path(out)
    with atomic_path(out / "ood.parquet") as tmp:
        table.to_parquet(tmp, index=False)
    return [out / "ood.parquet", atomic_write_text(out / "tables" / "ood.md", ood_markdown(table))]
