"""A robot's bag -> dataset samples in the simulator's format (``riskcvar-import-bag``).

    riskcvar-import-bag run.bag data/myrobot --cloud-topic /points --odom-topic /odom
    riskcvar-import-bag run_ros2/ data/myrobot --label-draws 8 --period 2 --mapping model.ckpt

One sample per scan window (``BagConfig``: ``history_s`` of scans, every ``scan_stride``-th,
aggregated with the odometry), one window every ``period_s`` seconds from the first full one,
written with ``riskcvar.data.store`` exactly as ``riskcvar.data.generate`` writes simulated
samples (the arrays, dtypes and shapes of ``riskcvar.data.writer.SAMPLE_ARRAYS``, a
checksummed manifest, a ``dataset.yaml`` with the mapping, cost and label settings), so
``Dataset`` and the training DataModule read it: ``riskcvar-train data=bag
data.root=data/myrobot`` (conf/data/bag.yaml: the default mapping's 160 x 160 grid,
nothing generated; its grid must be the import's). An interrupted import run again does only
what is missing.

Labels follow the paper: the handcrafted mean cost ``mu`` of the sample's own map is draw 0.
With ``label_draws`` K > 1, draws 1 .. K-1 repeat the mapping and cost with what the
simulator redraws and a log allows redrawing (``riskcvar.data.sample``): the scans'
odometry perturbed by the simulator's drift / jitter / slip model
(``riskcvar.sim.odometry.registration_errors``, ``odometry``) and the robot-ground
interaction drawn from ``labels.interaction`` (``interacting``).

What the draws mean on real data -- honestly less than in the simulator. There the input and
every draw are independent realisations around the true world; here the input *is* the one
recording, and the draws perturb it: they are centred on the recorded map, not on the truth,
their odometry spread is the model's (not the robot's, unless ``odometry`` is tuned to it),
and the sensor noise is the recorded one, never redrawn. The spread of R they give is a
model's guess of p(R | m); without draws (K = 1) the risk comes only from the variation of
mu across similar places, as in the paper. The truth is unknown: ``truth`` and
``truth_elevation`` are NaN (evaluation's truth columns come out NaN), ``pose`` is the
odometry pose, the same as ``believed_pose``.
"""

from __future__ import annotations

import itertools
import logging
import re
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import pandas as pd
from tqdm import tqdm

from riskcvar.config import to_dict
from riskcvar.cost import CostConfig, costmap
from riskcvar.data.sample import (
    COST_PARAMETERS,
    ROBOT_PARAMETERS,
    LabelConfig,
    label_draw,
    sample_arrays,
)
from riskcvar.data.store import append_journal, sample_path, write_manifest
from riskcvar.data.writer import open_dataset, write_entry
from riskcvar.io.rosbag import BagConfig, BagLog
from riskcvar.io.windows import ScanWindow
from riskcvar.mapping import MappingConfig, build_map
from riskcvar.sim.odometry import OdometryConfig, registration_errors

log = logging.getLogger("riskcvar.data")


@dataclass
class BagImportConfig:
    """How a bag becomes samples (module docstring); ``conf/deploy/import_bag.yaml``
    documents it (a file holds only what differs). ``environment``: the samples' environment
    name (the DataModule's holdout id); ``start_s``: the first window's end, seconds after the
    first scan (None: ``history_s``, the first full window)."""

    bag: BagConfig = field(default_factory=BagConfig)
    environment: str = "bag"
    period_s: float = 2.0
    start_s: float | None = None
    label_draws: int = 1
    seed: int = 0
    odometry: OdometryConfig = field(default_factory=OdometryConfig)
    labels: LabelConfig = field(default_factory=LabelConfig)

    def __post_init__(self) -> None:
        if not re.fullmatch(r"[A-Za-z0-9_.-]+", self.environment):
            raise ValueError(
                f"environment must be a plain name (letters, digits, _ . -), got "
                f"{self.environment!r}"
            )
        if self.period_s <= 0 or self.label_draws < 1:
            raise ValueError(f"need period_s > 0 and label_draws >= 1: {self}")


def nominal_interaction(cost: CostConfig) -> list[float]:
    """The interaction parameters of ``cost`` in the order of the ``interaction`` array."""
    return [getattr(cost.robot, k) for k in ROBOT_PARAMETERS] + [
        getattr(cost, k) for k in COST_PARAMETERS
    ]


