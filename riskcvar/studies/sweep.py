"""What the sweep studies share: the finished leave-one-environment-out runs of a sweep
directory and the alphas the bars are read at."""

from __future__ import annotations

import logging
from pathlib import Path

import torch
from omegaconf import OmegaConf

from riskcvar.alpha import EVAL_ALPHAS

log = logging.getLogger("riskcvar.studies")
#: The alphas the acceptance bars are read at (0.1 .. 0.9).
BAR_ALPHAS = tuple(a for a in EVAL_ALPHAS if 0.1 - 1e-9 <= a <= 0.9 + 1e-9)


def finished_runs(sweep: Path) -> list[tuple[Path, str, Path]]:
    """(run dir, held-out environment, dataset root) of every finished holdout run."""
    runs = []
    for cfg_path in sorted(sweep.rglob(".hydra/config.yaml")):
        run = cfg_path.parent.parent
        cfg = OmegaConf.load(cfg_path)
        holdout = OmegaConf.select(cfg, "data.holdout")
        if not holdout:
            continue
        if not (run / "metrics.parquet").is_file() or not (run / "checkpoints/last.ckpt").is_file():
            log.warning("%s: not finished (no metrics.parquet / last.ckpt), skipped", run)
            continue
        runs.append((run, str(holdout), Path(OmegaConf.select(cfg, "data.root"))))
    return runs


def sweep_runs(sweep: Path, out: Path, threads: int = 1) -> list[tuple[Path, str, Path]]:
    """The studies' common start: ``threads`` torch threads, the sweep's finished holdout runs
    (an error without any) and ``out`` made."""
    torch.set_num_threads(threads)
    runs = finished_runs(Path(sweep))
    if not runs:
        raise FileNotFoundError(f"no finished holdout run under {sweep}")
    Path(out).mkdir(parents=True, exist_ok=True)
    return runs
