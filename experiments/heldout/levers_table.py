"""WORK/levers.md from ``levers``' WORK/lever_tables/: one row per lever, per held-out env
"pooled 5th pct / min over alpha of the 95th pct (alpha) / max calibration error", and the three
bars of issue 25 (riskcvar.report.ood.ood_bars on the lever's deployed map).

    python -m experiments.heldout table outputs/heldout
"""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from riskcvar.io.files import atomic_write_text
from riskcvar.report.ood import ood_bars

from .common import ENVS


def levers_table(tables_dir: Path) -> pd.DataFrame:
    """The table of every lever with a table for each of the six envs in ``tables_dir``."""
    tables = {}
    for p in sorted(Path(tables_dir).glob("*.parquet")):
        t = pd.read_parquet(p)
        tables.setdefault(t["lever"].iloc[0], []).append(t)
    rows = []
    for lever in sorted(tables):
        t = pd.concat(tables[lever], ignore_index=True)
        if t["env"].nunique() != len(ENVS):
            continue
        row = {"lever": lever}
        for env in ENVS:
            e = t[t["env"] == env]
            per, over = e[e["alpha"].notna()], e[e["alpha"].isna()].iloc[0]
            worst = per.loc[per["hi_deployed"].idxmin()]
            row[env] = (
                f"{over['lo_deployed']:+.4f} / {worst['hi_deployed']:+.4f} "
                f"({worst['alpha']:g}) / {over['calibration_deployed']:.3f}"
            )
        bars = ood_bars(t)
        for name, bar in zip(("never worse", "better in most", "calibrated"), bars, strict=True):
            row[name] = "PASS" if bar["passed"] else "FAIL"
        row["calibration: envs > 0.05"] = (
            ", ".join(
                r["env"]
                for _, r in t[t["alpha"].isna()].iterrows()
                if r["calibration_deployed"] > 0.05
            )
            or "none"
        )
        rows.append(row)
    return pd.DataFrame(rows)


def build(work: Path) -> str:
    work = Path(work)
    text = (
        "Levers without retraining on the six leave-one-environment-out runs of `make sweep`, "
        "each held-out environment's `ood` samples; "
        "`python -m experiments.heldout levers SWEEP WORK && "
        "python -m experiments.heldout table WORK`. "
        "Per env: pooled-over-alpha 5th percentile of (deployed - handcrafted) joint skill / "
        "the smallest 95th percentile over alpha 0.1..0.9 (at alpha) / the largest calibration "
        "error |randomized implied alpha - alpha|. Bars (issue 25): never worse = every 95th pct "
        ">= 0; better in most = pooled 5th pct > 0 in >= 4 of 6; calibrated = every max "
        "calibration error <= 0.05. Paired bootstrap: riskcvar.judge.skill_differences (400 "
        "resamples, seeded).\n\n"
        + levers_table(work / "lever_tables").to_markdown(index=False)
        + "\n"
    )
    atomic_write_text(work / "levers.md", text)
    print(text)
    return text
