"""The scale-out paths run, not only configured: two-process DDP (``ddp_spawn``, gloo on CPU)
trains ``data=tiny`` for one epoch and writes the run's files; the SLURM launcher config
composes with the ``slurm`` extra (hydra-submitit-launcher) installed."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

from riskcvar.conf_schemas import compose_config

REPO = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.slow


def test_two_process_ddp_spawn_on_cpu_trains_one_epoch(tmp_path):
    out = tmp_path / "run"
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    done = subprocess.run(
        [sys.executable, "-m", "riskcvar.commands.train", "data=tiny",
         f"data.root={tmp_path / 'tiny'}",
         "trainer.max_epochs=1", "trainer.devices=2", "+trainer.strategy=ddp_spawn",
         "trainer.enable_progress_bar=false", "~callbacks.progress_bar", f"hydra.run.dir={out}"],
        cwd=tmp_path, env=env, capture_output=True, text=True, timeout=900,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr[-4000:]
    assert "distributed_backend=gloo" in done.stdout + done.stderr
    assert "Starting with 2 processes" in done.stdout + done.stderr
    assert (out / "checkpoints" / "last.ckpt").is_file()
    table = pd.read_parquet(out / "metrics.parquet")
    assert len(table) and set(table["method"]) == {"model", "handcrafted"}
    assert list((out / "tensorboard").glob("events.out.tfevents.*"))


def test_the_slurm_launcher_config_composes():
    pytest.importorskip("hydra_plugins.hydra_submitit_launcher")
    overrides = ["hydra/launcher=submitit_slurm", "trainer=ddp", "trainer.num_nodes=2"]
    cfg = compose_config("train", overrides, return_hydra_config=True)
    assert cfg.hydra.launcher._target_.endswith("SlurmLauncher")
    assert cfg.trainer.num_nodes == 2 and cfg.trainer.strategy == "ddp"
