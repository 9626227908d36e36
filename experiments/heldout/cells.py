"""Per cell and alpha (0.1 .. 0.9) of every cached ood and ID-test sample: the FZ score of model
minus handcrafted summed over the draws (dS), randomized below-VaR counts of both, the maps and
the K-draw oracle VaR / CVaR, and the cell's descriptors -> WORK/cells.parquet

    python -m experiments.heldout cells outputs/heldout
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from riskcvar.channels import HANDCRAFTED_COMPONENTS
from riskcvar.evaluate import TIE_TOLERANCE, empirical_risk
from riskcvar.metrics import randomized_below
from riskcvar.risk import fz_score

from .common import ALPHAS, BAR, ENVS, load, write_parquet


def sample_cells(s: dict, env: str) -> list[pd.DataFrame]:
    """One frame per bar alpha of the cached sample ``s`` of run ``env``."""
    frames = []
    lab = s["labels"].astype(np.float64)  # (K, P)
    known = np.isfinite(lab)
    r = np.where(known, lab, 0.0)[:, None]  # (K, 1, P)
    kn = known[:, None]
    p = lab.shape[1]
    out = {}
    for name, v, c in (("m", s["var"], s["cvar"]), ("h", s["hvar"], s["hcvar"])):
        v, c = v.astype(np.float64), c.astype(np.float64)
        sc = np.where(kn, fz_score(r, v[None], c[None], ALPHAS[None, :, None]), 0.0).sum(0)
        below = np.where(kn, randomized_below(r, v[None], ALPHAS, TIE_TOLERANCE, 1), 0.0).sum(0)
        out[name] = (v, c, sc, below)
    allk = known.all(0)
    vo = np.full((len(ALPHAS), p), np.nan)
    co = np.full((len(ALPHAS), p), np.nan)
    if allk.any() and lab.shape[0] > 1:
        vo[:, allk], co[:, allk] = empirical_risk(lab[:, allk], ALPHAS)
    comp = s["components"]
    dom = np.where(comp.max(0) > 0.01, comp.argmax(0), -1)
    n = known.sum(0)
    for j in np.flatnonzero(BAR):
        frames.append(pd.DataFrame({
            "holdout": env, "split": "ood" if s["split"] == "test_ood" else "id",
            "env": s["env"], "sample": s["row"], "cell": np.arange(p, dtype=np.int32),
            "alpha": np.float32(ALPHAS[j]),
            "mu": s["mu"], "sigma": s["sigma"], "dominant": dom.astype(np.int8),
            "distance": s["features"][8], "neighbours": s["neighbours"],
            "relative": np.float32(s["relative"]), "n_draws": n.astype(np.int8),
            "dS": (out["m"][2][j] - out["h"][2][j]).astype(np.float32),
            "Sh": out["h"][2][j].astype(np.float32),
            "below_m": out["m"][3][j].astype(np.float32),
            "below_h": out["h"][3][j].astype(np.float32),
            "Vm": out["m"][0][j].astype(np.float32), "Vh": out["h"][0][j].astype(np.float32),
            "Cm": out["m"][1][j].astype(np.float32), "Ch": out["h"][1][j].astype(np.float32),
            "Vo": vo[j].astype(np.float32), "Co": co[j].astype(np.float32),
            **{c: comp[i] for i, c in enumerate(HANDCRAFTED_COMPONENTS)},
        }))  # fmt: skip
    return frames


def build(work: Path) -> None:
    frames = []
    for env in ENVS:
        rec = load(work, env)
        for s in rec["samples"]:
            if s["split"] not in ("test_ood", "test_id"):
                continue
            frames.extend(sample_cells(s, env))
        print(env, flush=True)
    cells = pd.concat(frames, ignore_index=True)
    write_parquet(Path(work) / "cells.parquet", cells)
    print(cells.shape)
