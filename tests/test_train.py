"""The experiment framework end to end on data=tiny: Hydra compose, fit, test, parquet,
TensorBoard, holdout splits, resume from last.ckpt, and a multirun through a subprocess."""

from __future__ import annotations

import contextlib
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from riskcvar.channels import handcrafted_components
from riskcvar.commands.report import main as report_main
from riskcvar.data.datamodule import CostmapDataModule, split_rows
from riskcvar.data.generate import generate
from riskcvar.evaluate import METRIC_COLUMNS
from riskcvar.job import run
from riskcvar.report.runs import report
from tests.conftest import tiny_data_config, tiny_train_config
from tests.helpers.tiny_models import TINY_MODEL

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def tiny_root(tiny_dataset) -> Path:
    return tiny_dataset


def _cfg(root: Path, out: Path, *overrides: str):
    return tiny_train_config(root, out, "run_name=test", "trainer.max_epochs=2",
                             "trainer.log_every_n_steps=1", *overrides)  # fmt: skip


@pytest.fixture(scope="module")
def tiny_run(tiny_root, tmp_path_factory) -> tuple[Path, pd.DataFrame]:
    """One tiny fit + test with the limestone cave held out."""
    out = tmp_path_factory.mktemp("run")
    return out, run(_cfg(tiny_root, out, "data.holdout=LC"))


def test_tiny_fit_writes_parquet_and_tensorboard(tiny_run):
    tmp_path, rows = tiny_run
    table = pd.read_parquet(tmp_path / "metrics.parquet")
    assert len(table) == len(rows) > 0
    ident = {"method", "split", "env", "sample", "alpha", "run", "model_name", "loss_name",
             "holdout", "seed"}  # fmt: skip
    assert ident | set(METRIC_COLUMNS) <= set(table.columns)
    assert set(table["method"]) == {"model", "handcrafted"}
    assert set(table["split"]) == {"id", "worlds", "ood"}
    assert set(table.loc[table["split"] == "ood", "env"]) == {"LC"}
    assert "LC" not in set(table.loc[table["split"] == "worlds", "env"])
    assert np.isfinite(table["implied_alpha"]).all()
    tags, plugins = set(), set()
    for f in (tmp_path / "tensorboard").glob("events.out.tfevents.*"):
        ea = EventAccumulator(str(f), size_guidance={"scalars": 0, "images": 0})
        ea.Reload()
        tags |= set(ea.Tags()["scalars"]) | set(ea.Tags()["images"])
        with contextlib.suppress(KeyError):  # an event file without hparams
            plugins |= {"hparams"} if ea.PluginTagToContent("hparams") else set()
    for tag in ("train/loss", "val/loss", "val/implied_alpha_0.5", "test/id/model/implied_alpha",
                "test/ood/handcrafted/cvar_r2", "hp/id/model/cvar_r2_mean",
                "test/worlds/model/fz_skill", "test/worlds/handcrafted/var_oracle_mae",
                "hp/worlds/model/cvar_oracle_mae_mean",
                "figures/network_outputs_id", "figures/boxplots_ood"):  # fmt: skip
        assert tag in tags, tag
    assert "hparams" in plugins
    for png in ("boxplots_id", "methods_id", "network_outputs_id", "boxplots_ood"):
        assert (tmp_path / f"{png}.png").stat().st_size > 5_000


