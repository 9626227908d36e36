"""``experiments/calibration.py`` on a one-run sweep: the imported bag held out, the tiny
checkpoint, calibrated on its first samples."""

from __future__ import annotations

import numpy as np
import pandas as pd

from riskcvar.calibrate import load_calibration
from tests.experiment_scripts import load_experiment


def test_study_writes_tables_figures_and_files(checkpoint, bag_dataset, tmp_path):
    run = tmp_path / "sweep" / "0_holdout-bag"
    (run / ".hydra").mkdir(parents=True)
    (run / ".hydra" / "config.yaml").write_text(f"data:\n  holdout: bag\n  root: {bag_dataset}\n")
    (run / "checkpoints").mkdir()
    (run / "checkpoints" / "last.ckpt").write_bytes(checkpoint.read_bytes())
    (run / "metrics.parquet").write_bytes(b"")
    out = tmp_path / "out"
    study = load_experiment("calibration")
    assert study.main([str(tmp_path / "sweep"), "--out", str(out), "--n", "1", "2"]) == 0
    for name in ("summary.md", "calibration.png", "online.png", "bag_n1.json", "bag_n2.json"):
        assert (out / name).is_file(), name
    cal = load_calibration(out / "bag_n1.json")
    assert cal.n_samples == 1 and (np.diff(cal.model_alphas) >= 0).all()
    rows = pd.read_parquet(out / "rows.parquet")
    assert set(rows["method"]) == {"uncalibrated", "n=1", "n=2"}
    assert rows["implied_alpha_fine"].between(0, 1).all()
    online = pd.read_parquet(out / "online.parquet")
    assert online["step"].max() == 3 and online["running_implied"].between(0, 1).all()
    assert "Online: adaptive conformal inference" in (out / "summary.md").read_text()
