"""The unfamiliar-terrain score's AUROC per held-out environment (``riskcvar.unfamiliar``).

    riskcvar-study unfamiliar logs/sweeps/ood [--out outputs/unfamiliar]

For every finished holdout run (``riskcvar.studies.sweep``), on the run's own
split: a Gaussian fitted on the run's training split, of the input-feature vectors (the score
``riskcvar.job`` stores) and, beside it, of the network's bottleneck vectors at alpha 0.5
(the score stored before); the AUROC of each for telling the held-out environment's samples
(its traverse and its held-out worlds) from the ID test samples (the random split's test and
the other families' held-out worlds: no model saw any of them). Writes ``summary.md`` and
``scores.parquet``.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pandas as pd
from omegaconf import OmegaConf
from tqdm import tqdm

from riskcvar.data.datamodule import SampleSet, split_rows
from riskcvar.data.store import Dataset
from riskcvar.deploy.predictor import load_checkpoint
from riskcvar.io.files import atomic_path, atomic_write_text
from riskcvar.models.bottleneck import has_bottleneck
from riskcvar.studies.sweep import sweep_runs
from riskcvar.unfamiliar import BOTTLENECK, FEATURE_KINDS, FeatureDensity, auroc, sample_vector

log = logging.getLogger("unfamiliar")


def run_scores(run: Path, env: str, root: Path) -> pd.DataFrame:
    """One row per sample: its role (``train``, ``held out``, ``ID test`` or ``other``: the
    validation split), environment and both scores."""
    cfg = OmegaConf.load(run / ".hydra" / "config.yaml")
    seed = int(OmegaConf.select(cfg, "seed", default=0))
    ckpt = load_checkpoint(run / "checkpoints" / "last.ckpt")
    data = Dataset(root, verify=False)
    man = data.manifest
    envs = man["environment"].to_numpy()
    held = man["heldout_world"].to_numpy(bool) if "heldout_world" in man else None
    splits = split_rows(envs, env, seed, heldout_world=held)
    role = np.full(len(envs), "other", dtype=object)
    role[splits["train"]] = "train"
    role[splits["test_id"]] = "ID test"
    role[splits.get("test_worlds", [])] = "ID test"
    role[envs == env] = "held out"
    kinds = [k for k in FEATURE_KINDS if k != BOTTLENECK or has_bottleneck(ckpt.net)]
    vectors = {kind: [] for kind in kinds}
    for sample in tqdm(SampleSet(data, np.arange(len(data))), desc=f"{env} held out",
                       leave=False):  # fmt: skip
        for kind in kinds:  # each sample read once for both scores
            vectors[kind].append(sample_vector(ckpt.net, sample, kind))
    out = {"holdout": env, "environment": envs, "role": role} | dict.fromkeys(FEATURE_KINDS, np.nan)
    for kind, x in vectors.items():
        x = np.stack(x)
        out[kind] = FeatureDensity.fit(x[splits["train"]], features=kind).score(x)
    return pd.DataFrame(out)


def study(sweep: Path, out: Path, threads: int = 1) -> str:
    """The AUROC per held-out environment of every finished holdout run of ``sweep``, into
    ``out``; returns the summary."""
    runs = sweep_runs(sweep, out, threads)
    scores = pd.concat([run_scores(*r) for r in runs], ignore_index=True)
    with atomic_path(out / "scores.parquet") as tmp:
        scores.to_parquet(tmp)
    table = []
    for env, g in scores.groupby("holdout"):
        ood, idt = g[g["role"] == "held out"], g[g["role"] == "ID test"]
        row = {"held out": env, "n held out": len(ood), "n ID test": len(idt)}
        for kind in FEATURE_KINDS:
            row[f"AUROC {kind}"] = auroc(ood[kind], idt[kind])
        row["median score held out / ID test"] = (
            f"{ood[FEATURE_KINDS[0]].median():.1f} / {idt[FEATURE_KINDS[0]].median():.1f}"
        )
        table.append(row)
    text = ("## Unfamiliar terrain: Mahalanobis score of the input features (and, beside it, of "
            f"the network's {BOTTLENECK})\n\n"
            + pd.DataFrame(table).to_markdown(index=False, floatfmt=".3f") + "\n")  # fmt: skip
    atomic_write_text(out / "summary.md", text)
    return text