def test_holdout_never_reaches_train_or_validation(tiny_root):
    envs = np.array(["SA"] * 10 + ["LC"] * 5 + ["TB"] * 9)
    rows = split_rows(envs, "LC", seed=3)
    assert set(envs[rows["train"]]) | set(envs[rows["val"]]) | set(envs[rows["test_id"]]) == {
        "SA", "TB"}  # fmt: skip
    assert sorted(rows["test_ood"]) == list(range(10, 15))
    every = np.concatenate([rows[k] for k in ("train", "val", "test_id", "test_ood")])
    assert sorted(every) == list(range(len(envs)))  # a partition
    with pytest.raises(ValueError, match="holdout"):
        split_rows(envs, "XX", seed=0)
    held = np.zeros(len(envs), bool)
    held[[0, 1, 12, 20]] = True  # samples of held-out worlds: test only
    rows = split_rows(envs, "LC", seed=3, heldout_world=held)
    assert not set(np.flatnonzero(held)) & set(np.concatenate([rows[k] for k in (
        "train", "val", "test_id")]))  # fmt: skip
    assert sorted(rows["test_worlds"]) == [0, 1, 20]  # LC's (12) is left out
    assert sorted(rows["test_ood"]) == [10, 11, 13, 14]
    dm = CostmapDataModule(holdout="TA", root=str(tiny_root), name="tiny")
    dm.setup()
    manifest = dm.data.manifest
    env = manifest["environment"].to_numpy()
    assert "TA" not in set(env[dm.rows["train"]]) | set(env[dm.rows["val"]])
    assert set(env[dm.rows["test_ood"]]) == {"TA"}
    assert dm.test_split_names == ["id", "worlds", "ood"]
    worlds = manifest.iloc[dm.rows["test_worlds"]]
    assert worlds["heldout_world"].all() and len(worlds) == 5  # one per other environment
    assert (worlds["world"] >= 900).all()
    assert not manifest.iloc[dm.rows["train"]]["heldout_world"].any()
    assert np.asarray(dm.data[int(dm.rows["test_worlds"][0])]["labels"]).shape[0] == 6


def _weights(out: Path) -> dict[str, torch.Tensor]:
    ckpt = torch.load(out / "checkpoints" / "last.ckpt", map_location="cpu", weights_only=True)
    return ckpt["state_dict"]


def test_resume_from_last_checkpoint_matches_an_uninterrupted_run(tiny_root, tmp_path):
    common = ("test=false", "logger=none")
    run(_cfg(tiny_root, tmp_path / "full", *common))
    stop = "+callbacks.stop={_target_:riskcvar.training.callbacks.StopAfterEpochs,epochs:1}"
    run(_cfg(tiny_root, tmp_path / "split", *common, stop))
    last = tmp_path / "split" / "checkpoints" / "last.ckpt"
    assert torch.load(last, weights_only=False)["epoch"] == 0  # it stopped after one epoch
    run(_cfg(tiny_root, tmp_path / "split", *common, "ckpt_path=last"))
    # last.ckpt is the final state, also where the last epoch was not the best (residual head)
    for run_dir in ("full", "split"):
        last = torch.load(tmp_path / run_dir / "checkpoints" / "last.ckpt", weights_only=False)
        assert last["epoch"] == 1, run_dir
    full, resumed = _weights(tmp_path / "full"), _weights(tmp_path / "split")
    assert full.keys() == resumed.keys()
    for k in full:
        torch.testing.assert_close(resumed[k], full[k], rtol=0, atol=1e-6, msg=k)


def test_two_job_multirun_through_a_subprocess(tiny_root, tmp_path):
    cmd = [sys.executable, "-m", "riskcvar.commands.train", "-m", "data=tiny",
           f"data.root={tiny_root}",
           f"paths.log_dir={tmp_path}", "trainer.max_epochs=1", "logger=none", "test=false",
           "trainer.enable_progress_bar=false", "~callbacks.progress_bar", *TINY_MODEL,
           "seed=0,1"]  # fmt: skip
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    done = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True,
                          timeout=600)  # fmt: skip
    assert done.returncode == 0, done.stderr[-3000:]
    runs = sorted((tmp_path / "train" / "multiruns").glob("*/*/run.json"))
    assert len(runs) == 2
    assert {p.parent.name.split("_")[0] for p in runs} == {"0", "1"}


def test_report_collects_runs_and_renders_the_figures(tiny_run, tmp_path, capsys):
    run_dir, _ = tiny_run
    assert report_main([str(run_dir), "--out", str(tmp_path)]) == 0
    out = tmp_path
    for name in ("id_boxplots.png", "id_per_env.png", "ood_LC.png", "baselines.png",
                 "network_outputs.png", "summary.md", "metrics.parquet", "worlds_per_env.png",
                 "baselines_worlds.png"):  # fmt: skip
        assert (out / name).stat().st_size > 500, name
    summary = (out / "summary.md").read_text()
    assert "CVaR model (mean fit), ood test" in summary and "handcrafted, id test" in summary
    with pytest.raises(FileNotFoundError, match=r"no metrics\.parquet"):
        report(tmp_path / "empty")
    capsys.readouterr()
    with pytest.raises(SystemExit, match="2"):  # one line, no traceback
        report_main([str(tmp_path / "empty")])
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "error:" in err and "no metrics.parquet" in err, err


