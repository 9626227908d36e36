"""The shipped default model (``riskcvar.shipped``, written by ``make ship``): its files are
the card's, it loads verified, maps the KITTI scans to finite costmaps in [0, 1], is what the
commands use without ``--model`` (and they say so), and -- slow -- still gives the card's
figures on ``data=tiny``'s held-out worlds."""

from __future__ import annotations

import hashlib
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from riskcvar import shipped
from riskcvar.deploy.deployed_rule import default_rule
from riskcvar.deploy.predictor import load_predictor
from riskcvar.grid import GridSpec

CARD = shipped.card()
SCANS = sorted((Path(__file__).parent / "fixtures" / "kitti").glob("*.bin"))


def test_the_card_names_the_shipped_files_and_their_digests():
    for name, digest in CARD["sha256"].items():
        path = shipped.SHIPPED / name
        assert hashlib.sha256(path.read_bytes()).hexdigest() == digest, name
    assert CARD["weights_sha256"] and CARD["model"] and CARD["data"] and CARD["seed"] is not None
    assert set(CARD["tables"]) == {"worlds", "id"}


def test_the_shipped_fallback_rule_is_the_cards_and_loads():
    rule = default_rule()
    assert rule is not None and CARD["fallback"]["file"] == shipped.RULE
    digest = hashlib.sha256((shipped.SHIPPED / shipped.RULE).read_bytes()).hexdigest()
    assert digest == CARD["fallback"]["sha256"] and rule.source == CARD["fallback"]["source"]
    assert rule.source.startswith("joint objective")  # what make sweep's report judges
    assert default_rule(Path("/nonexistent")) is None


def test_ship_puts_a_rule_beside_the_model_and_refuses_a_bad_one(tmp_path):
    """``riskcvar-ship --fallback RULE`` onto a shipped folder (a copy): the rule file, its
    digest in the card, a line in the model card; a file that is no rule changes nothing."""
    from riskcvar.commands.ship import main as ship_main
    from riskcvar.fallback import FallbackRule

    out = tmp_path / "shipped"
    out.mkdir()
    (out / shipped.CARD).write_bytes((shipped.SHIPPED / shipped.CARD).read_bytes())
    rule = FallbackRule((0.1, 0.9), (-3.0, -5.0), (1.0, 2.0), source="test rule")
    assert ship_main(["--fallback", str(rule.save(tmp_path / "r.json")), "--out", str(out)]) == 0
    assert default_rule(out) == rule
    info = shipped.card(out)
    assert info["fallback"]["source"] == "test rule"
    assert "test rule" in (out / "tables" / "model-card.md").read_text()
    before = (out / shipped.CARD).read_bytes(), (out / shipped.RULE).read_bytes()
    (tmp_path / "bad.json").write_text("{}")
    with pytest.raises(SystemExit) as err:
        ship_main(["--fallback", str(tmp_path / "bad.json"), "--out", str(out)])
    assert err.value.code == 2
    assert ((out / shipped.CARD).read_bytes(), (out / shipped.RULE).read_bytes()) == before


def test_default_model_picks_the_export_for_the_grid():
    own = GridSpec(CARD["grid"]["size"], CARD["grid"]["resolution"])
    assert shipped.default_model().name == "default.onnx"
    assert shipped.default_model(own).name == "default.onnx"
    assert shipped.default_model(GridSpec(400, 0.1)).name == "default_400.onnx"
    assert shipped.default_model(GridSpec(48, 0.25)).name == shipped.CHECKPOINT  # eager: any grid


def test_no_shipped_model_is_a_clear_refusal(tmp_path):
    with pytest.raises(shipped.NoShippedModel, match="give --model FILE"):
        shipped.default_model(directory=tmp_path)


@pytest.mark.parametrize("grid", [None, GridSpec(48, 0.25)], ids=["onnx", "checkpoint"])
def test_the_shipped_model_maps_the_kitti_scans_to_costmaps_in_0_1(grid):
    from riskcvar.cost.robot import with_kitti_sensor
    from riskcvar.deploy.risk_maps import risk_costmaps
    from riskcvar.deploy.robot import baseline_cost
    from riskcvar.deploy.sources import SensorPose, cloud_from_file

    pred = load_predictor(None)  # checksums verified on load
    if grid is not None:
        pred = load_predictor(None, replace(pred.mapping, grid=grid))
    assert pred.path == shipped.default_model(grid)
    cost = baseline_cost(pred, None)
    robot = replace(cost, robot=with_kitti_sensor(cost.robot))
    for scan in SCANS:
        cloud = cloud_from_file(scan, SensorPose.kitti()).cloud
        (result,) = risk_costmaps(cloud, pred, [0.9], robot)
        known = result.known
        assert known.mean() > 0.1
        for name in ("var", "cvar"):
            values = getattr(result, name)[known]
            assert np.isfinite(values).all() and values.min() >= 0 and values.max() <= 1, name
        assert (result.cvar[known] >= result.var[known] - 1e-6).all()


def test_riskcvar_costmap_without_model_uses_and_names_the_shipped_one(tmp_path, capsys):
    from riskcvar.commands import costmap

    assert costmap.main([str(SCANS[0]), "--kitti", "-o", str(tmp_path / "x.npz"), "--no-png"]) == 0
    err = capsys.readouterr().err
    assert "the shipped default model" in err and str(shipped.default_model()) in err
    with np.load(tmp_path / "x.npz") as z:
        assert np.isfinite(z["cvar"][z["known"]]).all()
        assert "model_cvar" in z.files and "fallback_weight" in z.files  # the shipped rule
    assert "fallback: the shipped rule" in err


@pytest.mark.slow
def test_the_shipped_checkpoint_gives_the_cards_data_tiny_figures(tmp_path):
    """Regenerates data=tiny (seeded) and tests the shipped checkpoint on its held-out worlds
    as ``make ship`` did: the figures agree with the card's within its stated tolerance."""
    from riskcvar.commands.ship import tiny_figures

    ckpt = tmp_path / "default.ckpt"
    shutil.copy(shipped.SHIPPED / shipped.CHECKPOINT, ckpt)
    fresh = tiny_figures(ckpt, tmp_path).set_index(["method", "alpha"])
    card = pd.DataFrame(CARD["tiny"]["rows"]).set_index(["method", "alpha"])
    assert len(card) >= 18 and fresh.index.equals(card.index)
    worst = (fresh[card.columns] - card).abs().max()
    assert (worst <= CARD["tiny"]["tolerance"]).all(), worst
