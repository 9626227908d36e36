"""Plan on every method's costmap of a trained run's test samples and judge the plans by the
truth (``riskcvar-plan DIR`` over a run or sweep directory).

For each run below DIR (a directory with ``metrics.parquet`` and ``checkpoints/last.ckpt``) and
each of its test samples (the split and sample of every row of its ``metrics.parquet``): the
goals of the sample (``riskcvar.plan.goals``), then one plan per costmap to every goal --

* ``oracle``: the noise-free truth cost, on the cells the robot has seen or stands on
  (``PlanConfig.start_clearance``), with the same unknown policy as every other map: the
  oracle shows what the costmap's values cost, not what the sensor missed. Goals the oracle
  cannot reach are dropped: no map could honestly reach them;
* ``model``: the run's network's CVaR at each constant alpha (``PlanConfig.alphas``) and at the
  radial pattern (the L1 model's one prediction and the Gaussian NLL model's Gaussian CVaR
  alike);
* ``handcrafted``: the Gaussian CVaR of the pipeline's own mu, sigma at the same alphas --

each path scored by ``riskcvar.plan.score``. The rows go to ``<run>/planning.parquet`` (one
per run x sample x method x alpha x goal, with the path's cells); ``riskcvar.report.planning``
turns them into a table and figures.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from omegaconf import OmegaConf
from tqdm import tqdm

from riskcvar.alpha import radial_alpha
from riskcvar.data.store import Dataset, DatasetError
from riskcvar.deploy.predictor import Predictor, load_predictor
from riskcvar.grid import GridSpec
from riskcvar.io.files import atomic_path
from riskcvar.plan.config import PlanConfig
from riskcvar.plan.goals import select_goals, traverse_ahead
from riskcvar.plan.planner import path_length, plan, plan_costs
from riskcvar.plan.score import lethal_zone, score_path
from riskcvar.risk import gaussian_cvar

PLANNING = "planning.parquet"
CHECKPOINT = Path("checkpoints") / "last.ckpt"
#: run columns of metrics.parquet (``riskcvar.job.run_info``) copied to every row
RUN_KEYS = ("run", "model_name", "loss_name", "holdout", "seed")


def run_dirs(root: Path) -> list[Path]:
    """Trained and tested runs at or below ``root`` (not inside a ``report`` directory)."""
    root = Path(root)
    found = [p.parent for p in sorted(root.rglob("metrics.parquet"))
             if "report" not in p.relative_to(root).parts[:-1]]  # fmt: skip
    return [d for d in found if (d / CHECKPOINT).is_file()]


def dataset_root(run_dir: Path, override: str | Path | None = None) -> Path:
    """The dataset a run was trained and tested on: ``data.root`` of its Hydra config (a
    relative one is taken from the working directory), unless ``override``."""
    if override is not None:
        return Path(override)
    cfg_path = run_dir / ".hydra" / "config.yaml"
    if not cfg_path.is_file():
        raise FileNotFoundError(f"{run_dir}: no .hydra/config.yaml to find its dataset: pass "
                                "--data-root")  # fmt: skip
    root = OmegaConf.select(OmegaConf.load(cfg_path), "data.root")
    if root is None:
        raise DatasetError(f"{cfg_path}: no data.root: pass --data-root")
    return Path(str(root))


def alpha_images(shape: tuple[int, int], cfg: PlanConfig) -> Iterator[tuple[str, float, Any]]:
    """(pattern, alpha, (H, W) float32 alpha image): the constant alphas, then the radial one
    (alpha NaN)."""
    for a in cfg.alphas:
        yield "constant", float(a), np.full(shape, a, np.float32)
    if cfg.radial:
        yield "radial", float("nan"), radial_alpha(1, *shape)[0, 0].numpy()


def costmaps(
    arrays: dict[str, np.ndarray], predictor: Predictor, cfg: PlanConfig
) -> Iterator[tuple[dict[str, Any], np.ndarray]]:
    """(key columns, CVaR map) of the model and of the handcrafted baseline at every alpha."""
    known = np.asarray(arrays["known"], bool)
    features = np.asarray(arrays["features"], np.float32)
    voxels = np.asarray(arrays["voxels"], np.float32) if "voxels" in arrays else None
    mu = np.asarray(arrays["mu"], np.float32)
    sigma = np.asarray(arrays["sigma"], np.float32)
    handcrafted: tuple[np.ndarray, ...] = (mu, sigma)
    if "components" in arrays:  # for a model that reads them (its sample stores them)
        handcrafted += (np.asarray(arrays["components"], np.float32),)
    for pattern, a, image in alpha_images(known.shape, cfg):
        key = {"pattern": pattern, "alpha": a}
        _, cvar = predictor.var_cvar(features, known, image, voxels, handcrafted)
        yield {"method": "model", **key}, cvar
        yield {"method": "handcrafted", **key}, gaussian_cvar(mu, sigma, image)


def plan_sample(
    arrays: dict[str, np.ndarray],
    ahead: np.ndarray,
    grid: GridSpec,
    cfg: PlanConfig,
    maps: Iterator[tuple[dict[str, Any], np.ndarray]],
) -> list[dict[str, Any]]:
    """Rows of one sample: its goals, the oracle's plans, and every map's plans to the goals
    the oracle reaches, scored on the sample's truth and label draws."""
    truth = np.asarray(arrays["truth"], np.float32)
    if not np.isfinite(truth).all():
        raise DatasetError("the sample has no truth map (a recorded robot log?): planning is "
                           "judged by the truth, which only the simulator has")  # fmt: skip
    known = np.asarray(arrays["known"], bool)
    draws = np.asarray(arrays["labels"], np.float32)
    zone = lethal_zone(truth, cfg, grid.resolution)
    goals = select_goals(ahead, known & ~zone, grid, cfg)
    r, c, _ = grid.cell_of(np.zeros((1, 2)))
    start = (int(r[0]), int(c[0]))
    cx, cy = grid.centres()
    stands = ~known & (np.hypot(cx, cy) <= cfg.start_clearance)  # unseen, under the robot
    seen = known | stands

    def costs(cost: np.ndarray) -> np.ndarray:
        return plan_costs(np.where(stands, 0.0, cost), seen, cfg, grid.resolution)

    oracle = plan(plan_costs(truth, seen, cfg, grid.resolution), start, [g.cell for g in goals])
    kept = [(g, p) for g, p in zip(goals, oracle, strict=True) if p is not None]
    if not kept:
        return []
    goals = [g for g, _ in kept]
    oracle_length = [path_length(p, grid.resolution) for _, p in kept]
    rows: list[dict[str, Any]] = []

    def add(key: dict[str, Any], paths: list[np.ndarray | None]) -> None:
        for i, (goal, path) in enumerate(zip(goals, paths, strict=True)):
            row = {**key, "goal": i, "kind": goal.kind, "goal_row": goal.row,
                   "goal_col": goal.col, "goal_distance": goal.distance,
                   "oracle_length": oracle_length[i], "reached": path is not None}  # fmt: skip
            if path is not None:
                s = score_path(path, zone, truth, draws, cfg, grid.resolution)
                row.update(s, rel_length=s["length"] / max(oracle_length[i], 1e-9),
                           path_rows=path[:, 0].astype(np.int16).tolist(),
                           path_cols=path[:, 1].astype(np.int16).tolist())  # fmt: skip
            rows.append(row)

    add({"method": "oracle", "pattern": "truth", "alpha": float("nan")}, [p for _, p in kept])
    cells = [g.cell for g in goals]
    for key, cost in maps:
        add(key, plan(costs(cost), start, cells))
    return rows


