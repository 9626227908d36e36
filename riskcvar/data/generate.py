"""Generate a dataset (``riskcvar-generate data=small``, or ``data=paper``, ``data=tiny``; any
key can be overridden, e.g. ``data.workers=1 data.root=/tmp/d``) from its ``DataConfig``
(``riskcvar.data.config``).

Each environment's samples come from ``ceil(n / samples_per_world)`` worlds (world seed
``1000 * seed + w``), one sample every ``sim.sample_period_s`` of the robot's traverse.
``heldout_worlds`` adds, per environment, samples from worlds no training sample sees (world
index ``HELDOUT_WORLD_BASE + w``): the held-out-worlds ID test, with their own number of label
draws (many, so that the per-cell empirical risk the oracle errors use is sharp). Work
runs over ``workers`` processes, each building the worlds it needs from their seeds; samples
are written atomically and journaled, so an interrupted run started again does only what is
missing. The dataset's full config goes to ``dataset.yaml``: training and deployment read the
mapping and cost settings from there.
"""

from __future__ import annotations

import math
import multiprocessing as mp
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from tqdm import tqdm

from riskcvar.config import to_dict
from riskcvar.data.config import HELDOUT_WORLD_BASE, DataConfig, data_config
from riskcvar.data.sample import Timer, make_sample
from riskcvar.data.store import (
    DatasetError,
    append_journal,
    completed,
    sample_path,
    write_manifest,
)
from riskcvar.data.writer import open_dataset, write_entry
from riskcvar.sim.environments import ENVIRONMENTS, make_world
from riskcvar.sim.recording import sensor_groups
from riskcvar.sim.sensors import Scene
from riskcvar.sim.trajectory import Trajectory

#: Keys that do not change what is generated (a resume may change them).
RUNTIME_KEYS = ("root", "workers", "overwrite")


@dataclass(frozen=True)
class Task:
    """One sample: environment, world index and seed, index within the world and overall,
    whether its world is a held-out one, and its number of label draws."""

    env: str
    world: int
    world_seed: int
    local: int
    sample: int
    heldout_world: bool = False
    label_draws: int = 8


def tasks(cfg: DataConfig) -> list[Task]:
    """Every sample of the dataset, grouped by world (so a worker reuses the world it built):
    the training worlds' samples, then each environment's held-out worlds'."""
    out = []
    held = cfg.heldout_worlds
    for env, n in cfg.environments.items():
        for w in range(math.ceil(n / cfg.samples_per_world)):
            for j in range(min(cfg.samples_per_world, n - w * cfg.samples_per_world)):
                out.append(Task(env, w, 1000 * cfg.seed + w, j, w * cfg.samples_per_world + j,
                                label_draws=cfg.label_draws))  # fmt: skip
        for w in range(held.worlds):
            world = HELDOUT_WORLD_BASE + w
            for j in range(held.samples_per_world):
                out.append(Task(env, world, 1000 * cfg.seed + world, j,
                                n + w * held.samples_per_world + j, True,
                                held.label_draws or cfg.label_draws))  # fmt: skip
    return out


def sample_time(cfg: DataConfig, local: int) -> float:
    """When (s into the traverse) the ``local``-th sample of a world is taken."""
    return cfg.sim.history_s + 1.0 + local * cfg.sim.sample_period_s


@dataclass
class WorldContext:
    """A built world, its ray-casting scene, the robot's traverse of it, its sensors."""

    world: Any
    scene: Scene
    trajectory: Trajectory
    groups: list

    @classmethod
    def build(
        cls, cfg: DataConfig, env: str, world_seed: int, nthreads: int = 1, heldout: bool = False
    ) -> WorldContext:
        world = make_world(env, world_seed)
        n = cfg.heldout_worlds.samples_per_world if heldout else cfg.samples_per_world
        duration = sample_time(cfg, n) + 5.0
        traj = Trajectory(world, duration, cfg.sim.trajectory, seed=world_seed)
        return cls(world, Scene(world, nthreads), traj, sensor_groups(cfg.sim))


def sample_rng(cfg: DataConfig, task: Task) -> np.random.Generator:
    """The sample's own random stream: independent of worker scheduling and of other samples."""
    env_id = list(ENVIRONMENTS).index(task.env)
    return np.random.default_rng([cfg.seed, env_id, task.world, task.local])


