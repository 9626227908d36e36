"""Shared helpers of the held-out study: load the cache (``cache``), score maps exactly as the
job does (``riskcvar.evaluate.sample_metrics``), join the job's per-sample fz_den, and write
the study's files atomically."""

from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np
import pandas as pd

from riskcvar.alpha import EVAL_ALPHAS
from riskcvar.evaluate import RiskReference, oracle_risk, sample_metrics
from riskcvar.io.files import atomic_path
from riskcvar.studies.sweep import finished_runs

WORK = Path("outputs/heldout")
ENVS = ("SA", "SO", "LM", "LC", "TA", "TB")
ALPHAS = np.asarray(EVAL_ALPHAS)
BAR = (ALPHAS >= 0.1 - 1e-9) & (ALPHAS <= 0.9 + 1e-9)
DUMMY = RiskReference(tuple(EVAL_ALPHAS), (0.0,) * len(EVAL_ALPHAS), (0.0,) * len(EVAL_ALPHAS))
SPLIT_NAME = {"test_ood": "ood", "test_id": "id", "val": "val"}
TYPES = ("sigma=0", "none", "slope", "step", "roughness", "negative", "collision")


def cache_dir(work: Path) -> Path:
    return Path(work) / "cache"


def load(work: Path, env: str) -> dict:
    with open(cache_dir(work) / f"{env}.pkl", "rb") as f:
        return pickle.load(f)


def run_dirs(sweep: Path) -> dict[str, Path]:
    return {env: run for run, env, _ in finished_runs(Path(sweep))}


def metrics_rows(sweep: Path, env: str) -> pd.DataFrame:
    return pd.read_parquet(run_dirs(sweep)[env] / "metrics.parquet")


def cell_type(s: dict) -> np.ndarray:
    """Index into ``TYPES`` per known cell: sigma = 0, else the dominant component (``none``:
    every component cost <= 0.01)."""
    comp = s["components"]
    dom = np.where(comp.max(0) > 0.01, comp.argmax(0) + 2, 1)
    return np.where(s["sigma"] <= 1e-6, 0, dom)


def write_pickle(path: Path, obj: object) -> None:
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        pickle.dump(obj, f)


def write_parquet(path: Path, df: pd.DataFrame) -> None:
    with atomic_path(path) as tmp:
        df.to_parquet(tmp)


_ORACLES = {}


def score(s, var, cvar, key=None):
    """sample_metrics of (var, cvar) (A, P) on a cached sample (fz_den, R2s meaningless: dummy
    reference; fz_num, implied alpha and oracle errors as the job's)."""
    labels = s["labels"][:, None]
    mask = np.ones((1, labels.shape[-1]), np.float32)
    k = key or (s["env"], s["split"], s["row"])
    if k not in _ORACLES:
        _ORACLES[k] = oracle_risk(labels, mask, ALPHAS)
    truth = None if s["truth"] is None else s["truth"][None]
    return sample_metrics(
        labels, mask, var[:, None], cvar[:, None], ALPHAS, DUMMY, truth, oracle=_ORACLES[k]
    )


KEEP = [
    "n_known", "n_below", "n_below_rand", "implied_alpha_rand", "fz_num",
    "n_oracle", "var_oracle_mae", "cvar_oracle_mae", "var_oracle_noise", "cvar_oracle_noise",
    "truth_above_cvar", "var_r2_num", "var_r2_den", "cvar_r2_num", "cvar_r2_den",
]  # fmt: skip


def rows_of(s, method, var, cvar, holdout):
    m = score(s, var, cvar)
    return pd.DataFrame(
        {
            "method": method, "split": SPLIT_NAME[s["split"]], "env": s["env"],
            "sample": s["row"], "alpha": ALPHAS, "holdout": holdout,
            **{k: m[k] for k in KEEP},
        }
    )  # fmt: skip


def with_den(sweep, rows, holdout):
    """The job's per-sample fz_den (depends on labels and the training reference only) joined
    onto rows of the ood / id split of run ``holdout`` of the sweep ``sweep``."""
    job = metrics_rows(sweep, holdout)
    job = job[job["method"] == "handcrafted"][["split", "env", "sample", "alpha", "fz_den"]]
    job = job.assign(alpha=job["alpha"].round(4))
    out = rows.assign(alpha=rows["alpha"].round(4)).merge(
        job, on=["split", "env", "sample", "alpha"], how="left"
    )
    return out
