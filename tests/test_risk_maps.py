"""``riskcvar.deploy.risk_maps``: several alphas of one cloud, mapped once, give each alpha the
costmap a one-alpha call gives -- through the Python API, the stream and both commands -- while
the mapping, the handcrafted costmap and the unfamiliar score run once."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from riskcvar.commands.costmap import main as costmap_main
from riskcvar.commands.stream import main as stream_main
from riskcvar.cost import CostConfig
from riskcvar.deploy import risk_maps
from riskcvar.deploy.output import npz_names
from riskcvar.deploy.predictor import load_predictor
from riskcvar.deploy.risk_maps import risk_costmap, risk_costmaps
from riskcvar.deploy.sources import SensorPose, cloud_from_file
from riskcvar.deploy.stream import CostmapStream
from riskcvar.io.readers import KITTI_BEAM_SPACING_DEG, read_points
from tests.conftest import assert_same_arrays

KITTI = Path(__file__).parent / "fixtures" / "kitti"
ALPHAS = (0.1, "radial", 0.9)


def _kitti_cost() -> CostConfig:
    robot = replace(CostConfig().robot, sensor_height=1.73,
                    sensor_beam_spacing_deg=KITTI_BEAM_SPACING_DEG)  # fmt: skip
    return replace(CostConfig(), robot=robot)


def _counting(monkeypatch, owner, name: str) -> list[int]:
    """Count the calls of ``owner.name`` (still called through)."""
    calls, inner = [], getattr(owner, name)

    def counted(*args, **kwargs):
        calls.append(1)
        return inner(*args, **kwargs)

    monkeypatch.setattr(owner, name, counted)
    return calls


def test_each_alpha_is_the_one_alpha_costmap_and_the_cloud_is_mapped_once(checkpoint, monkeypatch):
    pred = load_predictor(checkpoint)
    cloud = cloud_from_file(KITTI / "000000.bin", SensorPose.kitti()).cloud
    want = [risk_costmap(cloud, pred, a, _kitti_cost(), source="s") for a in ALPHAS]
    maps = _counting(monkeypatch, risk_maps, "build_map")
    costs = _counting(monkeypatch, risk_maps, "costmap")
    passes = _counting(monkeypatch, pred, "var_cvar")
    scores = _counting(monkeypatch, pred, "unfamiliar_score")
    timings: dict[str, float] = {}
    got = risk_costmaps(cloud, pred, ALPHAS, _kitti_cost(), source="s", timings=timings)
    assert (len(maps), len(costs), len(scores), len(passes)) == (1, 1, 1, len(ALPHAS))
    assert [r.alpha_spec for r in got] == ["0.1", "radial", "0.9"]
    for g, w in zip(got, want, strict=True):
        assert_same_arrays(g.arrays(), w.arrays())
    assert not np.array_equal(got[0].cvar[got[0].known], got[2].cvar[got[2].known])
    for stage in ("segmentation", "elevation", "features", "handcrafted", "network"):
        assert timings[stage] > 0, stage
    with pytest.raises(ValueError, match="at least one alpha"):
        risk_costmaps(cloud, pred, [], _kitti_cost())


def test_stream_maps_a_cloud_once_for_its_alphas(checkpoint):
    """``CostmapStream.costmaps``: one timer sample per cloud, each result equal to the
    one-alpha call's (its drop counts included)."""
    stream = CostmapStream(checkpoint, alpha=0.5, cost=_kitti_cost(), warmup=0)
    raw = read_points(KITTI / "000001.bin")
    several = stream.costmaps(raw, SensorPose.kitti(), alphas=[0.5, 0.9], time=1.0, source="c")
    assert len(stream.timer) == 1
    for alpha, got in zip((0.5, 0.9), several, strict=True):
        one = stream(raw, SensorPose.kitti(), alpha=alpha, time=1.0, source="c")
        assert_same_arrays(got.arrays(), one.arrays())
    assert len(stream.timer) == 3


def test_commands_write_each_alpha_as_a_one_alpha_run(checkpoint, tmp_path, capsys):
    """``riskcvar-costmap --alpha 0.1 0.9`` and ``riskcvar-stream --alpha 0.1 0.9``: every
    npz holds, array for array, what the same command's one-alpha run writes. ``--level off``:
    the ground check's RANSAC (open3d's, threaded) differs from run to run in the 4th digit."""
    opts = ["--model", str(checkpoint), "--kitti", "--level", "off", "-q"]
    base = [str(KITTI / "000000.bin"), *opts, "--no-png"]
    scans = tmp_path / "scans"
    scans.mkdir()
    (scans / "a.bin").write_bytes((KITTI / "000000.bin").read_bytes())

    def stream(out: str, *alphas: str) -> None:
        stream_main([str(scans), *opts, "--alpha", *alphas, "-o", str(tmp_path / out),
                     "--warmup", "0"])  # fmt: skip

    costmap_main([*base, "--alpha", "0.1", "0.9", "-o", str(tmp_path / "two.npz")])
    stream("stream", "0.1", "0.9")
    assert sorted(p.name for p in (tmp_path / "stream").iterdir()) == ["a_a0.1.npz", "a_a0.9.npz"]
    assert not (tmp_path / "two.npz").exists()
    for alpha in ("0.1", "0.9"):
        costmap_main([*base, "--alpha", alpha, "-o", str(tmp_path / f"one_{alpha}.npz")])
        stream(f"stream_{alpha}", alpha)
        assert_same_arrays(dict(np.load(tmp_path / f"two_a{alpha}.npz")),
                           dict(np.load(tmp_path / f"one_{alpha}.npz")))  # fmt: skip
        assert_same_arrays(dict(np.load(tmp_path / "stream" / f"a_a{alpha}.npz")),
                           dict(np.load(tmp_path / f"stream_{alpha}" / "a.npz")))  # fmt: skip
    capsys.readouterr()
    with pytest.raises(SystemExit) as err:
        costmap_main([*base, "--alpha", "0.5", "0.50", "-o", str(tmp_path / "dup.npz")])
    assert err.value.code == 2 and "given twice" in capsys.readouterr().err


def test_npz_names():
    assert npz_names("scan", [0.9]) == ["scan.npz"]
    assert npz_names("scan", [0.1, "radial"]) == ["scan_a0.1.npz", "scan_aradial.npz"]
    with pytest.raises(ValueError, match="given twice"):
        npz_names("scan", [0.1, 0.1])
