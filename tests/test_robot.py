"""A robot other than Spot: the Husky's configs (``+robot=husky``), its data and training
recording the robot in the checkpoint and the ONNX file, and ``riskcvar-costmap`` computing
the baseline for the model's robot on a real KITTI scan, with a warning for another one."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch
from omegaconf import OmegaConf

from experiments import compare_robots
from riskcvar.commands.costmap import main as costmap_main
from riskcvar.commands.costmap import parser
from riskcvar.commands.export import main as export_main
from riskcvar.commands.inputs import sensor_from_args
from riskcvar.config import differences, to_dataclass, to_dict
from riskcvar.cost import CostConfig
from riskcvar.data.generate import data_config, generate
from riskcvar.data.sample import COST_PARAMETERS, ROBOT_PARAMETERS
from riskcvar.deploy.predictor import load_predictor
from riskcvar.deploy.robot import COST_DIR, baseline_cost, cost_source, shipped_robots
from riskcvar.grid import GridSpec
from riskcvar.job import run
from riskcvar.mapping import MappingConfig
from tests.conftest import tiny_data_config, tiny_train_config
from tests.helpers.tiny_models import saved_checkpoint

KITTI = Path(__file__).parent / "fixtures" / "kitti" / "000000.bin"
HUSKY = to_dataclass(CostConfig, OmegaConf.load(COST_DIR / "husky.yaml"))
MAPPING = MappingConfig(grid=GridSpec(64, 0.25))
#: a tiny U-Net whose outputs lie in [0, 1] (an untrained one would be refused on output)
TINY_UNET = {"support": [0.0, 1.0], "pconv_unet": {"depth": 2, "widths": [4, 8], "kernels": [3, 3]}}


def _leaves(node: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in node.items():
        out.update(_leaves(v, f"{prefix}{k}.") if isinstance(v, dict) else {f"{prefix}{k}": v})
    return out


def test_husky_yaml_holds_only_what_differs_from_spot():
    """Every value in cost/husky.yaml differs from the dataclass default (Spot's), and the
    robot is the spec sheet's size: smaller clearance and limits than Spot, wider body."""
    written = _leaves(OmegaConf.to_container(OmegaConf.load(COST_DIR / "husky.yaml")))
    assert written, "empty husky.yaml"
    changed = differences(CostConfig(), HUSKY)
    assert set(written) == set(changed), set(written) ^ set(changed)
    r, spot = HUSKY.robot, CostConfig().robot
    assert (r.length, r.width, r.body_clearance) == (0.99, 0.67, 0.13)
    assert r.max_step < r.body_clearance and r.max_step < spot.max_step
    assert r.max_drop < spot.max_drop and r.height < spot.height
    assert {"husky", "spot"} <= set(shipped_robots())


@pytest.mark.parametrize("robot", [None, "husky"])
def test_one_choice_sets_the_whole_robot(robot):
    """``+robot=husky`` moves the LiDAR to the robot's sensor height, drops Spot's body cameras,
    sizes the body, and draws the interaction around the nominal robot; without it, Spot."""
    extra = [] if robot is None else [f"+robot={robot}"]
    cfg = data_config(tiny_data_config(Path("unused"), *extra))
    r = cfg.cost.robot
    assert cfg.sim.lidar.mount_height == r.sensor_height
    assert cfg.sim.trajectory.body_length == r.length
    assert cfg.sim.trajectory.body_width == r.width
    nominal = {**{k: getattr(r, k) for k in ROBOT_PARAMETERS},
               **{k: getattr(cfg.cost, k) for k in COST_PARAMETERS}}  # fmt: skip
    for key, value in nominal.items():
        lo, hi = getattr(cfg.labels.interaction, key)
        assert lo <= value <= hi, (key, value, lo, hi)
    if robot is None:
        assert cfg.cost == CostConfig()  # (data=tiny has no cameras either way)
    else:
        assert cfg.cost == HUSKY and not cfg.sim.cameras.enabled
        assert cfg.sim.trajectory.sway_deg == 0.0
        # the labels' lethal limits stay above the safe thresholds in every draw
        assert cfg.labels.interaction.max_step[0] > cfg.cost.step_safe
        assert cfg.labels.interaction.max_drop[0] > cfg.cost.negative_safe
        assert cfg.labels.interaction.roughness_lethal[0] > cfg.cost.roughness_safe


def test_robot_group_writes_its_own_dataset_root():
    cfg = tiny_data_config(Path("unused"), "+robot=husky")
    with_root = data_config(cfg)
    assert with_root.root == "unused"  # data.root given: it wins
    from hydra import compose, initialize_config_dir

    from riskcvar.config import CONF_DIR

    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        composed = compose("generate", overrides=["data=small", "+robot=husky"]).data
    assert data_config(composed).root == "data/small_husky"  # not Spot's data/small


def test_sensor_height_must_match_the_simulated_lidar():
    mismatch = r"sensor_height 0\.6 differs from sim\.lidar\.mount_height 0\.45"
    with pytest.raises(ValueError, match=mismatch):
        data_config(tiny_data_config(Path("unused"), "data.sim.lidar.mount_height=0.45"))


def test_husky_trains_and_its_checkpoint_records_the_robot(tmp_path, caplog):
    """Data generated with +robot=husky, then a run composed for Spot on it: the run trains on
    the dataset's robot and records it in the checkpoint (the mapping config travels alike)."""
    root = tmp_path / "husky"
    envs = "data.environments={SA: 2, LM: 2}"
    generate(tiny_data_config(root, "+robot=husky", envs, "data.label_draws=2"), progress=False)
    cfg = tiny_train_config(root, tmp_path / "run", envs, "run_name=husky",
                            "trainer.max_epochs=1", "logger=none", "test=false",
                            "data.generate_if_missing=false")  # fmt: skip
    with caplog.at_level(logging.WARNING, logger="riskcvar.job"):
        run(cfg)
    said = [r.getMessage() for r in caplog.records if "another cost config" in r.getMessage()]
    assert said and "robot.max_step 0.3 -> 0.12" in said[0]
    ckpt = tmp_path / "run" / "checkpoints" / "last.ckpt"
    hp = torch.load(ckpt, weights_only=True)["hyper_parameters"]
    assert to_dataclass(CostConfig, hp["cost"]) == HUSKY
    assert load_predictor(ckpt).cost == HUSKY


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    """An (untrained) tiny model recording the Husky, its ONNX export, and one recording no
    robot (trained before robots were recorded)."""
    out = tmp_path_factory.mktemp("robot")
    husky = saved_checkpoint(out / "husky.ckpt", TINY_UNET, MAPPING, HUSKY)
    onnx = out / "husky.onnx"
    export_main([str(husky), "-o", str(onnx), "-q"])
    old = saved_checkpoint(out / "old.ckpt", TINY_UNET, MAPPING)
    return husky, onnx, old, out


def test_checkpoint_and_onnx_carry_the_robot(models, caplog):
    husky, onnx, old, _ = models
    assert load_predictor(husky).cost == HUSKY
    assert load_predictor(onnx).cost == HUSKY  # from its metadata
    older = load_predictor(old)
    assert older.cost is None
    with caplog.at_level(logging.INFO, logger="riskcvar.deploy"):
        assert baseline_cost(older) == CostConfig()
    assert "records no robot" in caplog.text


def _costmap(capsys, *argv) -> tuple[dict, str]:
    capsys.readouterr()
    assert costmap_main([str(a) for a in argv]) == 0
    err = capsys.readouterr().err
    npz = Path(argv[argv.index("-o") + 1])
    return dict(np.load(npz, allow_pickle=False)), err


def test_costmap_baseline_is_the_models_robot_on_kitti(models, capsys):
    """On a real KITTI scan: no --cost gives the Husky baseline (as --cost husky does, with no
    warning); --cost spot warns, naming what differs, and judges the scan more leniently (the
    Husky's curbs are Spot's steps)."""
    husky, onnx, _, out = models
    own, err = _costmap(capsys, KITTI, "--model", onnx, "--kitti", "-o", out / "own.npz")
    assert "model's robot: 0.99 x 0.67 m" in err and "another robot" not in err
    named, err = _costmap(capsys, KITTI, "--model", husky, "--kitti", "--cost", "husky",
                          "-o", out / "named.npz")  # fmt: skip
    assert "another robot" not in err
    np.testing.assert_array_equal(named["mu"], own["mu"])
    spot, err = _costmap(capsys, KITTI, "--model", husky, "--kitti", "--cost",
                         COST_DIR / "spot.yaml", "-o", out / "spot.npz")  # fmt: skip
    assert "another robot than the model's" in err and "robot.max_step 0.12 -> 0.3" in err
    assert "sensor_height" not in err  # the input's sensor, not the robot
    known = own["known"]
    assert np.nanmean(own["mu"][known]) > np.nanmean(spot["mu"][known]) + 0.02
    assert (own["mu"][known] > 0.9).mean() > (spot["mu"][known] > 0.9).mean()


def test_file_sensor_defaults_to_the_models_robot():
    args = parser().parse_args([str(KITTI), "--model", "m.ckpt"])
    assert sensor_from_args(args, HUSKY.robot.sensor_height).z == 0.45
    args = parser().parse_args([str(KITTI), "--model", "m.ckpt", "--sensor-height", "0.7"])
    assert sensor_from_args(args, HUSKY.robot.sensor_height).z == 0.7


def test_unknown_cost_names_the_shipped_robots(tmp_path):
    assert cost_source("husky") == COST_DIR / "husky.yaml"
    with pytest.raises(FileNotFoundError, match=r"shipped robot .*husky.*spot"):
        cost_source("warthog")
    with pytest.raises(FileNotFoundError):
        cost_source(tmp_path / "husky")  # a path is never taken for a name


def test_differences_names_dotted_keys():
    a, b = CostConfig(), HUSKY
    changed = differences(a, to_dict(b), ignore=("robot.length",))
    assert changed["robot.max_step"] == (0.3, 0.12) and "robot.length" not in changed
    assert differences(a, a) == {}


def test_compare_robots_script(models, tmp_path, capsys):
    """experiments/compare_robots.py on the KITTI scan: one row per model, each with its own
    robot's baseline (the Husky's stricter), the table and the side-by-side figure written."""
    husky, _, old, _ = models
    script = compare_robots
    assert script.main([f"spot={old}", f"husky={husky}", "--scan", str(KITTI),
                        "-o", str(tmp_path)]) == 0  # fmt: skip
    df = pd.read_csv(tmp_path / "robots.csv", index_col="model")
    assert list(df.index) == ["spot", "husky"]
    assert df.loc["husky", "mean_hc_mu"] > df.loc["spot", "mean_hc_mu"] + 0.02
    assert ((df.filter(like="lethal_") >= 0) & (df.filter(like="lethal_") <= 1)).all().all()
    assert (tmp_path / "robots.png").stat().st_size > 20_000
    out = capsys.readouterr().out
    assert "cells known to all" in out and "step 0.12 m" in out and "(unrecorded: Spot's)" in out
