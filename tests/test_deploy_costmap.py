"""``riskcvar-costmap`` and ``riskcvar-export`` on point cloud files: the real KITTI scans
(tests/fixtures/kitti, the Velodyne 1.73 m above the road), ONNX against the checkpoint, the
gaussian head through ONNX, sensor poses, and bad input."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import open3d as o3d
import pytest
import torch

from riskcvar.alpha import alpha_image, parse_alpha
from riskcvar.channels import VoxelSpec
from riskcvar.commands.costmap import main as costmap_main
from riskcvar.commands.export import main as export_main
from riskcvar.config import CONF_DIR
from riskcvar.cost import CostConfig
from riskcvar.deploy.onnx_file import export_checkpoint
from riskcvar.deploy.predictor import load_checkpoint, load_predictor
from riskcvar.deploy.sources import SensorPose, cloud_from_file
from riskcvar.grid import GridSpec
from riskcvar.io.pointcloud import to_robot_frame
from riskcvar.io.readers import KITTI_SENSOR_HEIGHT, read_points
from riskcvar.mapping import MappingConfig, build_map
from riskcvar.models.metadata import ModelFileError, load_section
from tests.helpers.tiny_models import saved_checkpoint

KITTI = Path(__file__).parent / "fixtures" / "kitti"
MAPPING = "conf/mapping/default.yaml"  # 160 x 160 at 0.25 m: the tiny model's cells, 40 m
GRID = GridSpec(160, 0.25)
ROAD_AHEAD = (4.0, 6.5, -1.5, 1.5)  # boxes of tests/test_kitti.py (x0, x1, y0, y1)
CAR = (7.0, 10.5, -3.8, -1.8)
WALL = (0.0, 10.0, 11.0, 12.5)


def _costmap(*argv) -> None:
    costmap_main([str(a) for a in argv])


def _box(z, box) -> np.ndarray:
    x, y = GridSpec(int(z["size"]), float(z["resolution"])).centres()
    x0, x1, y0, y1 = box
    return (x > x0) & (x < x1) & (y > y0) & (y < y1) & z["known"]


@pytest.fixture(scope="module")
def kitti_maps(checkpoint, tmp_path_factory):
    """Both KITTI scans through the checkpoint (at 160 x 160) and its ONNX export."""
    out = tmp_path_factory.mktemp("kitti")
    onnx = out / "model.onnx"
    export_main([str(checkpoint), "-o", str(onnx), "--grid-size", "160", "-q"])
    maps = {}
    for scan in ("000000", "000001"):
        for kind, model, extra in (("ckpt", checkpoint, ["--mapping", MAPPING]),
                                   ("onnx", onnx, [])):  # fmt: skip
            npz = out / f"{scan}_{kind}.npz"
            _costmap(KITTI / f"{scan}.bin", "--model", model, "--kitti", "--alpha", "0.9",
                     "-o", npz, *extra)  # fmt: skip
            maps[scan, kind] = np.load(npz, allow_pickle=False)
    return maps, onnx, out


@pytest.mark.parametrize("scan", ["000000", "000001"])
def test_kitti_costmap(kitti_maps, checkpoint, scan):
    z = kitti_maps[0][scan, "ckpt"]
    assert int(z["size"]) == 160 and float(z["resolution"]) == 0.25
    np.testing.assert_allclose(z["origin"], (-20.0, -20.0))
    assert str(z["alpha_spec"]) == "0.9" and np.all(z["alpha"] == np.float32(0.9))
    known = z["known"]
    assert 0.2 < known.mean() < 0.6
    for name in ("var", "cvar", "mu", "elevation"):
        assert np.isnan(z[name][~known]).all() and np.isfinite(z[name][known]).all(), name
    assert (z["cvar"][known] >= z["var"][known] - 1e-6).all()
    x, y = GRID.centres()
    assert abs(np.nanmedian(z["elevation"][np.hypot(x, y) < 6])) < 0.1  # the road is z = 0
    assert np.median(z["mu"][_box(z, ROAD_AHEAD)]) < 0.05  # the handcrafted baseline
    assert (z["mu"][_box(z, CAR)] > 0.9).mean() > 0.75
    assert (z["mu"][_box(z, WALL)] > 0.9).mean() > 0.9
    # the learned maps are the checkpoint's network on the mapping pipeline's features
    cloud = to_robot_frame(read_points(KITTI / f"{scan}.bin"), base_height=KITTI_SENSOR_HEIGHT)
    maps = build_map(cloud, MappingConfig(grid=GRID), 0.05, voxels=False)
    net = load_checkpoint(checkpoint).net
    with torch.no_grad():
        f = torch.from_numpy(maps.features)[None]
        m = torch.from_numpy(maps.elevation.known.astype(np.float32))[None, None]
        var, _ = net.var_cvar(f, m, torch.full_like(m, 0.9))
    np.testing.assert_allclose(z["var"][known], var[0, 0].numpy()[known], atol=1e-6)
    assert (kitti_maps[2] / f"{scan}_ckpt.png").stat().st_size > 20_000


@pytest.mark.parametrize("scan", ["000000", "000001"])
def test_onnx_gives_the_checkpoints_costmap(kitti_maps, scan):
    a, b = kitti_maps[0][scan, "ckpt"], kitti_maps[0][scan, "onnx"]
    np.testing.assert_array_equal(a["known"], b["known"])
    for name in ("var", "cvar"):
        np.testing.assert_allclose(b[name], a[name], atol=1e-4, equal_nan=True)
    np.testing.assert_allclose(b["mu"], a["mu"], atol=1e-6, equal_nan=True)


def test_onnx_metadata_and_radial_alpha(kitti_maps, checkpoint, tmp_path):
    onnx = kitti_maps[1]
    pred = load_predictor(onnx)  # the mapping comes from the file's metadata
    assert pred.mapping.grid == GRID and pred.head == "cvar" and pred.outputs == "var_cvar"
    ckpt = load_predictor(checkpoint, MappingConfig(grid=GRID))
    cloud = cloud_from_file(KITTI / "000000.bin", SensorPose.kitti()).cloud
    maps = build_map(cloud, pred.mapping, 0.05)
    img = alpha_image("radial", GRID)
    assert img[80, 80] > 0.99 and img[0, 80] < 0.01 and img[0, 0] == 0.0
    args = (maps.features, maps.elevation.known, img)
    for a, b in zip(pred.var_cvar(*args), ckpt.var_cvar(*args), strict=True):
        np.testing.assert_allclose(a, b, atol=1e-4)


TINY_UNET = {"pconv_unet": {"depth": 2, "widths": [4, 8], "kernels": [3, 3]}}
TINY_LINKNET = {
    "backbone": "linknet_voxel",
    "linknet_voxel": {"width_mult": 0.0625, "refine_channels": 4},
}
SMALL = MappingConfig(grid=GridSpec(48, 0.25), voxels=VoxelSpec(z_min=-1.0, z_max=2.0))


@pytest.mark.parametrize(
    ("name", "model"),
    [("gaussian", {"head": "gaussian", **TINY_UNET}), ("linknet", TINY_LINKNET)],
)
def test_other_heads_and_backbones_through_onnx(tmp_path, name, model):
    """The gaussian head exports its maps (ONNX has no Phi^-1) and the risk is applied
    outside; LinkNet takes the voxel grid. Both give the checkpoint's VaR / CVaR."""
    ckpt = saved_checkpoint(tmp_path / f"{name}.ckpt", model, SMALL)
    path, error = export_checkpoint(ckpt, tmp_path / f"{name}.onnx")
    assert error < 1e-4
    onnx, eager = load_predictor(path), load_predictor(ckpt)
    assert onnx.outputs == ("maps" if name == "gaussian" else "var_cvar")
    assert onnx.needs_voxels == eager.needs_voxels == (name == "linknet")
    cloud = cloud_from_file(KITTI / "000001.bin", SensorPose.kitti()).cloud
    maps = build_map(cloud, onnx.mapping, 0.05)
    for alpha in (0.1, 0.9, "radial"):
        img = alpha_image(alpha, onnx.mapping.grid)
        args = (maps.features, maps.elevation.known, img, maps.voxels)
        for a, b in zip(onnx.var_cvar(*args), eager.var_cvar(*args), strict=True):
            np.testing.assert_allclose(a, b, atol=1e-4)


