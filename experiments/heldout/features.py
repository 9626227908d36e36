"""The inputs of every known cell of each environment's held-out samples (the 9 BEV channels
but the known mask, the 5 components, mu, sigma) -> WORK/features_by_env.npz, and every cached
sample's unfamiliar relative score -> WORK/relative.parquet (both read by ``diag``; the first
by ``levers`` too).

    python -m experiments.heldout features outputs/heldout
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from riskcvar.io.files import atomic_path

from .common import ENVS, load, write_parquet


def build(work: Path) -> None:
    work = Path(work)
    X, rel = {}, []
    for env in ENVS:
        rec = load(work, env)
        parts = []
        for s in rec["samples"]:
            if s["split"] == "test_ood":
                parts.append(
                    np.vstack(
                        [s["features"][:9], s["components"], s["mu"][None], s["sigma"][None]]
                    ).T
                )
            rel.append(
                {"run": env, "split": s["split"], "env": s["env"], "relative": s["relative"]}
            )
        X[env] = np.concatenate(parts).astype(np.float64)
        print(env, X[env].shape)
    with atomic_path(work / "features_by_env.npz") as tmp:
        np.savez_compressed(tmp, **X)
    write_parquet(work / "relative.parquet", pd.DataFrame(rel))
