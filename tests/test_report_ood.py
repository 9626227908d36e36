"""The held-out environments' table (``riskcvar.report.ood``) on tiny synthetic metric rows
whose answers are known: skills from the summed score terms, a cell where the model is worse
than the handcrafted map fails the first bar, a miscalibrated environment the third, and a
``deployed`` method, where scored, is what the bars judge."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from riskcvar.alpha import EVAL_ALPHAS
from riskcvar.report.ood import (
    ood_bars,
    ood_markdown,
    ood_section,
    ood_table,
    sweep_rows,
    with_deployed,
)

N = 12  # samples per held-out environment


def _rows(env: str, method: str, factor: dict[float, float] | float, rng, miscal: float = 0.0):
    """Metric rows of one method on env's ood samples: per sample the handcrafted score sum
    times ``factor`` (per alpha or one number), the reference sum 10, and a randomized implied
    alpha of alpha + ``miscal`` (at alpha 0.5 only)."""
    out = []
    base = np.random.default_rng(0).uniform(1.0, 3.0, N)  # the handcrafted score per sample
    for a in EVAL_ALPHAS:
        f = factor.get(a, 1.0) if isinstance(factor, dict) else factor
        noise = 1 + 0.01 * rng.standard_normal(N) if method != "handcrafted" else 1.0
        implied = a + (miscal if np.isclose(a, 0.5) else 0.0)
        out.append(pd.DataFrame({
            "method": method, "split": "ood", "env": env, "sample": np.arange(N), "alpha": a,
            "holdout": env, "run": f"holdout-{env}", "fz_num": base * f * noise,
            "fz_den": np.full(N, 10.0), "n_known": 100.0, "n_below": 100.0 * a,
            "n_below_rand": 100.0 * implied, "implied_alpha_rand": implied,
            "var_r2_num": 1.0, "var_r2_den": 2.0, "cvar_r2_num": 1.0, "cvar_r2_den": 2.0,
            "n_oracle": 50.0, "var_oracle_mae": 0.02 * f, "cvar_oracle_mae": 0.03 * f,
            "var_oracle_noise": 0.01, "cvar_oracle_noise": 0.015, "truth_above_cvar": 0.1,
        }))  # fmt: skip
    return pd.concat(out, ignore_index=True)


def _env(env: str, model: dict[float, float] | float, miscal: float = 0.0, deployed=None):
    parts = [_rows(env, m, f, np.random.default_rng(i), miscal if m != "handcrafted" else 0.0)
             for i, (m, f) in enumerate((("handcrafted", 1.0), ("model", model)))]  # fmt: skip
    if deployed is not None:
        parts.append(_rows(env, "deployed", deployed, np.random.default_rng(7)))
    return pd.concat(parts, ignore_index=True).assign(run_dir=f"/sweep/holdout-{env}")


def test_skills_intervals_and_bars():
    """AA: the model's score is 0.8 of the handcrafted one everywhere; BB: the same, but 1.2 at
    alpha 0.5, and its implied alpha is 0.08 off there."""
    rows = pd.concat([_env("AA", 0.8), _env("BB", {**dict.fromkeys(EVAL_ALPHAS, 0.8), 0.5: 1.2},
                                               miscal=0.08),
                      _rows("CC", "model", 0.8, np.random.default_rng(3)).assign(split="id")],
                     ignore_index=True)  # fmt: skip
    table = ood_table(rows, n_boot=200)
    assert set(table["env"]) == {"AA", "BB"}  # the id split is not in it
    assert (table["deployed_is"] == "model").all()
    assert len(table) == 2 * 10  # alphas 0.1 .. 0.9 and the pooled row, per env
    a = table[(table["env"] == "AA") & np.isclose(table["alpha"], 0.3)].iloc[0]
    part = rows[(rows["env"] == "AA") & np.isclose(rows["alpha"], 0.3)]
    for method in ("model", "handcrafted"):
        mine = part[part["method"] == method]
        want = 1 - mine["fz_num"].sum() / mine["fz_den"].sum()
        assert a[f"skill_{method}"] == pytest.approx(want)
    assert a["skill_deployed"] == a["skill_model"] and a["lo_model"] > 0
    assert a["var_err_model"] == pytest.approx(0.016) and a["var_noise"] == pytest.approx(0.01)
    b = table[(table["env"] == "BB") & np.isclose(table["alpha"], 0.5)].iloc[0]
    assert b["hi_deployed"] < 0 and b["calibration_model"] == pytest.approx(0.08)
    pooled = table[table["alpha"].isna()].set_index("env")
    assert (pooled["lo_deployed"] > 0).all()  # still better pooled over alpha
    assert pooled.loc["BB", "calibration_deployed"] == pytest.approx(0.08)
    assert pooled.loc["AA", "calibration_deployed"] == pytest.approx(0.0, abs=1e-12)
    bars = ood_bars(table)
    assert [b["passed"] for b in bars] == [False, True, False]
    assert "BB@0.5" in bars[0]["detail"] and "AA" not in bars[0]["detail"].split("below")[1]
    assert "2 of 2" in bars[1]["detail"]
    text = ood_markdown(table)
    assert "**FAIL** never worse" in text and "**PASS** better in most" in text
    assert text.count("| pooled") == 2 and "deployed (= model)" in text


def test_a_deployed_variant_is_what_the_bars_judge(tmp_path):
    """The model is worse at alpha 0.5 in BB, the deployed map (near the handcrafted one
    there) is not: the table shows both, the bars judge the deployed map; files written and
    read back through ``sweep_rows``."""
    bad = {**dict.fromkeys(EVAL_ALPHAS, 0.8), 0.5: 1.3}
    safe = {**dict.fromkeys(EVAL_ALPHAS, 0.85), 0.5: 0.99}
    rows = pd.concat([_env("AA", 0.8, deployed=0.85), _env("BB", bad, deployed=safe)])
    for run_dir, run in rows.groupby("run_dir"):
        folder = tmp_path / "sweep" / run_dir.rsplit("/", 1)[1]
        folder.mkdir(parents=True)
        run.drop(columns="run_dir").to_parquet(folder / "metrics.parquet")
    (tmp_path / "sweep" / "report").mkdir()  # a report's own metrics are not runs
    rows.iloc[:5].to_parquet(tmp_path / "sweep" / "report" / "metrics.parquet")
    read = sweep_rows(tmp_path / "sweep")
    assert len(read) == len(rows)
    written = ood_section(read, tmp_path / "out", n_boot=200)
    assert [p.name for p in written] == ["ood.parquet", "ood.md"]
    table = pd.read_parquet(tmp_path / "out" / "ood.parquet")
    assert (table["deployed_is"] == "deployed").all()
    b = table[(table["env"] == "BB") & np.isclose(table["alpha"], 0.5)].iloc[0]
    assert b["hi_model"] < 0 <= b["hi_deployed"]
    assert b["skill_deployed"] != b["skill_model"]
    assert all(bar["passed"] for bar in ood_bars(table))
    text = (tmp_path / "out" / "tables" / "ood.md").read_text()
    assert "model - hand [5 %, 95 %]" in text and "deployed - hand [5 %, 95 %]" in text
    assert text.count("**PASS**") == 3
    assert ood_section(read.assign(split="id"), tmp_path / "none") == []
    with pytest.raises(FileNotFoundError):
        sweep_rows(tmp_path / "out")


def test_the_sweep_report_writes_the_ood_table(tmp_path, monkeypatch):
    """``riskcvar-report SWEEP`` on leave-one-environment-out runs writes ``tables/ood.md``
    (the docs' ``sweep-ood`` block) and ``ood.parquet`` (figures and summary stubbed out)."""
    import riskcvar.report.runs as runs
    from riskcvar.commands.report import main as report_main

    monkeypatch.setattr(runs, "render", lambda rows, out: [])
    monkeypatch.setattr(runs, "summary_markdown", lambda rows: "# stub\n")
    rows = pd.concat([_env("AA", 0.8), _env("BB", 0.9)])
    rows = rows.assign(loss_name="cvar_mean", model_name="m", seed=0)
    for run_dir, run in rows.groupby("run_dir"):
        folder = tmp_path / "sweep" / run_dir.rsplit("/", 1)[1]
        folder.mkdir(parents=True)
        run.drop(columns="run_dir").to_parquet(folder / "metrics.parquet")
    assert report_main([str(tmp_path / "sweep"), "--out", str(tmp_path / "report")]) == 0
    text = (tmp_path / "report" / "tables" / "ood.md").read_text()
    assert "held-out environments" in text and text.count("**PASS**") == 3
    assert set(pd.read_parquet(tmp_path / "report" / "ood.parquet")["env"]) == {"AA", "BB"}


def test_the_fallback_studys_rows_join_the_runs_as_the_deployed_map(tmp_path):
    """``with_deployed``: the study's rows (its own reference score, its own path to the run)
    join each run on the run folder's name and take the run's handcrafted reference score, so
    the deployed map is paired with the job's handcrafted map sample by sample."""
    job = pd.concat([_env("AA", 0.8), _env("BB", 0.9)])
    assert with_deployed(job, tmp_path / "none.parquet") is job
    study = _env("BB", 0.7, deployed=0.75)
    study = study[study["method"] == "deployed"].assign(
        run_dir="elsewhere/holdout-BB", fz_den=123.0, fz_num=lambda d: d["fz_num"] * 12.3
    )
    study.to_parquet(tmp_path / "d.parquet")
    rows = with_deployed(job, tmp_path / "d.parquet")
    dep = rows[rows["method"] == "deployed"]
    assert len(dep) == len(study) and set(dep["run_dir"]) == {"/sweep/holdout-BB"}
    assert (dep["fz_den"] == 10.0).all()  # the job's reference, not the study's 123
    table = ood_table(rows).set_index(["env", "alpha"])
    assert table.loc[("BB", 0.5), "deployed_is"] == "deployed"
    assert table.loc[("AA", 0.5), "deployed_is"] == "model"