def perturbed_poses(
    window: ScanWindow, distance: np.ndarray, cfg: OdometryConfig, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """One draw of odometry error on a window's scans: (sensor poses, robot pose), each
    ``M E M^-1 pose`` with E of ``registration_errors`` in the map frame M (as the simulator
    perturbs its true poses); ``distance`` is each scan's path length back from the newest."""
    M = window.map_frame
    to_map = np.linalg.inv(M)
    centres = np.einsum("ij,sjk->sik", to_map, window.sensor_poses)[:, :3, 3]
    E = registration_errors(distance, window.time - window.times, centres, cfg, rng)
    poses = M[None] @ E @ to_map[None] @ window.sensor_poses
    return poses, M @ E[0] @ to_map @ window.robot_pose  # scans are newest first: E[0] is now


def window_sample(
    window: ScanWindow,
    distance: np.ndarray,
    mapping: MappingConfig,
    cost: CostConfig,
    cfg: BagImportConfig,
    rng: np.random.Generator,
) -> dict[str, np.ndarray]:
    """The arrays of one window's sample (float32 / float64; ``riskcvar.data.writer.to_disk``
    makes them float16)."""
    cost = replace(cost, robot=replace(cost.robot, sensor_height=window.sensor_height))
    products = build_map(window.cloud(), mapping)
    base = costmap(products.elevation, products.obstacles, cost)
    k = cfg.label_draws
    labels = np.full((k, *mapping.grid.shape), np.nan, np.float32)
    params = np.tile(np.asarray(nominal_interaction(cost), np.float32), (k, 1))
    labels[0] = base.mu
    for i, draw_rng in enumerate(rng.spawn(k - 1), start=1):
        poses, robot = perturbed_poses(window, distance, cfg.odometry, draw_rng)
        cloud = window.cloud(poses, robot)  # draws nothing: the rng order is as before
        labels[i], params[i] = label_draw(cloud, mapping, cost, cfg.labels, draw_rng)
    unknown = np.full(mapping.grid.shape, np.nan, np.float32)
    return sample_arrays(
        products, base, labels, params, truth=unknown, truth_elevation=unknown,
        pose=window.robot_pose, believed_pose=window.robot_pose, map_frame=window.map_frame,
    )  # fmt: skip


def dataset_config(
    bag: Path, cfg: BagImportConfig, mapping: MappingConfig, cost: CostConfig, topics: dict
) -> dict:
    """What ``dataset.yaml`` records: the source, the import settings and, under the names the
    simulator's datasets use, the grid, mapping, cost, labels and label_draws."""
    return {
        "source": {"bag": str(bag), **topics},
        "import": to_dict(cfg),
        "grid": to_dict(mapping.grid),
        "mapping": to_dict(mapping),
        "cost": to_dict(cost),
        "labels": to_dict(cfg.labels),
        "label_draws": cfg.label_draws,
    }


def import_bag(
    bag: str | Path,
    root: str | Path,
    cfg: BagImportConfig | None = None,
    mapping: MappingConfig | None = None,
    cost: CostConfig | None = None,
    *,
    overwrite: bool = False,
    progress: bool = True,
) -> pd.DataFrame:
    """Import ``bag`` into the dataset at ``root`` (module docstring); returns its manifest."""
    cfg, mapping, cost = cfg or BagImportConfig(), mapping or MappingConfig(), cost or CostConfig()
    root = Path(root)
    with BagLog(bag, cfg.bag) as log_:
        topics = {"cloud_topic": log_.cloud_topic, "odom_topic": log_.odom_topic}
        config = dataset_config(Path(bag), cfg, mapping, cost, topics)
        done = open_dataset(root, config, overwrite)
        log_.window_level = logging.DEBUG  # one line per sample is too many; tqdm counts them
        start = cfg.bag.history_s if cfg.start_s is None else cfg.start_s
        ends = itertools.count(start, cfg.period_s)
        rows = []
        bar = tqdm(desc=f"importing {Path(bag).name}", unit="sample", disable=not progress)
        for index, window in enumerate(log_.windows(ends, strict=False)):
            rel = sample_path(cfg.environment, 0, index)
            if rel in done:
                rows.append(done[rel])
                bar.update()
                continue
            t = time.perf_counter()
            distance = log_.odometry.distance_at(window.time) - log_.odometry.distance_at(
                window.times
            )
            rng = np.random.default_rng([cfg.seed, index])
            arrays = window_sample(window, distance, mapping, cost, cfg, rng)
            ids = {"environment": cfg.environment, "sample": index, "world": 0,
                   "world_seed": -1, "time": window.relative_time}  # fmt: skip
            extra = {"bag_time": window.time, "scans": len(window.scans),
                     "points": window.points, "dropped": window.dropped}  # fmt: skip
            row = write_entry(root, rel, arrays, ids, t, extra)
            append_journal(root, row)
            rows.append(row)
            bar.update()
        bar.close()
    if not rows:
        raise ValueError(
            f"{bag}: no sample: the bag is shorter than its first window "
            f"({start} s after the first scan)"
        )
    manifest = write_manifest(root, rows)
    log.info(
        "wrote %d samples to %s (%s, K = %d label draws)",
        len(manifest),
        root,
        cfg.environment,
        cfg.label_draws,
    )
    return manifest
