"""Check: the cached maps, scored here, give the job's fz_num and implied alpha (ood split).

python -m experiments.heldout check-cache logs/sweeps/ood outputs/heldout
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from .common import ENVS, load, metrics_rows, rows_of


def check(sweep: Path, work: Path) -> None:
    for env in ENVS:
        rec = load(work, env)
        mine = []
        for s in rec["samples"]:
            if s["split"] != "test_ood":
                continue
            mine.append(rows_of(s, "model", s["var"], s["cvar"], env))
            mine.append(rows_of(s, "handcrafted", s["hvar"], s["hcvar"], env))
        mine = pd.concat(mine)
        job = metrics_rows(sweep, env)
        j = job[job.split == "ood"].merge(
            mine, on=["method", "env", "sample", "alpha"], suffixes=("", "_me")
        )
        print(
            env,
            len(j),
            len(job[job.split == "ood"]),
            f"max rel fz_num diff {(np.abs(j.fz_num - j.fz_num_me) / j.fz_num).max():.2e}",
            f"max implied diff {np.abs(j.implied_alpha_rand - j.implied_alpha_rand_me).max():.2e}",
            f"max cvar err diff {np.abs(j.cvar_oracle_mae - j.cvar_oracle_mae_me).max():.2e}",
        )
