"""The held-out calibration study (``riskcvar.studies.heldout_calibration``, ``riskcvar-study``)
on a one-run sweep -- the imported bag held out, the tiny checkpoint, calibrated on its first
samples -- and ``riskcvar-calibrate`` on the same samples."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from riskcvar.calibrate import load_calibration
from riskcvar.commands.calibrate import main as calibrate_main
from riskcvar.commands.study import main as study_main
from riskcvar.studies import heldout_calibration as study
from riskcvar.studies import unfamiliar_auroc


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
    text = study.study(tmp_path / "sweep", out, n=(1, 2), in_sample_at=1)
    assert text == (out / "summary.md").read_text()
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
    on, which the study says instead of scoring, and the command in one line."""
    _sweep(tmp_path, checkpoint, bag_dataset)
    with pytest.raises(ValueError, match="training vectors"):
        unfamiliar_auroc.study(tmp_path / "sweep", tmp_path / "out")
    with pytest.raises(SystemExit) as exit_:
        study_main(["unfamiliar", str(tmp_path / "sweep"), "--out", str(tmp_path / "out")])
    assert exit_.value.code == 2


def test_study_runs_a_model_that_reads_the_handcrafted_costmap(bag_dataset, tmp_path):
    """The study feeds the network what it was trained on: a model with the handcrafted mu and
    sigma as inputs (12 channels) gets them appended (``sample_var_cvar``)."""
    from riskcvar.job import run
    from tests.conftest import tiny_train_config

    once = ("data.generate_if_missing=false", "run_name=hc", "trainer.max_epochs=1",
            "logger=none", "model.handcrafted_inputs=true", "test=false")  # fmt: skip
    run(tiny_train_config(bag_dataset, tmp_path / "run", *once))
    _sweep(tmp_path, tmp_path / "run" / "checkpoints" / "last.ckpt", bag_dataset)
    out = tmp_path / "out"
    assert study_main(["calibration", str(tmp_path / "sweep"), "--out", str(out), "--n", "1"]) == 0
    rows = pd.read_parquet(out / "rows.parquet")
    assert rows["implied_alpha_rand"].between(0, 1).all() and (rows["n_test"] > 0).all()


def test_calibrate_command_fits_a_file_from_the_first_samples(checkpoint, bag_dataset, tmp_path):
    out = tmp_path / "place.json"
    argv = [str(checkpoint), str(bag_dataset), "-o", str(out), "--first", "2", "-q"]
    assert calibrate_main(argv) == 0
    cal = load_calibration(out)
    assert cal.n_samples == 2 and (np.diff(cal.model_alphas) >= 0).all()
    assert str(bag_dataset) in cal.source
    with pytest.raises(SystemExit) as exit_:  # an environment the dataset lacks: one line
        calibrate_main([*argv[:4], "--environment", "nowhere"])
    assert exit_.value.code == 2 and not (tmp_path / "nowhere.json").exists()
