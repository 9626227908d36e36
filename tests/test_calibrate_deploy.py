"""A calibration file through the Python API, ONNX metadata and ``riskcvar-costmap`` /
``riskcvar-export --calibration``: the network runs at alpha' = calibration(alpha)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from riskcvar.calibrate import Calibration
from riskcvar.commands.costmap import main as costmap_main
from riskcvar.commands.export import main as export_main
from riskcvar.deploy.predictor import load_predictor
from riskcvar.deploy.sources import SensorPose, cloud_from_file
from riskcvar.mapping import MappingConfig, build_map
from riskcvar.models.metadata import load_section

KITTI = Path(__file__).parent / "fixtures" / "kitti" / "000000.bin"
MAPPING = "conf/mapping/default.yaml"
CAL = Calibration((0.3, 0.9), (0.1, 0.5), n_samples=5, source="test")


@pytest.fixture(scope="module")
def calibrated_onnx(checkpoint, tmp_path_factory):
    out = tmp_path_factory.mktemp("calibrated")
    cal = CAL.save(out / "cal.json")
    onnx = out / "model.onnx"
    export_main([str(checkpoint), "-o", str(onnx), "--grid-size", "160", "-q",
                 "--calibration", str(cal)])  # fmt: skip
    return onnx, cal, out


def test_onnx_metadata_round_trip_and_api(calibrated_onnx, checkpoint):
    onnx, _, _ = calibrated_onnx
    pred = load_predictor(onnx)
    assert pred.calibration == CAL
    plain = load_predictor(checkpoint, load_section(MappingConfig, MAPPING, "mapping"))
    assert plain.calibration is None
    maps = build_map(cloud_from_file(KITTI, SensorPose.kitti()).cloud, pred.mapping, 0.05)
    args = (maps.features, maps.elevation.known)
    shape = pred.mapping.grid.shape
    calibrated = pred.var_cvar(*args, np.full(shape, 0.9, np.float32))
    at_model_alpha = plain.var_cvar(*args, np.full(shape, 0.5, np.float32))
    uncalibrated = plain.var_cvar(*args, np.full(shape, 0.9, np.float32))
    for a, b, c in zip(calibrated, at_model_alpha, uncalibrated, strict=True):
        np.testing.assert_allclose(a, b, atol=1e-4)
        assert np.abs(a - c)[maps.elevation.known].max() > 1e-3  # it changes the map


def test_cli_applies_the_file(calibrated_onnx, checkpoint):
    _, cal, out = calibrated_onnx
    common = [str(KITTI), "--model", str(checkpoint), "--kitti", "--no-png", "-q",
              "--mapping", MAPPING, "--no-baseline"]  # fmt: skip
    costmap_main([*common, "--alpha", "0.9", "--calibration", str(cal), "-o", str(out / "c.npz")])
    costmap_main([*common, "--alpha", "0.5", "-o", str(out / "p.npz")])
    a, b = np.load(out / "c.npz"), np.load(out / "p.npz")
    np.testing.assert_allclose(a["cvar"], b["cvar"], atol=1e-5, equal_nan=True)


def test_cli_bad_calibration_file(checkpoint, tmp_path, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text('{"format": "riskcvar-calibration", "version": 1, "alphas": [0.5]}')
    with pytest.raises(SystemExit) as err:
        costmap_main([str(KITTI), "--model", str(checkpoint), "--kitti", "--calibration",
                      str(bad), "-o", str(tmp_path / "x.npz")])  # fmt: skip
    assert err.value.code == 2
    msg = capsys.readouterr().err
    assert str(bad) in msg and "model_alphas" in msg
