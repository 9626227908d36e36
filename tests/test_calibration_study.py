"""``experiments/calibration.py`` on a one-run sweep: the imported bag held out, the tiny
checkpoint, calibrated on its first samples."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from riskcvar.calibrate import load_calibration
from tests.experiment_scripts import load_experiment


def _sweep(tmp_path, checkpoint, bag_dataset) -> None:
    """A finished one-run sweep under tmp_path/sweep holding the bag dataset out."""
    run = tmp_path / "sweep" / "0_holdout-bag"
    (run / ".hydra").mkdir(parents=True)
    (run / ".hydra" / "config.yaml").write_text(f"data:\n  holdout: bag\n  root: {bag_dataset}\n")
    (run / "checkpoints").mkdir()
    (run / "checkpoints" / "last.ckpt").write_bytes(checkpoint.read_bytes())
    (run / "metrics.parquet").write_bytes(b"")


def test_study_writes_tables_figures_and_files(checkpoint, bag_dataset, tmp_path):
    _sweep(tmp_path, checkpoint, bag_dataset)
    out = tmp_path / "out"
    study = load_experiment("calibration")
    args = [str(tmp_path / "sweep"), "--out", str(out), "--n", "1", "2", "--in-sample-at", "1"]
    assert study.main(args) == 0
    for name in ("summary.md", "calibration.png", "online.png", "bag_n1.json", "bag_n2.json"):
        assert (out / name).is_file(), name
    cal = load_calibration(out / "bag_n1.json")
    assert cal.n_samples == 1 and (np.diff(cal.model_alphas) >= 0).all()
    rows = pd.read_parquet(out / "rows.parquet")
    assert set(rows["method"]) == {"uncalibrated", "n=1", "n=2", study.IN_SAMPLE}
    assert set(rows.loc[rows["method"] == study.IN_SAMPLE, "n_calibration"]) == {1}
    assert rows["implied_alpha_fine"].between(0, 1).all()
    online = pd.read_parquet(out / "online.parquet")
    assert online["step"].max() == 3 and online["running_implied"].between(0, 1).all()
    assert "Online: adaptive conformal inference" in (out / "summary.md").read_text()


def test_unfamiliar_study(checkpoint, bag_dataset, tmp_path):
    """The bag is held out with no other environment: no training split to fit a density
    on, which the script says instead of scoring."""
    _sweep(tmp_path, checkpoint, bag_dataset)
    study = load_experiment("unfamiliar")
    with pytest.raises(ValueError, match="training vectors"):
        study.main([str(tmp_path / "sweep"), "--out", str(tmp_path / "out")])


def test_study_runs_a_model_that_reads_the_handcrafted_costmap(bag_dataset, tmp_path):
    """The study feeds the network what it was trained on: a model with the handcrafted mu and
    sigma as inputs (12 channels) gets them appended (``sample_var_cvar``)."""
    from riskcvar.train import run
    from tests.conftest import tiny_train_config

    once = ("data.generate_if_missing=false", "run_name=hc", "trainer.max_epochs=1",
            "logger=none", "model.handcrafted_inputs=true", "test=false")  # fmt: skip
    run(tiny_train_config(bag_dataset, tmp_path / "run", *once))
    _sweep(tmp_path, tmp_path / "run" / "checkpoints" / "last.ckpt", bag_dataset)
    out = tmp_path / "out"
    assert load_experiment("calibration").main([str(tmp_path / "sweep"), "--out", str(out),
                                                "--n", "1"]) == 0  # fmt: skip
    rows = pd.read_parquet(out / "rows.parquet")
    assert rows["implied_alpha_rand"].between(0, 1).all() and (rows["n_test"] > 0).all()