def plan_run(
    run_dir: str | Path,
    cfg: PlanConfig | None = None,
    data_root: str | Path | None = None,
    progress: bool = True,
) -> pd.DataFrame:
    """Plan on every test sample of one run; writes and returns ``<run_dir>/planning.parquet``."""
    cfg = cfg or PlanConfig()
    run_dir = Path(run_dir)
    metrics = pd.read_parquet(run_dir / "metrics.parquet")
    info = {k: metrics[k].iloc[0] if k in metrics and len(metrics) else None for k in RUN_KEYS}
    tests = metrics[["split", "env", "sample"]].drop_duplicates()
    tests = tests.sort_values(["split", "sample"]).reset_index(drop=True)
    root = dataset_root(run_dir, data_root)
    data = Dataset(root, verify=False)
    grid = GridSpec(**data.config["grid"]) if "grid" in data.config else None
    predictor = load_predictor(run_dir / CHECKPOINT)
    grid = grid or predictor.mapping.grid
    if predictor.mapping.grid != grid:
        raise DatasetError(f"{run_dir}: the model's grid {predictor.mapping.grid} is not the "
                           f"dataset's {grid} ({root})")  # fmt: skip
    meta = {**info, "run_dir": str(run_dir), "data_root": str(root)}
    rows: list[dict[str, Any]] = []
    bar = tqdm(tests.itertuples(index=False), total=len(tests), disable=not progress,
               desc=f"planning {run_dir.name}", leave=False)  # fmt: skip
    for t in bar:
        if int(t.sample) >= len(data):
            raise DatasetError(f"{run_dir}: test sample {t.sample} is not in {root} "
                               f"({len(data)} samples): the wrong dataset?")  # fmt: skip
        arrays = data[int(t.sample)]
        ahead = traverse_ahead(data.manifest, int(t.sample), arrays["map_frame"])
        found = plan_sample(arrays, ahead, grid, cfg, costmaps(arrays, predictor, cfg))
        rows += [{**meta, "split": t.split, "env": t.env, "sample": int(t.sample), **r}
                 for r in found]  # fmt: skip
    out = pd.DataFrame(rows)
    out.attrs["config"] = json.dumps(dataclasses.asdict(cfg))
    with atomic_path(run_dir / PLANNING) as tmp:
        out.to_parquet(tmp, index=False)
    return out
