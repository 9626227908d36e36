"""ROS bags written from simulated scans (tests/sim_bag.py): reading scan windows, the costmap
command on a bag, and the import into a dataset that Dataset, the DataModule and training use.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pandas as pd
import pytest
from omegaconf import OmegaConf
from rosbags.typesys import Stores, get_typestore

from riskcvar.commands import costmap as costmap_cmd
from riskcvar.commands.import_bag import main as import_main
from riskcvar.conf_schemas import compose_config
from riskcvar.config import CONF_DIR, to_dataclass
from riskcvar.cost import CostConfig, costmap
from riskcvar.data.bag_import import BagImportConfig, import_bag, nominal_interaction
from riskcvar.data.config import data_config
from riskcvar.data.datamodule import CostmapDataModule
from riskcvar.data.store import Dataset, DatasetError
from riskcvar.data.writer import SAMPLE_ARRAYS
from riskcvar.deploy.predictor import load_predictor
from riskcvar.deploy.risk_maps import risk_costmap
from riskcvar.frames import pose_from_rpy, robot_frame
from riskcvar.io.odometry import Odometry
from riskcvar.io.pointcloud import PointCloud, aggregate
from riskcvar.io.ros_messages import BagError, decode_pointcloud2
from riskcvar.io.rosbag import BagConfig, BagLog
from riskcvar.mapping import MappingConfig, build_map
from riskcvar.sim.bag import T0, empty_bag, write_bag
from riskcvar.sim.sensors import LidarConfig
from tests.conftest import BAG_DRAWS

REPO_CONF = f"{CONF_DIR}/deploy/import_bag.yaml"


def direct_window(log, end: float, history: float = 2.0, stride: int = 2) -> PointCloud:
    """What a window must hold: the simulated scans aggregated directly (body frame, believed
    poses), as ``riskcvar.data.sample.cloud_of`` does."""
    newest_first = sorted(log.scans, key=lambda s: -s.time)
    newest = next(s for s in newest_first if s.time <= end + 1e-6)
    chosen = [s for s in newest_first if newest.time - history - 1e-6 <= s.time <= newest.time]
    chosen = chosen[::stride]
    scans = [PointCloud(s.xyz, s.intensity, None, s.ranges) for s in chosen]
    return aggregate(scans, [s.pose for s in chosen], chosen[0].pose, [s.time for s in chosen])


def _same_cloud(a: PointCloud, b: PointCloud) -> None:
    assert len(a) == len(b)
    np.testing.assert_allclose(a.xyz, b.xyz, atol=1e-4)
    np.testing.assert_allclose(a.ranges, b.ranges, atol=1e-4)
    np.testing.assert_allclose(a.age, b.age, atol=1e-4)
    np.testing.assert_allclose(a.intensity, b.intensity, atol=1e-6)


@pytest.mark.parametrize("fmt", ["sqlite3", "mcap", "ros1"])
def test_window_is_the_simulated_scans_aggregated(sim_log, sim_bag, tmp_path, fmt):
    bag = sim_bag if fmt == "sqlite3" else write_bag(tmp_path / "run", sim_log, fmt=fmt,
                                                       nan_points=5)  # fmt: skip
    with BagLog(bag) as log:  # the bag's only cloud and odometry topics; mount from /tf_static
        assert (log.cloud_topic, log.odom_topic) == ("/velodyne_points", "/odom")
        window = log.window_at(4.0)  # relative to the first scan (t = 1 s of the traverse)
    assert window.relative_time == pytest.approx(4.0, abs=1e-6)
    assert window.time == pytest.approx(T0 + 5.0, abs=1e-6)
    assert len(window.scans) == 11  # 2 s of 10 Hz scans, every 2nd
    assert window.dropped == 5 * 11  # the NaN points, counted
    assert window.sensor_height == pytest.approx(LidarConfig.mount_height, abs=0.05)
    _same_cloud(window.cloud(), direct_window(sim_log, 5.0))


def test_last_window_stride_and_history(sim_log, sim_bag):
    with BagLog(sim_bag, BagConfig(history_s=1.0, scan_stride=1)) as log:
        window = log.window_at()  # the last scan
    assert window.relative_time == pytest.approx(4.0, abs=1e-6) and len(window.scans) == 11
    _same_cloud(window.cloud(), direct_window(sim_log, 5.0, history=1.0, stride=1))


def test_windows_stream_every_period(sim_bag):
    with BagLog(sim_bag) as log:
        ends = [w.relative_time for w in log.windows([2.0, 2.05, 3.0, 3.5, 9.0], strict=False)]
    # 2.05 s has the same newest scan as 2.0 s (10 Hz): skipped; 9 s is after the last scan
    assert ends == pytest.approx([2.0, 3.0, 3.5], abs=1e-6)


def test_costmap_command_on_a_bag(sim_log, sim_bag, checkpoint, tmp_path, capsys):
    out = tmp_path / "bag.npz"
    costmap_cmd.main([str(sim_bag), "--model", str(checkpoint), "--time", "3.0", "--alpha", "0.5",
                      "--out", str(out)])  # fmt: skip
    err = capsys.readouterr().err
    assert "aggregated 11 scans" in err and "55 dropped with NaN/inf" in err
    z = np.load(out, allow_pickle=False)
    assert float(z["time"]) == pytest.approx(3.0, abs=1e-6)
    newest = next(s for s in sim_log.scans if abs(s.time - 4.0) < 1e-6)
    np.testing.assert_allclose(z["map_frame"], robot_frame(newest.pose), atol=1e-6)
    # the same as mapping the simulated scans directly and running the checkpoint on them,
    # with the cost's sensor height from the window's geometry
    with BagLog(sim_bag) as log:
        height = log.window_at(3.0).sensor_height
    cost = CostConfig(robot=replace(CostConfig().robot, sensor_height=height))
    pred = load_predictor(checkpoint)
    direct = risk_costmap(direct_window(sim_log, 4.0), pred, 0.5, cost)
    np.testing.assert_allclose(z["cvar"], direct.cvar, atol=1e-5)
    np.testing.assert_allclose(z["mu"], direct.mu, atol=1e-5)
    assert out.with_suffix(".png").stat().st_size > 10_000


# --- bad bags ---------------------------------------------------------------------------------


def test_empty_bag(tmp_path):
    with pytest.raises(BagError, match="empty"):
        BagLog(empty_bag(tmp_path / "empty"))


def test_missing_and_wrong_topics(sim_log, sim_bag, tmp_path):
    with pytest.raises(BagError, match=r"no topic '/points'.*/velodyne_points \(sensor_msgs"):
        BagLog(sim_bag, BagConfig(cloud_topic="/points"))
    with pytest.raises(BagError, match=r"'/odom' holds nav_msgs/msg/Odometry, not point cloud"):
        BagLog(sim_bag, BagConfig(cloud_topic="/odom"))
    no_odom = write_bag(tmp_path / "no_odom", sim_log, odometry=False)
    with pytest.raises(BagError, match="no odometry topic"):
        BagLog(no_odom)


def test_missing_extrinsic_and_time_out_of_range(sim_log, sim_bag, tmp_path):
    no_tf = write_bag(tmp_path / "no_tf", sim_log, tf_static=False)
    with BagLog(no_tf) as log, pytest.raises(BagError, match="--extrinsic"):
        log.window_at(2.0)
    mount = [*sim_log.mount, 0.0, 0.0, 0.0]  # given by hand, it gives the same cloud
    with BagLog(no_tf, BagConfig(extrinsic=mount)) as log:
        _same_cloud(log.window_at(4.0).cloud(), direct_window(sim_log, 5.0))
    with BagLog(sim_bag) as log, pytest.raises(BagError, match=r"after the last scan \(4.000 s\)"):
        log.window_at(7.5)
    with BagLog(sim_bag) as log, pytest.raises(BagError, match="no scan at or before"):
        log.window_at(-1.0)


def test_odometry_interpolates_and_refuses_gaps():
    poses = [pose_from_rpy((0, 0, 0), (0, 0, 0)), pose_from_rpy((2, 0, 0), (0, 0, 0.4))]
    odom = Odometry(np.array([10.0, 11.0]), np.array(poses), "bag:/odom", max_gap_s=0.6)
    mid = odom.at([10.5])[0]
    np.testing.assert_allclose(mid, pose_from_rpy((1, 0, 0), (0, 0, 0.2)), atol=1e-12)
    assert odom.distance_at([10.25])[0] == pytest.approx(0.5)
    with pytest.raises(BagError, match=r"bag:/odom: no odometry within 0.6 s of t = 12.000"):
        odom.at([12.0])


def test_bad_pointcloud2_messages(sim_bag):
    with BagLog(sim_bag) as log:
        msg = next(log._messages(log.cloud_topic))[0]
    msg.fields = [f for f in msg.fields if f.name != "z"]
    with pytest.raises(BagError, match=r"bag:/points: PointCloud2 has no field \['z'\]"):
        decode_pointcloud2(msg, "bag:/points")
    with BagLog(sim_bag) as log:
        msg = next(log._messages(log.cloud_topic))[0]
    msg.data = msg.data[:-10]
    with pytest.raises(BagError, match="truncated"):
        decode_pointcloud2(msg, "bag:/points")


# --- import -----------------------------------------------------------------------------------


def test_imported_samples_have_the_simulators_format(bag_dataset, sim_log, tiny_mapping):
    ds = Dataset(bag_dataset)
    assert ds.check() == [] and len(ds) == 3  # windows ending at 2, 3 and 4 s
    assert list(ds.manifest["time"]) == pytest.approx([2.0, 3.0, 4.0])
    assert set(ds.manifest["environment"]) == {"bag"}
    assert ds.config["label_draws"] == BAG_DRAWS and ds.config["grid"]["size"] == 32
    assert ds.config["source"]["cloud_topic"] == "/velodyne_points"
    for i, end in enumerate((3.0, 4.0, 5.0)):
        s = ds[i]
        assert set(s) == set(SAMPLE_ARRAYS)
        for name, (dtype, _, _) in SAMPLE_ARRAYS.items():
            assert s[name].dtype == np.dtype(dtype), name
        assert s["labels"].shape == (BAG_DRAWS, 32, 32)
        assert np.isnan(s["truth"]).all() and np.isnan(s["truth_elevation"]).all()
        np.testing.assert_array_equal(s["labels"][0], s["mu"])  # draw 0: the paper's label
        maps = build_map(direct_window(sim_log, end), tiny_mapping, 0.05)
        np.testing.assert_array_equal(s["known"], maps.elevation.known)
        np.testing.assert_allclose(s["features"], maps.features.astype(np.float16), atol=1e-3)
        mu = costmap(maps.elevation, maps.obstacles, CostConfig()).mu
        np.testing.assert_allclose(s["mu"], mu.astype(np.float16), atol=1e-3)
        np.testing.assert_allclose(s["interaction"][0], nominal_interaction(CostConfig()))
        assert (s["interaction"][1:] != s["interaction"][0]).all()  # drawn per label draw
    lab = ds[2]["labels"].astype(np.float32)[:, ds[2]["known"]]
    assert np.nanmax(np.abs(lab[1:] - lab[0])) > 0.05  # perturbed odometry / interaction


def test_import_is_deterministic_resumes_and_refuses_other_settings(
    sim_bag, bag_dataset, tiny_mapping, tmp_path
):
    cfg = BagImportConfig(label_draws=BAG_DRAWS, period_s=1.0)
    first = Dataset(bag_dataset).manifest
    again = import_bag(sim_bag, tmp_path / "again", cfg, tiny_mapping, progress=False)
    assert list(again["sha256"]) == list(first["sha256"])
    resumed = import_bag(sim_bag, tmp_path / "again", cfg, tiny_mapping, progress=False)
    assert list(resumed["sha256"]) == list(first["sha256"])
    other = BagImportConfig(label_draws=1, period_s=1.0)
    with pytest.raises(DatasetError, match="import, label_draws"):
        import_bag(sim_bag, tmp_path / "again", other, tiny_mapping, progress=False)


def test_training_uses_the_imported_bag(bag_run, bag_dataset):
    rows, out = bag_run
    dm = CostmapDataModule(root=str(bag_dataset), generate_if_missing=False)
    dm.setup()
    batch = next(iter(dm.train_dataloader()))
    assert batch["labels"].shape[1:] == (BAG_DRAWS, 32, 32) and batch["env"] == ["bag"]
    assert bool(batch["truth"].isnan().all())
    table = pd.read_parquet(out / "metrics.parquet")
    assert len(table) == len(rows) > 0 and set(table["method"]) == {"model", "handcrafted"}
    assert np.isfinite(table["implied_alpha"]).all()
    assert table["cvar_truth_mae"].isna().all()  # no truth on real data: NaN, no crash


def test_import_command_and_its_config(sim_bag, tmp_path, capsys):
    cfg = to_dataclass(BagImportConfig, OmegaConf.load(REPO_CONF))
    assert cfg == BagImportConfig()  # the YAML mirrors the dataclass
    root = tmp_path / "cli"
    import_main([str(sim_bag), str(root), "--config", REPO_CONF, "--mapping",
                 f"{CONF_DIR}/mapping/default.yaml", "--period", "1.5", "--environment", "lab",
                 "--label-draws", "2", "--stride", "1"])  # fmt: skip
    assert "2 samples in" in capsys.readouterr().out  # windows ending at 2 and 3.5 s
    ds = Dataset(root)
    assert set(ds.manifest["environment"]) == {"lab"} and list(ds.manifest["scans"]) == [21, 21]
    assert ds[0]["features"].shape == (10, 160, 160) and ds.config["import"]["period_s"] == 1.5
    with pytest.raises(SystemExit):
        import_main([str(sim_bag), str(tmp_path / "x"), "--cloud-topic", "/nope", "-q"])
    assert "no topic '/nope'" in capsys.readouterr().err


def test_data_bag_config_matches_the_imports_default_mapping():
    cfg = compose_config("train", ["data=bag"])
    assert cfg.data.generate_if_missing is False and cfg.data.root == "data/bag"
    assert data_config(cfg.data).mapping == MappingConfig()  # import_bag's default


def test_pointcloud2_layouts():
    """An organised (2 x 3), big-endian cloud with row padding, float64 x, y, z at odd offsets
    and a uint16 'reflectance' decodes to the points it holds."""
    types = get_typestore(Stores.ROS2_HUMBLE).types
    PF = types["sensor_msgs/msg/PointField"]
    xyz = np.arange(18, dtype=np.float64).reshape(6, 3) - 4.5
    refl = np.arange(6, dtype=np.uint16) * 100
    step, pad = 30, 6  # 3 x 8 bytes + 2 bytes + 4 unused; 6 bytes of padding per row
    row = np.zeros((2, 3 * step + pad), np.uint8)
    for i in range(6):
        r, c = divmod(i, 3)
        cell = row[r, c * step : (c + 1) * step]
        cell[:24] = np.frombuffer(xyz[i].astype(">f8").tobytes(), np.uint8)
        cell[24:26] = np.frombuffer(refl[i : i + 1].astype(">u2").tobytes(), np.uint8)
    fields = [PF(name="x", offset=0, datatype=PF.FLOAT64, count=1),
              PF(name="y", offset=8, datatype=PF.FLOAT64, count=1),
              PF(name="z", offset=16, datatype=PF.FLOAT64, count=1),
              PF(name="reflectance", offset=24, datatype=PF.UINT16, count=1)]  # fmt: skip
    header = types["std_msgs/msg/Header"](
        stamp=types["builtin_interfaces/msg/Time"](sec=1, nanosec=0), frame_id="os"
    )
    msg = types["sensor_msgs/msg/PointCloud2"](
        header=header, height=2, width=3, fields=fields, is_bigendian=True, point_step=step,
        row_step=3 * step + pad, data=row.reshape(-1), is_dense=True,
    )  # fmt: skip
    cloud = decode_pointcloud2(msg, "bag:/os")
    np.testing.assert_array_equal(cloud.xyz, xyz.astype(np.float32))
    np.testing.assert_array_equal(cloud.intensity, refl.astype(np.float32))
    msg.fields[3] = PF(name="reflectance", offset=24, datatype=9, count=1)
    with pytest.raises(BagError, match="unknown PointField datatype 9"):
        decode_pointcloud2(msg, "bag:/os")


def test_unreadable_bags(tmp_path):
    junk = tmp_path / "junk.bag"
    junk.write_bytes(b"#ROSBAG V1.0 but not really")
    with pytest.raises(BagError, match=f"{junk}: not a ROS 1 bag"):
        BagLog(junk)
    damaged = tmp_path / "damaged.bag"  # the header, then no index: rosbags' own error, in words
    damaged.write_bytes(b"#ROSBAG V2.0\n" + bytes(range(256)) * 8)
    with pytest.raises(BagError, match=f"{damaged}: cannot read the bag: its index") as err:
        BagLog(damaged)
    assert "codec" not in str(err.value)
    empty = tmp_path / "empty_ros2"
    empty.mkdir()
    (empty / "metadata.yaml").write_text("")
    with pytest.raises(BagError, match=r"not a ROS 2 bag \(its metadata.yaml"):
        BagLog(empty)
    with pytest.raises(FileNotFoundError, match="no bag at"):
        BagLog(tmp_path / "missing.bag")