def test_configs_from_checkpoints_and_datasets(checkpoint, bag_dataset, tiny_mapping, tmp_path):
    """Training records the data's mapping in the checkpoint; --mapping / --cost read a
    checkpoint, a dataset.yaml's section, or a conf file (which holds only what differs)."""
    assert load_checkpoint(checkpoint).mapping == tiny_mapping
    assert load_section(MappingConfig, checkpoint, "mapping") == tiny_mapping
    assert load_section(MappingConfig, bag_dataset / "dataset.yaml", "mapping") == tiny_mapping
    assert load_section(CostConfig, bag_dataset / "dataset.yaml", "cost") == CostConfig()
    assert load_section(CostConfig, CONF_DIR / "cost" / "spot.yaml", "cost") == CostConfig()
    assert load_section(MappingConfig, MAPPING, "mapping") == MappingConfig()
    robot = tmp_path / "robot.yaml"
    robot.write_text("robot: {max_step: 0.2}\n")  # a cost file given as --mapping
    assert load_section(CostConfig, robot, "cost").robot.max_step == 0.2
    with pytest.raises(ValueError, match="not a MappingConfig config"):
        load_section(MappingConfig, robot, "mapping")


def test_sensor_pose_levels_a_tilted_scan(checkpoint, tmp_path):
    """A flat floor seen by a sensor 0.8 m up, pitched 0.2 rad down and rolled 0.1 rad: with its
    pose the floor is z = 0; NaN points are dropped and counted."""
    rng = np.random.default_rng(0)
    xy = rng.uniform(-3.9, 3.9, (20_000, 2))
    floor = np.column_stack([xy, np.zeros(len(xy))])
    pose = SensorPose(0.2, 0.0, 0.8, 0.1, 0.2, 0.3)
    T = pose.matrix()
    sensor_xyz = (floor - T[:3, 3]) @ T[:3, :3]  # robot frame -> sensor frame
    sensor_xyz[:7] = np.nan
    np.savez(tmp_path / "tilted.npz", points=sensor_xyz.astype(np.float32))
    out = tmp_path / "tilted_costmap.npz"
    _costmap(tmp_path / "tilted.npz", "--model", checkpoint, "--sensor-pose", 0.2, 0.0, 0.8, 0.1,
             0.2, 0.3, "-o", out, "--no-png", "--alpha", "0.3")  # fmt: skip
    z = np.load(out)
    assert z["known"].mean() > 0.9  # 8 m grid of the tiny model, floor all over it
    assert np.abs(z["elevation"][z["known"]]).max() < 0.02
    assert np.nanmax(z["mu"]) < 0.05  # flat floor: cheap
    assert not (tmp_path / "tilted_costmap.png").exists()
    loaded = cloud_from_file(tmp_path / "tilted.npz", pose)
    assert loaded.points == 20_000 and loaded.dropped == 7


