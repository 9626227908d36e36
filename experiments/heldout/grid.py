"""Per cached sample (every run, splits test_ood / test_id / val) and shrink factor lam:
VaR = hand + lam (model - hand), same for CVaR (projected onto [0, 1], CVaR >= VaR: a no-op
for lam <= 1), its FZ score summed over draws and cells and its randomized below-VaR count,
per alpha (EVAL_ALPHAS), in total and per cell type (sigma=0 / dominant component)
-> WORK/grid.pkl

    python -m experiments.heldout grid outputs/heldout
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from riskcvar.evaluate import TIE_TOLERANCE
from riskcvar.metrics import randomized_below
from riskcvar.risk import fz_score

from .common import ALPHAS, ENVS, TYPES, cell_type, load, write_pickle

LAMS = np.round(np.r_[np.arange(0, 1.0001, 0.05), np.arange(1.1, 2.0001, 0.1)], 2)


def sample_grid(s: dict, run: str) -> dict:
    """The grid entry of the cached sample ``s`` of run ``run``: ``fz`` and ``below`` (L, A, T)
    and ``n``, the known draws per cell type (T,)."""
    lab = s["labels"].astype(np.float64)
    known = np.isfinite(lab)
    r = np.where(known, lab, 0.0)[:, None]
    kn = known[:, None]
    t = cell_type(s)
    nt = len(TYPES)
    vm, cm, vh, ch = (s[k].astype(np.float64) for k in ("var", "cvar", "hvar", "hcvar"))
    fz = np.zeros((len(LAMS), len(ALPHAS), nt))
    below = np.zeros_like(fz)
    for i, lam in enumerate(LAMS):
        v = np.clip(vh + lam * (vm - vh), 0, 1)
        c = np.maximum(np.clip(ch + lam * (cm - ch), 0, 1), v)
        sc = np.where(kn, fz_score(r, v[None], c[None], ALPHAS[None, :, None]), 0.0).sum(0)
        b = np.where(kn, randomized_below(r, v[None], ALPHAS, TIE_TOLERANCE, 1), 0.0).sum(0)
        for j in range(nt):
            sel = t == j
            fz[i, :, j] = sc[:, sel].sum(1)
            below[i, :, j] = b[:, sel].sum(1)
    n = np.array([known[:, t == j].sum() for j in range(nt)], float)
    return {
        "run": run, "split": s["split"], "env": s["env"], "sample": s["row"],
        "relative": s["relative"], "fz": fz, "below": below, "n": n,
    }  # fmt: skip


def build(work: Path) -> None:
    out = []
    t0 = time.time()
    for env in ENVS:
        for s in load(work, env)["samples"]:
            out.append(sample_grid(s, env))
        print(env, f"{time.time() - t0:.0f}s", flush=True)
    write_pickle(Path(work) / "grid.pkl", {"lams": LAMS, "types": TYPES, "samples": out})
