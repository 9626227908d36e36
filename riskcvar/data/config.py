"""What a dataset is: ``DataConfig`` (written to its ``dataset.yaml``) and the held-out worlds
it holds, checked when built. A light module: the schemas (``riskcvar.conf_schemas``) and the
DataModule read it without loading the generator."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

from omegaconf import DictConfig, OmegaConf

from riskcvar.config import to_dataclass
from riskcvar.cost import CostConfig
from riskcvar.data.loading import LOADING_KEYS
from riskcvar.data.sample import LabelConfig
from riskcvar.grid import GridSpec
from riskcvar.mapping import MappingConfig
from riskcvar.sim.environments import ENVIRONMENTS
from riskcvar.sim.recording import SimConfig

#: Environment samples in the paper's Table datasets.
PAPER_SAMPLES = {"SA": 1585, "SO": 2883, "LM": 942, "LC": 331, "TA": 852, "TB": 1148}


def _small() -> dict[str, int]:
    return {k: round(v / 20) for k, v in PAPER_SAMPLES.items()}


#: World index of the first held-out world (and so its seed offset): above every training world.
HELDOUT_WORLD_BASE = 900


@dataclass
class HeldoutWorlds:
    """New world seeds of every environment for the held-out-worlds ID test: samples 2 s apart
    share most of their window, so the random split's test samples have training neighbours;
    these worlds have none. ``label_draws`` per sample (null: the dataset's)."""

    worlds: int = 0
    samples_per_world: int = 8
    label_draws: int | None = 32

    def __post_init__(self) -> None:
        if self.worlds < 0 or self.samples_per_world < 1:
            raise ValueError(f"heldout_worlds: need worlds >= 0 and samples_per_world >= 1: {self}")
        if self.label_draws is not None and self.label_draws < 1:
            raise ValueError(f"heldout_worlds.label_draws must be >= 1, got {self.label_draws}")


@dataclass
class DataConfig:
    """A dataset: where (``root``), on which grid, how many samples per environment, how many
    label draws, and the sim / mapping / cost / label settings. ``conf/data/*.yaml``
    hold what differs (the ``data`` schema of ``riskcvar.conf_schemas`` interpolates
    ``mapping.grid`` from ``grid``: one grid for everything)."""

    root: str = "data/small"
    grid: GridSpec = field(default_factory=GridSpec)
    environments: dict[str, int] = field(default_factory=_small)
    samples_per_world: int = 40
    label_draws: int = 8
    seed: int = 0
    workers: int = 2
    overwrite: bool = False
    sim: SimConfig = field(default_factory=SimConfig)
    mapping: MappingConfig = field(default_factory=MappingConfig)
    cost: CostConfig = field(default_factory=CostConfig)
    labels: LabelConfig = field(default_factory=LabelConfig)
    heldout_worlds: HeldoutWorlds = field(default_factory=HeldoutWorlds)

    def __post_init__(self) -> None:
        unknown = [e for e in self.environments if e not in ENVIRONMENTS]
        if unknown:
            raise ValueError(f"unknown environments {unknown}; expected {list(ENVIRONMENTS)}")
        if min(self.environments.values(), default=0) < 0 or self.samples_per_world < 1:
            raise ValueError("need samples >= 0 per environment and samples_per_world >= 1")
        if self.label_draws < 1 or self.workers < 1:
            raise ValueError("need label_draws >= 1 and workers >= 1")
        most = max((math.ceil(n / self.samples_per_world) for n in self.environments.values()),
                   default=0)  # fmt: skip
        if most > HELDOUT_WORLD_BASE:
            raise ValueError(f"{most} worlds per environment: at most {HELDOUT_WORLD_BASE} "
                             "(raise samples_per_world)")  # fmt: skip
        sensor, mount = self.cost.robot.sensor_height, self.sim.lidar.mount_height
        if self.environments and abs(sensor - mount) > 1e-6:
            raise ValueError(
                f"cost.robot.sensor_height {sensor} differs from sim.lidar.mount_height {mount}: "
                "the labels' negative-obstacle bound would assume another sensor than the one "
                "simulated (set both; conf/robot/*.yaml do)"
            )
        if self.mapping.grid != self.grid:
            raise ValueError(
                f"mapping.grid {self.mapping.grid} differs from grid {self.grid}: "
                "set grid only (the composed data config interpolates mapping.grid from it)"
            )


def data_config(node: Any) -> DataConfig:
    """A DataConfig from a ``data`` config node. The training DataModule's keys
    (``riskcvar.data.loading.LOADING_KEYS``) are left out; any other key that is not
    DataConfig's -- a misspelt one -- is an error naming it, at start-up (nested keys are
    checked by ``to_dataclass``)."""
    if isinstance(node, DataConfig):
        return node
    if isinstance(node, DictConfig):
        node = OmegaConf.to_container(node, resolve=True)
    names = {f.name for f in dataclasses.fields(DataConfig)}
    unknown = sorted(set(node) - names - set(LOADING_KEYS))
    if unknown:
        raise ValueError(
            f"unknown key(s) {', '.join('data.' + k for k in unknown)} in the data config: "
            f"a dataset takes {sorted(names)}, its loading {sorted(LOADING_KEYS)}"
        )
    return to_dataclass(DataConfig, {k: v for k, v in dict(node).items() if k in names})
