"""The training feature density travels with a checkpoint: covered by its checksum, scored by
``riskcvar-costmap`` into the npz, with a warning above the model's threshold."""

from __future__ import annotations

import json
import logging
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from riskcvar.commands.costmap import main as costmap_main
from riskcvar.commands.export import main as export_main
from riskcvar.cost import CostConfig, with_kitti_sensor
from riskcvar.data.datamodule import SampleSet
from riskcvar.data.store import Dataset
from riskcvar.deploy.deployed_rule import default_rule
from riskcvar.deploy.onnx_file import export_checkpoint
from riskcvar.deploy.predictor import load_checkpoint, load_predictor
from riskcvar.deploy.risk_maps import risk_costmap
from riskcvar.deploy.sources import SensorPose, cloud_from_file
from riskcvar.fallback import FallbackRule
from riskcvar.mapping import MappingConfig, build_map
from riskcvar.models.checksum import WeightsChecksumError, checkpoint_sha256
from riskcvar.models.metadata import (
    CKPT_CHECKSUM,
    CKPT_DENSITY,
    ONNX_DENSITY,
    ModelFileError,
    load_section,
)
from riskcvar.unfamiliar import (
    BOTTLENECK,
    INPUTS,
    FeatureDensity,
    attach_density,
    sample_vectors,
)
from tests.conftest import assert_same_arrays
from tests.helpers.onnx_metadata import onnx_props, with_onnx_props

KITTI = Path(__file__).parent / "fixtures" / "kitti" / "000000.bin"
MAPPING = "conf/mapping/default.yaml"


def _density(
    checkpoint: Path, bag_dataset: Path, threshold_quantile: float, features: str = INPUTS
) -> FeatureDensity:
    net = load_checkpoint(checkpoint).net
    data = Dataset(bag_dataset, verify=False)
    x = sample_vectors(net, SampleSet(data, np.arange(len(data))), features=features)
    d = FeatureDensity.fit(x, features=features)
    return d.with_threshold(d.score(x), threshold_quantile)


@pytest.fixture(scope="module")
def with_density(checkpoint, bag_dataset, tmp_path_factory):
    """The tiny checkpoint with a density of the bag's samples (all three: too few to split)."""
    d = _density(checkpoint, bag_dataset, 0.5)
    return attach_density(checkpoint, d, tmp_path_factory.mktemp("dens") / "m.ckpt"), d


def test_the_density_loads_and_the_checksum_covers_it(with_density, tmp_path):
    path, d = with_density
    loaded = load_checkpoint(path).density
    np.testing.assert_array_equal(loaded.precision, d.precision)
    assert loaded.threshold == d.threshold
    ckpt = torch.load(path, map_location="cpu", weights_only=True)
    ckpt[CKPT_DENSITY]["threshold"] = 1e9  # silence the warning by hand: refused
    torch.save(ckpt, tmp_path / "edited.ckpt")
    with pytest.raises(WeightsChecksumError, match=r"edited\.ckpt"):
        load_checkpoint(tmp_path / "edited.ckpt")
    ckpt[CKPT_DENSITY] = {"mean": [0.0], "precision": [[1.0, 2.0]]}
    ckpt[CKPT_CHECKSUM] = checkpoint_sha256(ckpt)  # a valid checksum over a malformed density
    torch.save(ckpt, tmp_path / "malformed.ckpt")
    with pytest.raises(ModelFileError, match=r"malformed\.ckpt.*do not fit"):
        load_checkpoint(tmp_path / "malformed.ckpt")


def test_the_onnx_checksum_covers_the_density(with_density, tmp_path):
    path, d = with_density
    onnx = export_checkpoint(path, tmp_path / "m.onnx", check=False)[0]
    assert load_predictor(onnx).density.threshold == d.threshold
    props = onnx_props(onnx)
    raised = json.loads(props[ONNX_DENSITY])
    raised["threshold"] = 1e9  # silence the unfamiliar-terrain warning by hand: refused
    edited = with_onnx_props(onnx, {**props, ONNX_DENSITY: json.dumps(raised)},
                             tmp_path / "edited.onnx")  # fmt: skip
    with pytest.raises(WeightsChecksumError, match=r"edited\.onnx: .* the metadata entry "
                       r"riskcvar\.feature_density \(edited, or copied"):  # fmt: skip
        load_predictor(edited)