def test_generating_a_missing_dataset_is_timed_apart_from_the_fit(tmp_path):
    """run.json's fit_seconds is the fit's; generating the missing dataset is data_seconds."""
    root = tmp_path / "generated"
    once = ("data.environments={SA: 2, LM: 2}", "data.generate_if_missing=true",
            "trainer.max_epochs=1", "logger=none", "test=false")  # fmt: skip
    for out in ("first", "second"):
        run(_cfg(root, tmp_path / out, *once))
    first, second = (
        json.loads((tmp_path / d / "run.json").read_text()) for d in ("first", "second")
    )
    assert (root / "dataset.yaml").is_file()
    assert first["data_seconds"] > 10 * second["data_seconds"]  # generated once, then opened
    assert first["fit_seconds"] < first["data_seconds"] + 3 * second["fit_seconds"]


def test_training_maps_as_its_dataset_did(tmp_path):
    """Data generated at 0.5 m cells and pose_sigma 0.1 while the composed run says 0.25 m and
    0.05: the run trains and records the dataset's mapping (its dataset.yaml), and the checkpoint
    carries it, pose_sigma included."""
    root = tmp_path / "coarse"
    generate(tiny_data_config(root, "data.grid.resolution=0.5", "data.environments={SA: 2, LM: 2}",
                              "data.label_draws=2", "data.mapping.pose_sigma=0.1"),
             progress=False)  # fmt: skip
    cfg = _cfg(root, tmp_path / "run", "data.environments={SA: 2, LM: 2}", "trainer.max_epochs=1",
               "logger=none", "test=false")  # fmt: skip
    assert cfg.data.grid.resolution == 0.25 and cfg.data.mapping.pose_sigma == 0.05
    run(cfg)
    hp = torch.load(tmp_path / "run" / "checkpoints" / "last.ckpt", weights_only=True)
    mapping = hp["hyper_parameters"]["mapping"]
    assert mapping["grid"]["resolution"] == 0.5 and mapping["pose_sigma"] == 0.1


@pytest.mark.parametrize("key", ["data.label_draw", "data.batchsize", "data.sim.lidar.n_colums",
                                 "model.pconv_unet.dept", "loss.lambda_vv"])  # fmt: skip
def test_a_misspelt_key_fails_at_start_naming_it(tmp_path, key):
    cfg = _cfg(tmp_path / "none", tmp_path / "run", f"+{key}=4")
    with pytest.raises(Exception, match=key.rsplit(".", 1)[-1]):
        run(cfg)
    assert not (tmp_path / "none").exists()  # nothing was generated


@pytest.mark.parametrize("components", [False, True])
def test_handcrafted_inputs_model_trains_and_tests(tiny_root, tmp_path, components):
    flag = f"model.handcrafted_components={str(components).lower()}"
    rows = run(_cfg(tiny_root, tmp_path, "model.handcrafted_inputs=true", "trainer.max_epochs=1",
                    "logger=none", flag))  # fmt: skip
    model = rows[rows["method"] == "model"]
    assert len(model) and np.isfinite(model["var_oracle_mae"]).all()
    ckpt = torch.load(tmp_path / "checkpoints" / "last.ckpt", weights_only=True)
    first = next(v for k, v in ckpt["state_dict"].items() if k.endswith("weight"))
    # features, handcrafted mu and sigma (and the five component costs), alpha
    assert first.shape[1] == 10 + 2 + (5 if components else 0) + 1


def test_the_empirical_risk_loss_trains_and_tests(tiny_root, tmp_path):
    rows = run(_cfg(tiny_root, tmp_path, "model=ablation/pconv_unet_lite_res",
                    "loss=empirical_risk", "trainer.max_epochs=1", "logger=none"))  # fmt: skip
    model = rows[rows["method"] == "model"]
    assert len(model) and np.isfinite(model["var_oracle_mae"]).all()
    assert set(rows["loss_name"]) == {"empirical_risk"}


def test_a_dataset_without_the_components_is_refused_clearly():
    mu = np.zeros((4, 4), np.float32)
    assert handcrafted_components({"mu": mu}, needed=False) is None
    with pytest.raises(ValueError, match="generate it again"):
        handcrafted_components({"mu": mu}, needed=True)


