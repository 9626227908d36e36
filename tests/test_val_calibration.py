"""A run's own alpha recalibration (``val_calibration=true``): fitted on the validation split
after the fit, stored in ``calibration.json`` and the checkpoints (covered by the checksum),
applied in the run's test, in ``riskcvar-costmap`` and recorded by ``riskcvar-export``."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from riskcvar.calibrate import CALIBRATION_GRID, load_calibration, randomized_terms
from riskcvar.commands.export import main as export_main
from riskcvar.data.datamodule import CostmapDataModule, SampleSet
from riskcvar.deploy.predictor import load_checkpoint, load_predictor
from riskcvar.evaluate import TIE_TOLERANCE
from riskcvar.job import run
from riskcvar.models.checksum import WeightsChecksumError, attach_to_checkpoint
from riskcvar.models.metadata import CKPT_CALIBRATION
from riskcvar.training.val_calibration import sample_var, validation_calibration
from tests.conftest import tiny_train_config

TARGETS = np.round(np.arange(0.1, 0.91, 0.1), 2)


@pytest.fixture(scope="module")
def calibrated_run(tiny_dataset, tmp_path_factory):
    out = tmp_path_factory.mktemp("valcal")
    run(tiny_train_config(tiny_dataset, out, "run_name=valcal", "trainer.max_epochs=1",
                          "logger=none", "val_calibration=true"))  # fmt: skip
    return out


class SqrtQuantileNet(torch.nn.Module):
    """A stand-in network whose VaR, asked alpha, is the sqrt(alpha)-quantile of U(0, 1)
    labels: asked 0.49 it gives the 0.7-quantile."""

    handcrafted_inputs = needs_voxels = False

    def var_cvar(self, features, mask, alpha, voxels=None):
        var = torch.sqrt(alpha).expand(-1, -1, *features.shape[2:])
        return var, var


def _uniform_samples(n, rng, size=12, k=8):
    return [{"features": torch.zeros(10, size, size), "mask": torch.ones(1, size, size),
             "labels": torch.from_numpy(rng.uniform(size=(k, size, size)).astype(np.float32))}
            for _ in range(n)]  # fmt: skip


def _implied(net, samples, model_alphas):
    terms = [randomized_terms(s["labels"].numpy(), s["mask"][0].numpy(),
                              sample_var(net, s, model_alphas), TARGETS, TIE_TOLERANCE)
             for s in samples]  # fmt: skip
    return sum(b for b, _ in terms) / sum(n for _, n in terms)


def test_validation_calibration_recovers_a_known_miscalibration():
    rng = np.random.default_rng(0)
    net = SqrtQuantileNet()
    cal = validation_calibration(net, _uniform_samples(4, rng))
    assert cal.n_samples == 4 and cal.source == "validation split"
    np.testing.assert_allclose(cal(TARGETS), TARGETS**2, atol=0.02)  # the inverse of sqrt
    new = _uniform_samples(4, rng)
    assert np.abs(_implied(net, new, TARGETS) - TARGETS).max() > 0.2
    np.testing.assert_allclose(_implied(net, new, np.asarray(cal(TARGETS))), TARGETS, atol=0.02)
    with pytest.raises(ValueError, match="no validation samples"):
        validation_calibration(net, [])


def test_fitted_on_the_validation_split_and_stored(calibrated_run, tiny_dataset):
    cal = load_calibration(calibrated_run / "calibration.json")
    dm = CostmapDataModule(root=str(tiny_dataset), name="tiny")
    dm.setup()
    val = SampleSet(dm.data, dm.rows["val"])
    assert cal.n_samples == len(val) > 0 and cal.source == "validation split"
    assert json.loads((calibrated_run / "run.json").read_text())["calibration"] == \
        "validation split"  # fmt: skip
    ckpt = load_checkpoint(calibrated_run / "checkpoints" / "last.ckpt")
    assert ckpt.calibration == cal
    assert load_predictor(ckpt.path).calibration == cal  # deployment applies it by default
    assert np.all(np.diff(cal(np.asarray(CALIBRATION_GRID))) >= 0)


def test_fit_false_fits_it_for_a_finished_run(calibrated_run, tiny_dataset, tmp_path):
    out = tmp_path / "again"
    run(tiny_train_config(tiny_dataset, out, "run_name=valcal", "logger=none", "fit=false",
                          f"ckpt_path={calibrated_run / 'checkpoints' / 'last.ckpt'}",
                          "val_calibration=true"))  # fmt: skip
    assert load_calibration(out / "calibration.json") == load_calibration(
        calibrated_run / "calibration.json"
    )


def test_onnx_export_records_the_checkpoints_calibration(calibrated_run, tmp_path):
    ckpt = calibrated_run / "checkpoints" / "last.ckpt"
    onnx = tmp_path / "m.onnx"
    export_main([str(ckpt), "-o", str(onnx), "-q", "--no-check"])
    assert load_predictor(onnx).calibration == load_checkpoint(ckpt).calibration


def test_the_checksum_covers_the_calibration(calibrated_run, tmp_path):
    path = calibrated_run / "checkpoints" / "last.ckpt"
    ckpt = torch.load(path, map_location="cpu", weights_only=True)
    ckpt[CKPT_CALIBRATION]["model_alphas"] = [
        0.5 * a for a in ckpt[CKPT_CALIBRATION]["model_alphas"]
    ]
    torch.save(ckpt, tmp_path / "tampered.ckpt")
    with pytest.raises(WeightsChecksumError):
        load_checkpoint(tmp_path / "tampered.ckpt")
    with pytest.raises(ValueError, match="not a checkpoint entry"):
        attach_to_checkpoint(path, {"weights": 1}, tmp_path / "x.ckpt")