def test_costmap_writes_the_score_and_warns(with_density, checkpoint, tmp_path, caplog):
    path, d = with_density
    common = [str(KITTI), "--model", str(path), "--kitti", "--no-png", "--mapping", MAPPING,
              "--no-baseline"]  # fmt: skip
    with caplog.at_level(logging.INFO, logger="riskcvar.deploy"):
        costmap_main([*common, "-o", str(tmp_path / "a.npz")])
    z = np.load(tmp_path / "a.npz")
    pred = load_predictor(path, load_section(MappingConfig, MAPPING, "mapping"))
    maps = build_map(cloud_from_file(KITTI, SensorPose.kitti()).cloud, pred.mapping, 0.05)
    expected = pred.unfamiliar_score(maps.features, maps.elevation.known)
    assert np.isfinite(expected) and float(z["unfamiliar_score"]) == pytest.approx(expected)
    assert float(z["unfamiliar_threshold"]) == pytest.approx(d.threshold)
    # a KITTI street is far from a simulated tunnel: above the median of the bag's own scores
    assert expected > d.threshold
    assert any("unfamiliar terrain" in r.message for r in caplog.records)
    # the same scan under a density whose threshold is above it: no warning
    quiet = attach_density(path, FeatureDensity.from_dict({**d.to_dict(),
                           "threshold": 2 * expected}), tmp_path / "q.ckpt")  # fmt: skip
    caplog.clear()
    with caplog.at_level(logging.INFO, logger="riskcvar.deploy"):
        costmap_main([*common[:2], str(quiet), *common[3:], "-o", str(tmp_path / "b.npz")])
    assert not any("unfamiliar terrain" in r.message for r in caplog.records)
    assert float(np.load(tmp_path / "b.npz")["unfamiliar_score"]) == pytest.approx(expected)
    # a model without a density writes NaN
    costmap_main([*common[:2], str(checkpoint), *common[3:], "-o", str(tmp_path / "c.npz")])
    assert np.isnan(float(np.load(tmp_path / "c.npz")["unfamiliar_score"]))


@pytest.mark.parametrize("features", [INPUTS, BOTTLENECK])
def test_onnx_export_carries_the_density_and_scores_alike(
    with_density, checkpoint, bag_dataset, tmp_path, features
):
    """An input-feature density needs no graph output; a bottleneck one (stored before) gets
    the ``bottleneck`` output and scores as eager PyTorch does."""
    path, d = with_density
    if features == BOTTLENECK:
        d = _density(checkpoint, bag_dataset, 0.5, BOTTLENECK)
        path = attach_density(checkpoint, d, tmp_path / "b.ckpt")
    onnx = tmp_path / "m.onnx"
    export_main([str(path), "-o", str(onnx), "--grid-size", "160", "-q"])  # parity checked
    pred = load_predictor(onnx)
    assert pred.density is not None and pred.density.threshold == d.threshold
    assert pred.density.features == features and pred.scored == (features == BOTTLENECK)
    eager = load_predictor(path, load_section(MappingConfig, MAPPING, "mapping"))
    maps = build_map(cloud_from_file(KITTI, SensorPose.kitti()).cloud, pred.mapping, 0.05)
    args = (maps.features, maps.elevation.known)
    assert pred.unfamiliar_score(*args) == pytest.approx(eager.unfamiliar_score(*args), rel=1e-4)
    alpha = np.full(pred.mapping.grid.shape, 0.9, np.float32)
    for a, b in zip(pred.var_cvar(*args, alpha), eager.var_cvar(*args, alpha), strict=True):
        np.testing.assert_allclose(a, b, atol=1e-4)
    plain = tmp_path / "plain.onnx"  # a checkpoint without a density: no output, no score
    export_main([str(checkpoint), "-o", str(plain), "--grid-size", "160", "-q"])
    p = load_predictor(plain)
    assert p.density is None and not p.scored and np.isnan(p.unfamiliar_score(*args))


def test_costmap_fallback_blend(with_density, checkpoint, tmp_path, capsys):
    """``var`` / ``cvar`` are the blend at the rule's weight (the shipped rule by default,
    ``--fallback RULE`` another), ``model_var`` / ``model_cvar`` the network's pair, which
    ``--no-fallback`` serves as ``var`` / ``cvar``."""
    path, _ = with_density
    common = [str(KITTI), "--model", str(path), "--kitti", "--no-png", "-q", "--mapping", MAPPING,
              "--alpha", "radial"]  # fmt: skip
    costmap_main([*common, "--no-fallback", "-o", str(tmp_path / "plain.npz")])
    plain = np.load(tmp_path / "plain.npz")
    assert "model_var" not in plain and "fallback_weight" not in plain
    r = float(plain["unfamiliar_score"]) / float(plain["unfamiliar_threshold"])
    lr = np.log(r)  # a rule whose weight runs from sigmoid(2) at alpha 0.1 to sigmoid(-2) at 0.9
    rule = FallbackRule((0.1, 0.9), (2 - lr, -2 - 2 * lr), (1.0, 2.0), source="test")
    rule_file = rule.save(tmp_path / "r.json")
    shipped = default_rule()
    runs = [("f", ["--fallback", str(rule_file)], rule)]
    if shipped is not None:
        runs.append(("d", [], shipped))
    for name, extra, used in runs:
        costmap_main([*common, *extra, "-o", str(tmp_path / f"{name}.npz")])
        z = np.load(tmp_path / f"{name}.npz")
        known = z["known"]
        w = used.weight(r, z["alpha"])  # radial alpha: a weight per cell
        np.testing.assert_allclose(z["fallback_weight"][known], w[known], rtol=1e-4, atol=1e-6)
        assert np.isnan(z["fallback_weight"][~known]).all()
        for risk in ("var", "cvar"):
            np.testing.assert_array_equal(z[f"model_{risk}"], plain[risk])
            want = (1 - w) * plain[risk] + w * z[f"handcrafted_{risk}"]
            np.testing.assert_allclose(z[risk][known], want[known], atol=1e-5)
        assert (z["cvar"][known] >= z["var"][known] - 1e-6).all()
    assert np.ptp(rule.weight(r, np.load(tmp_path / "f.npz")["alpha"])) > 0.1
    bad = [
        ([*common, "--no-baseline"], "handcrafted"),
        ([*common[:2], str(checkpoint), *common[3:]], "feature density"),
    ]
    for argv, msg in bad:
        with pytest.raises(SystemExit) as err:
            costmap_main([*argv, "--fallback", str(rule_file), "-o", str(tmp_path / "x.npz")])
        assert err.value.code == 2 and msg in capsys.readouterr().err
    with pytest.raises(SystemExit) as err:
        costmap_main(
            [*common, "--fallback", str(tmp_path / "none.json"), "-o", str(tmp_path / "y.npz")]
        )
    assert err.value.code == 2 and "none.json" in capsys.readouterr().err
    with pytest.raises(SystemExit) as err:  # one or the other
        costmap_main([*common, "--fallback", str(rule_file), "--no-fallback"])
    assert err.value.code == 2 and "not allowed with" in capsys.readouterr().err