def test_the_checkpoints_carry_the_training_feature_density(tiny_run):
    from riskcvar.deploy.predictor import load_checkpoint
    from riskcvar.unfamiliar import INPUT_CHANNELS, INPUTS

    out, _ = tiny_run
    paths = sorted((out / "checkpoints").glob("*.ckpt"))
    assert len(paths) == 2  # last and best
    for path in paths:
        density = load_checkpoint(path).density
        assert density is not None and density.n_fit >= 2 and density.n_threshold >= 1
        assert np.isfinite(density.threshold) and density.threshold > 0
        assert density.features == INPUTS  # of the input features, whatever the network
        assert density.mean.shape == (2 * len(INPUT_CHANNELS),)


def test_evaluating_a_finished_run_with_a_calibration(tiny_root, tiny_run, tmp_path):
    """``ckpt_path`` of the finished run and ``calibration``: no further training, and the
    model is tested at alpha' -- here every alpha maps to 0.5, so its rows agree across
    alphas while the handcrafted baseline's do not."""
    from riskcvar.calibrate import Calibration

    out, _ = tiny_run
    cal = Calibration((0.01, 0.99), (0.5, 0.5), source="test").save(tmp_path / "cal.json")
    cfg = _cfg(tiny_root, tmp_path / "eval", "data.holdout=LC",
               f"ckpt_path={out / 'checkpoints' / 'last.ckpt'}", f"calibration={cal}")  # fmt: skip
    before = {p: p.read_bytes() for p in (out / "checkpoints").glob("*.ckpt")}
    rows = run(cfg)
    assert all(p.read_bytes() == b for p, b in before.items())  # the finished run untouched
    assert set(rows["calibration"]) == {str(cal)}
    assert not list((tmp_path / "eval" / "checkpoints").glob("*.ckpt"))  # nothing trained
    for method, constant in (("model", True), ("handcrafted", False)):
        spread = rows[rows["method"] == method].groupby(["split", "sample"])["implied_alpha"]
        assert bool((spread.max() - spread.min() < 1e-9).all()) == constant, method


def test_a_dataset_without_heldout_worlds_is_warned_about(tmp_path, caplog):
    """A run that asks for held-out worlds on a dataset generated without them (an older
    dataset.yaml) warns that its 'worlds' test is empty; one with them, or none asked, does not."""
    import logging

    from riskcvar.data.store import read_config
    from riskcvar.job import check_heldout_worlds

    (tmp_path / "dataset.yaml").write_text("name: old\nlabel_draws: 8\n")
    with caplog.at_level(logging.WARNING, logger="riskcvar.job"):
        check_heldout_worlds(tmp_path, read_config(tmp_path), {"worlds": 2})
    assert any("no held-out-world samples" in r.message for r in caplog.records)
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="riskcvar.job"):
        check_heldout_worlds(tmp_path, read_config(tmp_path), {"worlds": 0})
        (tmp_path / "dataset.yaml").write_text("heldout_worlds: {worlds: 2}\n")
        check_heldout_worlds(tmp_path, read_config(tmp_path), {"worlds": 2})
        check_heldout_worlds(
            tmp_path / "missing", read_config(tmp_path / "missing"), {"worlds": 2}
        )  # about to be generated
    assert not caplog.records


def test_fit_false_tests_a_finished_runs_weights(tiny_run, tiny_root, tmp_path):
    """``fit=false ckpt_path=...``: no training, the checkpoint's weights tested under the
    config; with the run's own config the test rows are the run's."""
    run_dir, rows = tiny_run
    out = tmp_path / "again"
    again = run(_cfg(tiny_root, out, "data.holdout=LC", "fit=false",
                     f"ckpt_path={run_dir / 'checkpoints' / 'last.ckpt'}"))  # fmt: skip
    key = ["method", "split", "sample", "alpha"]
    cols = [*key, "var_oracle_mae", "implied_alpha_rand"]
    a = rows.sort_values(key).reset_index(drop=True)[cols]
    pd.testing.assert_frame_equal(a, again.sort_values(key).reset_index(drop=True)[cols])
    assert not (out / "checkpoints").exists()
    with pytest.raises(ValueError, match="ckpt_path"):
        run(_cfg(tiny_root, tmp_path / "none", "fit=false"))