def build_sample(
    cfg: DataConfig, ctx: WorldContext, task: Task, timer: Timer | None = None, **kw: Any
) -> dict[str, np.ndarray]:
    """The arrays of one task's sample (float32; see ``riskcvar.data.writer.to_disk``)."""
    return make_sample(
        ctx.world, ctx.scene, ctx.trajectory, ctx.groups, sample_time(cfg, task.local), cfg.sim,
        cfg.mapping, cfg.cost, cfg.labels, task.label_draws, sample_rng(cfg, task), timer, **kw,
    )  # fmt: skip


_CACHE: dict[str, Any] = {}


def _worker_init(cfg_dict: dict) -> None:
    _CACHE.clear()
    _CACHE["cfg"] = data_config(cfg_dict)


def run_task(task: Task, cfg: DataConfig | None = None) -> dict[str, Any]:
    """Make, write (atomically) and describe one sample; a worker keeps its last world."""
    cfg = cfg or _CACHE["cfg"]
    key = (task.env, task.world_seed)
    if _CACHE.get("key") != key:
        _CACHE["ctx"] = WorldContext.build(cfg, task.env, task.world_seed,
                                           heldout=task.heldout_world)  # fmt: skip
        _CACHE["key"] = key
    t = time.perf_counter()
    arrays = build_sample(cfg, _CACHE["ctx"], task)
    ids = {"environment": task.env, "sample": task.sample, "world": task.world,
           "world_seed": task.world_seed, "heldout_world": task.heldout_world,
           "time": sample_time(cfg, task.local)}  # fmt: skip
    return write_entry(cfg.root, sample_path(task.env, task.world, task.local), arrays, ids, t)


def generate(
    cfg: DataConfig | Any, progress: bool = True, limit: int | None = None
) -> pd.DataFrame:
    """Generate (or finish) the dataset ``cfg`` describes; returns its manifest. ``limit``
    stops after that many new samples (to test resuming)."""
    cfg = data_config(cfg)
    root = Path(cfg.root)
    done = open_dataset(root, to_dict(cfg), cfg.overwrite, RUNTIME_KEYS)
    wanted = tasks(cfg)
    todo = [t for t in wanted if sample_path(t.env, t.world, t.local) not in done]
    if limit is not None:
        todo = todo[:limit]
    bar = tqdm(total=len(wanted), initial=len(wanted) - len(todo), disable=not progress,
               desc=f"generating {root}", unit="sample", dynamic_ncols=True)  # fmt: skip
    if cfg.workers == 1 or len(todo) <= 1:
        _worker_init(to_dict(cfg))
        for t in todo:
            append_journal(root, run_task(t))
            bar.update()
    else:
        chunk = max(1, min(8, len(todo) // (4 * cfg.workers)))
        with mp.get_context().Pool(cfg.workers, _worker_init, (to_dict(cfg),)) as pool:
            for row in pool.imap_unordered(run_task, todo, chunksize=chunk):
                append_journal(root, row)
                bar.update()
    bar.close()
    files = {sample_path(t.env, t.world, t.local) for t in wanted}
    rows = [r for f, r in completed(root, verify=False).items() if f in files]
    if len(rows) < len(wanted) and limit is None:
        raise DatasetError(f"{root}: {len(wanted) - len(rows)} samples are missing after the run")
    return write_manifest(root, rows)


def per_environment(manifest: pd.DataFrame) -> pd.DataFrame:
    """Samples (training worlds, held-out worlds), mean handcrafted cost, label spread share
    and seconds per sample, per environment."""
    held = manifest["heldout_world"].astype(bool) if "heldout_world" in manifest else False
    g = manifest.assign(_held=held).groupby("environment", sort=False)
    out = pd.DataFrame({
        "samples": g.size() - g["_held"].sum(),
        "heldout_world_samples": g["_held"].sum(),
        "mean_cost": g["mu_mean"].mean(),
        "label_spread_gt_0.05": g["label_spread"].mean(),
        "known": g["known"].mean(),
        "seconds_per_sample": g["seconds"].mean(),
    })  # fmt: skip
    order = [e for e in ENVIRONMENTS if e in out.index]
    return out.loc[order]