def test_a_model_without_a_density_is_served_alone(checkpoint, tmp_path, caplog):
    """No unfamiliar score, no blend: the default rule is skipped, and the log says why."""
    with caplog.at_level(logging.INFO, logger="riskcvar.deploy"):
        costmap_main([str(KITTI), "--model", str(checkpoint), "--kitti", "--no-png",
                      "--mapping", MAPPING, "-o", str(tmp_path / "m.npz")])  # fmt: skip
    assert "model_var" not in np.load(tmp_path / "m.npz")
    assert any("no fallback" in r.getMessage() and "feature density" in r.getMessage()
               for r in caplog.records)  # fmt: skip


def test_stream_blends_like_the_costmap(with_density, tmp_path):
    """``CostmapStream(fallback=...)`` (and so ``riskcvar-stream --fallback``) gives the same
    blend as ``risk_costmap``: the option is not silently dropped."""
    from riskcvar.deploy.stream import CostmapStream

    path, _ = with_density
    mapping = load_section(MappingConfig, MAPPING, "mapping")
    pred = load_predictor(path, mapping)
    rule = FallbackRule((0.1, 0.9), (0.0, -1.0), (1.0, 2.0), source="test")
    stream = CostmapStream(pred, alpha=0.5, fallback=rule.save(tmp_path / "r.json"), warmup=1)
    cloud = cloud_from_file(KITTI, SensorPose.kitti()).cloud
    got = stream(cloud, sensor_height=SensorPose.kitti().z)
    want = risk_costmap(cloud, pred, 0.5, stream.cost_for(SensorPose.kitti().z), fallback=rule)
    assert got.model_cvar is not None
    np.testing.assert_array_equal(got.cvar, want.cvar)
    np.testing.assert_array_equal(got.model_cvar, want.model_cvar)
    np.testing.assert_array_equal(got.fallback_weight, want.fallback_weight)


def test_several_alphas_blend_as_one_alpha_calls(with_density, caplog):
    """``risk_costmaps`` with a fallback rule: every array of each alpha's result (the blend,
    its weight, the score) equals the one-alpha call's; the unfamiliar warning comes once."""
    from riskcvar.deploy.risk_maps import risk_costmaps

    path, _ = with_density
    pred = load_predictor(path, load_section(MappingConfig, MAPPING, "mapping"))
    rule = FallbackRule((0.1, 0.9), (0.0, -1.0), (1.0, 2.0), source="test")
    cloud = cloud_from_file(KITTI, SensorPose.kitti()).cloud
    cost = CostConfig(robot=with_kitti_sensor())
    score = risk_costmap(cloud, pred, 0.5, cost).unfamiliar_score
    pred.density = replace(pred.density, threshold=score / 2)  # unfamiliar, weights inside (0, 1)
    alphas = (0.1, "radial", 0.9)
    want = [risk_costmap(cloud, pred, a, cost, fallback=rule) for a in alphas]
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="riskcvar.deploy"):
        got = risk_costmaps(cloud, pred, alphas, cost, fallback=rule)
    assert sum("unfamiliar terrain" in r.getMessage() for r in caplog.records) == 1
    for g, w in zip(got, want, strict=True):
        assert g.model_cvar is not None and g.unfamiliar
        assert_same_arrays(g.arrays(), w.arrays())
    assert not np.array_equal(got[0].fallback_weight, got[2].fallback_weight, equal_nan=True)
