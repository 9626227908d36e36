"""The tests' shared configs and datasets, composed in one place: ``tiny_data_config`` and
``tiny_train_config`` (data=tiny, the tiny U-Net), and session fixtures built lazily once --
data=tiny generated (``tiny_dataset``), and for the deployment tests (tests/test_deploy_*.py) a
simulated robot log written as a ROS2 bag, that bag imported as a dataset, and a tiny model
trained on it for one epoch through ``riskcvar.job.run`` (so its checkpoint records the
data's mapping config, as every training checkpoint does): ~10 s."""

from __future__ import annotations

import os

# idle OpenMP threads sleep, as under the commands (riskcvar.commands) and `make`: set before
# torch loads, or the suite's many short passes spin-wait on a shared machine
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
from pathlib import Path

import numpy as np
import pytest
from hypothesis import settings

from riskcvar.conf_schemas import compose_config, register
from riskcvar.data.config import data_config
from tests.helpers.tiny_models import TINY_MODEL

# the schemas of conf (Hydra's ConfigStore), for the tests that compose with Hydra's own
# compose API as well as for compose_config
register()

# CI (CI=true) replays the same examples every run, so a landing never fails on a fresh random
# draw; locally the property tests draw anew each time and keep finding new cases.
settings.register_profile("ci", derandomize=True)
if os.environ.get("CI"):
    settings.load_profile("ci")

#: label draws of the imported bag dataset
BAG_DRAWS = 3


def tiny_data_config(root: Path, *overrides: str):
    """The ``data`` node of data=tiny (12 samples, 32 x 32 cells of 0.25 m, K = 4) at ``root``."""
    return compose_config("generate", ["data=tiny", f"data.root={root}", *overrides]).data


def tiny_train_config(root: Path, out: Path, *overrides: str):
    """The train config of the tiny U-Net on data=tiny's grid over the dataset at ``root``,
    writing to ``out``, no progress bar; ``overrides`` add to (or replace values of) these."""
    return compose_config("train", [
        "data=tiny", f"data.root={root}", f"paths.output_dir={out}",
        "trainer.enable_progress_bar=false", "~callbacks.progress_bar", *TINY_MODEL, *overrides,
    ])  # fmt: skip


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory) -> Path:
    """data=tiny generated once per session."""
    from riskcvar.data.generate import generate

    root = tmp_path_factory.mktemp("data") / "tiny"
    generate(tiny_data_config(root), progress=False)
    return root


@pytest.fixture(scope="session")
def sim_log():
    from riskcvar.sim.bag import simulated_log

    return simulated_log()


@pytest.fixture(scope="session")
def sim_bag(sim_log, tmp_path_factory) -> Path:
    """ROS2 (sqlite3) bag: 41 VLP-16 scans (1 .. 5 s of a traverse), 5 NaN points in each,
    odometry at every scan, the mount on /tf_static."""
    from riskcvar.sim.bag import write_bag

    return write_bag(tmp_path_factory.mktemp("bags") / "run", sim_log, nan_points=5)


@pytest.fixture(scope="session")
def tiny_mapping():
    """data=tiny's mapping config (32 x 32 cells of 0.25 m)."""
    return data_config(tiny_data_config(Path("unused"))).mapping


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
    from riskcvar.job import run

    out = tmp_path_factory.mktemp("run")
    # the ten-channel U-Net: these tests check the deployed network against its own inputs
    # (the default model, reading the handcrafted costmap, has its own: default_run)
    once = ("data.generate_if_missing=false", "run_name=bag", "trainer.max_epochs=1", "logger=none",
            "model=pconv_unet_lite", "loss=cvar")  # fmt: skip
    rows = run(tiny_train_config(bag_dataset, out, *once))
    return rows, out


@pytest.fixture(scope="session")
def default_checkpoint(bag_dataset, tmp_path_factory) -> Path:
    """One epoch of make train's model (the component-cost residual head, tiny widths) on the
    imported bag, untested: the default model's path through deployment."""
    from riskcvar.job import run

    out = tmp_path_factory.mktemp("default_run")
    once = ("data.generate_if_missing=false", "run_name=default", "trainer.max_epochs=1",
            "logger=none", "test=false")  # fmt: skip
    run(tiny_train_config(bag_dataset, out, *once))
    return out / "checkpoints" / "last.ckpt"


@pytest.fixture(scope="session")
def checkpoint(bag_run) -> Path:
    return bag_run[1] / "checkpoints" / "last.ckpt"


def assert_same_arrays(got: dict[str, np.ndarray], want: dict[str, np.ndarray]) -> None:
    """Every array of an npz (or ``RiskCostmap.arrays``), equal value for value (NaN = NaN)."""
    assert sorted(got) == sorted(want)
    for name in want:
        np.testing.assert_array_equal(got[name], want[name], err_msg=name)
        assert np.asarray(got[name]).dtype == np.asarray(want[name]).dtype, name
