"""The diagnostic behind the ablation: how well does a network reproduce the input
realisation's own handcrafted mean cost mu from its inputs?

mu is a deterministic function of the same cloud the ten BEV channels come from, so the error
of a network fitted to it (``loss=l1 module.label_source=mu``) is the floor of what those
inputs and that network allow -- missing information or missing fit -- before any label noise.
Train, then point this script at the runs:

    riskcvar-train loss=l1 module.label_source=mu hydra.run.dir=logs/diag/mu_lite
    python -m experiments.mu_floor logs/diag/*

It prints the pooled mean absolute error against mu on each test split (for the point head,
VaR = CVaR = the prediction, and the pinball loss at alpha 0.5 is half the absolute error).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import pandas as pd


def mu_error(run_dir: Path) -> dict[str, float]:
    """Pooled |prediction - mu| per test split of a ``label_source=mu`` run."""
    rows = pd.read_parquet(run_dir / "metrics.parquet")
    model = rows[(rows["method"] == "model") & np.isclose(rows["alpha"], 0.5)]
    g = model.groupby("split")
    return (2 * g["var_r2_num"].sum() / g["n_known"].sum()).to_dict()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("runs", nargs="+", type=Path)
    args = p.parse_args(argv)
    for run in args.runs:
        if (run / "metrics.parquet").is_file():
            errors = ", ".join(f"{s}: {v:.4f}" for s, v in mu_error(run).items())
            print(f"{run}: mean |prediction - mu| {errors}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
