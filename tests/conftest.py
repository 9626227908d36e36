"""Session fixtures of the deployment tests (tests/test_deploy_*.py): a simulated robot log
written as a ROS2 bag, that bag imported as a dataset, and a tiny model trained on it for one
epoch through ``riskcvar.train.run`` (so its checkpoint records the data's mapping config, as
every training checkpoint does). Built once per session, lazily: ~10 s."""

from __future__ import annotations

from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir

from riskcvar.data.generate import data_config
from riskcvar.train import CONF_DIR
from tests.tiny_models import TINY_MODEL

#: label draws of the imported bag dataset
BAG_DRAWS = 3


def tiny_train_config(root: Path, out: Path, *overrides: str):
    """The train config on data=tiny's grid (32 x 32 at 0.25 m) over the dataset at ``root``."""
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        return compose("train", overrides=[
            "data=tiny", f"data.root={root}", "data.generate_if_missing=false",
            f"paths.output_dir={out}", "run_name=bag", "trainer.max_epochs=1",
            "trainer.enable_progress_bar=false", "~callbacks.progress_bar", "logger=none",
            *TINY_MODEL, *overrides,
        ])  # fmt: skip


@pytest.fixture(scope="session")
def sim_log():
    from tests.sim_bag import simulated_log

    return simulated_log()


@pytest.fixture(scope="session")
def sim_bag(sim_log, tmp_path_factory) -> Path:
    """ROS2 (sqlite3) bag: 41 VLP-16 scans (1 .. 5 s of a traverse), 5 NaN points in each,
    odometry at every scan, the mount on /tf_static."""
    from tests.sim_bag import write_bag

    return write_bag(tmp_path_factory.mktemp("bags") / "run", sim_log, nan_points=5)


@pytest.fixture(scope="session")
def tiny_mapping():
    """data=tiny's mapping config (32 x 32 cells of 0.25 m)."""
    cfg = tiny_train_config(Path("unused"), Path("unused"))
    return data_config(cfg.data).mapping


@pytest.fixture(scope="session")
def bag_dataset(sim_bag, tiny_mapping, tmp_path_factory) -> Path:
    """The bag imported on the tiny grid: windows ending at 2, 3, 4 s, K = 3 label draws."""
    from riskcvar.data.bag_import import BagImportConfig, import_bag

    root = tmp_path_factory.mktemp("imported") / "bag"
    cfg = BagImportConfig(label_draws=BAG_DRAWS, period_s=1.0)
    import_bag(sim_bag, root, cfg, tiny_mapping, progress=False)
    return root


@pytest.fixture(scope="session")
def bag_run(bag_dataset, tmp_path_factory):
    """One epoch of the tiny U-Net on the imported bag, tested: (test rows, run directory)."""
    from riskcvar.train import run

    out = tmp_path_factory.mktemp("run")
    rows = run(tiny_train_config(bag_dataset, out))
    return rows, out


@pytest.fixture(scope="session")
def checkpoint(bag_run) -> Path:
    return bag_run[1] / "checkpoints" / "last.ckpt"