def test_sensor_height_default_and_kitti_preset():
    assert SensorPose().z == pytest.approx(0.6) and SensorPose.kitti().z == 1.73
    np.testing.assert_allclose(SensorPose(z=1.73).matrix(), SensorPose.kitti().matrix())
    with pytest.raises(ValueError, match="above the ground"):
        SensorPose(z=-0.5)


# --- bad input ----------------------------------------------------------------------------


def _error(capsys, *argv) -> str:
    with pytest.raises(SystemExit) as exc:
        _costmap(*argv)
    assert exc.value.code == 2
    return capsys.readouterr().err


def test_bad_point_cloud_files(checkpoint, tmp_path, capsys):
    data = (KITTI / "000000.bin").read_bytes()
    cut = tmp_path / "cut.bin"
    cut.write_bytes(data[: 1000 * 16 + 7])
    err = _error(capsys, cut, "--model", checkpoint, "--kitti")
    assert f"{cut}: 16007 bytes is not a whole number of KITTI points" in err
    f64 = tmp_path / "float64.bin"
    np.fromfile(KITTI / "000000.bin", "<f4").astype(np.float64).tofile(f64)
    assert f"{f64}:" in (err := _error(capsys, f64, "--model", checkpoint)) and "wrong dtype" in err
    text = tmp_path / "text.npz"
    np.savez(text, points=np.array([["a", "b", "c"]]))
    assert "points must be numeric" in _error(capsys, text, "--model", checkpoint)
    all_nan = tmp_path / "nan.npy"
    np.save(all_nan, np.full((10, 3), np.nan, np.float32))
    assert "no finite points" in _error(capsys, all_nan, "--model", checkpoint)
    assert "no point cloud file" in _error(capsys, tmp_path / "missing.pcd", "--model", checkpoint)
    err = _error(capsys, KITTI / "000000.bin", "--model", checkpoint, "--cloud-topic", "/p")
    assert "not a bag" in err


def test_alpha_out_of_range(checkpoint, capsys):
    assert parse_alpha("radial") == "radial" and parse_alpha("0.25") == 0.25
    for bad, why in (("1.5", r"alpha must lie in \[0, 1\]"), ("-0.1", r"lie in \[0, 1\]"),
                     ("high", "a number in"), ("nan", r"lie in \[0, 1\]")):  # fmt: skip
        with pytest.raises(ValueError, match=why):
            parse_alpha(bad)
    err = _error(capsys, KITTI / "000000.bin", "--model", checkpoint, "--alpha", "1.5")
    assert "argument --alpha: alpha must lie in [0, 1]" in err


def test_bad_model_files(checkpoint, tmp_path, capsys):
    junk = tmp_path / "junk.ckpt"
    junk.write_bytes(b"not a checkpoint")
    with pytest.raises(ModelFileError, match=f"{junk}: not a readable checkpoint"):
        load_predictor(junk)
    onnx_junk = tmp_path / "junk.onnx"
    onnx_junk.write_bytes(b"nope")
    with pytest.raises(ModelFileError, match="not a readable ONNX model"):
        load_predictor(onnx_junk)
    torchscript = tmp_path / "m.pt"
    torchscript.touch()
    err = _error(capsys, KITTI / "000000.bin", "--model", torchscript)
    assert "unknown model format '.pt'" in err
    small = tmp_path / "small.onnx"
    export_main([str(checkpoint), "-o", str(small), "-q"])  # 32 x 32, as trained
    with pytest.raises(ModelFileError, match="exported for a 32 x 32 grid"):
        load_predictor(small, MappingConfig(grid=GRID))


@pytest.mark.parametrize("suffix", [".pcd", ".ply", ".npz"])
def test_every_file_format_gives_the_same_cloud(tmp_path, suffix):
    raw = read_points(KITTI / "000000.bin")
    path = tmp_path / f"scan{suffix}"
    if suffix == ".npz":
        np.savez(path, points=np.column_stack([raw.xyz, raw.intensity]))
    else:
        pcd = o3d.t.geometry.PointCloud(o3d.core.Tensor(raw.xyz))
        pcd.point["intensity"] = o3d.core.Tensor(raw.intensity[:, None])
        o3d.t.io.write_point_cloud(str(path), pcd)
    a = cloud_from_file(path, SensorPose.kitti())
    b = cloud_from_file(KITTI / "000000.bin", SensorPose.kitti())
    assert a.points == b.points == len(raw) and a.dropped == 0
    np.testing.assert_allclose(a.cloud.xyz, b.cloud.xyz, atol=1e-5)
    np.testing.assert_allclose(a.cloud.intensity, b.cloud.intensity, atol=1e-6)


@pytest.mark.parametrize("components", [False, True])
def test_handcrafted_inputs_model_through_the_cli_and_onnx(tmp_path, components):
    """A model reading the handcrafted mu and sigma (and component costs) gets them from the
    CLI's cost config, in eager PyTorch and in ONNX alike; without a cost config it stops with
    a clear error."""
    model = {**TINY_UNET, "handcrafted_inputs": True, "support": [0.0, 1.0],
             "handcrafted_components": components}  # an untrained net  # fmt: skip
    ckpt = saved_checkpoint(tmp_path / "hc.ckpt", model, SMALL)
    path, error = export_checkpoint(ckpt, tmp_path / "hc.onnx")
    assert error < 1e-4
    maps = {}
    for kind, model in (("ckpt", ckpt), ("onnx", path)):
        npz = tmp_path / f"{kind}.npz"
        _costmap(KITTI / "000001.bin", "--model", model, "--kitti", "--alpha", "0.7", "-o", npz)
        maps[kind] = np.load(npz, allow_pickle=False)
        predictor = load_predictor(model)
        assert predictor.handcrafted_inputs and predictor.handcrafted_components == components
    known = maps["ckpt"]["known"]
    assert known.any() and np.isfinite(maps["ckpt"]["cvar"][known]).all()
    np.testing.assert_allclose(maps["onnx"]["cvar"][known], maps["ckpt"]["cvar"][known],
                               atol=1e-4)  # fmt: skip
    with pytest.raises(SystemExit):
        _costmap(KITTI / "000001.bin", "--model", ckpt, "--kitti", "--no-baseline", "-o",
                 tmp_path / "none.npz")  # fmt: skip
    assert not (tmp_path / "none.npz").exists()
