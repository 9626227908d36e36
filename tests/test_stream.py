"""``riskcvar.deploy.stream``, ``stream_command``, ``stream_inputs``: the Python stream (model
loaded once, one costmap per cloud) against ``riskcvar-costmap``'s costmaps, and ``riskcvar-
stream`` over a directory of the real KITTI scans and over a simulated bag's whole time range,
with its output bag read back."""

from __future__ import annotations

import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from riskcvar.commands.stream import main
from riskcvar.cost import CostConfig
from riskcvar.deploy.predictor import load_predictor
from riskcvar.deploy.risk_maps import risk_costmap
from riskcvar.deploy.ros_out import from_grid_map_data, stamp_parts, typestore
from riskcvar.deploy.sources import DROP_REASONS, SelfBox, SensorPose, cloud_from_file
from riskcvar.deploy.stream import STAGES, CostmapStream, StageTimer
from riskcvar.deploy.stream_inputs import Sample, levelled, prefetched
from riskcvar.io.readers import KITTI_BEAM_SPACING_DEG, read_points
from riskcvar.io.rosbag import BagLog
from riskcvar.lidar import lidar

KITTI = Path(__file__).parent / "fixtures" / "kitti"


def _kitti_cost(table: bool = False) -> CostConfig:
    """KITTI's sensor: its scalar beam spacing, or (``table``) the HDL-64E's elevations, as
    ``--kitti`` gives the command."""
    robot = replace(CostConfig().robot, sensor_height=1.73,
                    sensor_beam_spacing_deg=KITTI_BEAM_SPACING_DEG)  # fmt: skip
    if table:
        robot = replace(robot, sensor_beam_elevations_deg=lidar("hdl64e").elevations_deg)
    return replace(CostConfig(), robot=robot)


def _messages(path) -> dict[str, list]:
    out: dict[str, list] = {}
    with AnyReader([Path(path)], default_typestore=typestore(Path(path).suffix == ".bag")) as r:
        for con, ns, raw in r.messages():
            out.setdefault(con.topic, []).append((ns, r.deserialize(raw, con.msgtype)))
    return out


def test_stream_is_the_costmap_of_each_cloud(checkpoint):
    stream = CostmapStream(checkpoint, alpha=0.5, cost=_kitti_cost(), warmup=1)
    pred = load_predictor(checkpoint)
    for scan in ("000000", "000001", "000000"):
        raw = read_points(KITTI / f"{scan}.bin")  # the sensor's frame
        result = stream(raw, sensor_pose=SensorPose.kitti(), time=2.0, source=scan)
        loaded = cloud_from_file(KITTI / f"{scan}.bin", SensorPose.kitti())
        direct = risk_costmap(loaded.cloud, pred, 0.5, _kitti_cost())
        for name in ("var", "cvar", "mu", "sigma", "handcrafted_cvar", "elevation"):
            np.testing.assert_array_equal(getattr(result, name), getattr(direct, name), name)
        assert result.time == 2.0 and result.alpha_spec == "0.5"
    assert len(stream.timer) == 3
    ms = stream.timer.stage_ms()
    assert ms["segmentation"][0] > 0 and ms["network"][0] > 0 and ms["handcrafted"][0] > 0
    assert ms["compute"][0] < ms["total"][0]
    assert stream.timer.rate > 0
    with pytest.raises(ValueError, match="4 x 4"):
        stream(raw, sensor_pose=np.eye(3))


def test_stage_timer_leaves_out_the_warmup(monkeypatch):
    import riskcvar.deploy.stream as stream_module

    clock = iter(range(100))  # each sample ends one second after the one before
    monkeypatch.setattr(stream_module, "perf_counter", lambda: float(next(clock)))
    timer = StageTimer(warmup=2)
    for i in range(5):
        timer.add({"network": 0.01 * (i + 1), "read": 0.001})
    # the steady state is samples 3..5: wall time from the 2nd sample's end to the 5th's
    assert timer.rate == pytest.approx(3 / 3.0) and len(timer) == 5
    assert timer.stage_ms()["network"][0] == pytest.approx(40.0)
    assert timer.stage_ms()["network"][1] == pytest.approx(10.0)  # std of 30, 40, 50 ms
    assert timer.stage_ms()["compute"][0] == pytest.approx(40.0)  # reading is not compute
    assert timer.stage_ms()["total"][0] == pytest.approx(41.0)
    assert "steady-state rate" in timer.report() and all(s in timer.report() for s in STAGES)
    assert timer.cpu_ms >= 0 and "CPU time" in timer.report()
    one, two = StageTimer(warmup=0), StageTimer(warmup=0)
    for t in (one, two):
        sum(i * i for i in range(300_000))  # some CPU time
        t.add({})
    assert one.cpu_ms > 0 and one.cpu_bound_hz(2)[1] == pytest.approx(2 * one.cpu_bound_hz(2)[0])


def test_prefetched_keeps_order_and_raises_in_order():
    assert list(prefetched(iter(range(20)), depth=3)) == list(range(20))

    def broken():
        yield 1
        raise OSError("disk gone")

    got = []
    with pytest.raises(OSError, match="disk gone"):
        for x in prefetched(broken(), depth=2):
            got.append(x)
    assert got == [1]


def test_command_over_a_directory_of_scans(checkpoint, tmp_path, capsys):
    scans = tmp_path / "scans"
    scans.mkdir()
    names = []
    for i in range(4):  # the two real scans, twice each, in name order
        src = KITTI / f"00000{i % 2}.bin"
        names.append(f"{i:02d}_{src.stem}")
        shutil.copy(src, scans / f"{names[-1]}.bin")
    (scans / "notes.txt").write_text("not a scan")
    out, bag = tmp_path / "maps", tmp_path / "costmaps"
    main([str(scans), "--model", str(checkpoint), "--kitti", "--alpha", "0.5", "-o", str(out),
          "--ros-out", str(bag), "--period", "0.1", "--warmup", "1", "--grid-map-frame", "grid",
          "-q"])  # fmt: skip
    printed = capsys.readouterr().out
    assert "steady-state rate" in printed and "segmentation" in printed and "network" in printed
    assert sorted(p.stem for p in out.glob("*.npz")) == names
    pred = load_predictor(checkpoint)
    box = SelfBox.of_robot(CostConfig().robot)  # --self-box robot, the default
    msgs = _messages(bag)
    assert len(msgs["/riskcvar/cvar_050"]) == len(msgs["/riskcvar/grid_map"]) == 4
    assert [m.transforms[0].child_frame_id for _, m in msgs["/tf"]] == ["grid"] * 4
    assert {m.header.frame_id for _, m in msgs["/riskcvar/grid_map"]} == {"grid"}
    for i, name in enumerate(names):
        z = np.load(out / f"{name}.npz")
        loaded = cloud_from_file(scans / f"{name}.bin", SensorPose.kitti(), box)
        direct = risk_costmap(loaded.cloud, pred, 0.5, _kitti_cost(table=True))
        assert z["dropped_points"].tolist() == [loaded.counts.get(k, 0) for k in DROP_REASONS]
        np.testing.assert_array_equal(z["cvar"], direct.cvar)
        assert float(z["time"]) == pytest.approx(0.1 * i)
        np.testing.assert_array_equal(z["handcrafted_cvar"], direct.handcrafted_cvar)
        _, grid = msgs["/riskcvar/cvar_050"][i]
        assert grid.header.frame_id == "base_footprint"
        assert (grid.header.stamp.sec, grid.header.stamp.nanosec) == stamp_parts(0.1 * i)
        expected = np.where(direct.known, np.rint(100 * np.nan_to_num(direct.cvar)), -1)
        np.testing.assert_array_equal(np.asarray(grid.data).reshape(direct.known.shape), expected)


def test_command_over_a_bags_whole_range(checkpoint, sim_bag, tmp_path, capsys):
    bag_out = tmp_path / "costmaps.bag"  # ROS1
    main([str(sim_bag), "--model", str(checkpoint), "--alpha", "0.1", "0.9", "--period", "0.5",
          "--ros-out", str(bag_out), "--no-npz", "-q"])  # fmt: skip
    assert "steady-state rate" in capsys.readouterr().out
    with BagLog(sim_bag) as log:
        windows = list(log.windows(np.arange(2.0, 4.01, 0.5), strict=False))
        frame = log.world_frame
    pred = load_predictor(checkpoint)
    msgs = _messages(bag_out)
    assert frame == "odom" and len(windows) == 5
    assert [len(msgs[t]) for t in ("/riskcvar/cvar_010", "/riskcvar/cvar_090")] == [5, 5]
    for (_, gm), window in zip(msgs["/riskcvar/grid_map"], windows, strict=True):
        header = gm.info.header
        assert (header.stamp.sec, header.stamp.nanosec) == stamp_parts(window.time)
        assert header.frame_id == "odom"
        np.testing.assert_allclose([gm.info.pose.position.x, gm.info.pose.position.y],
                                   window.map_frame[:2, 3], atol=1e-9)  # fmt: skip
        cost = replace(CostConfig(), robot=replace(CostConfig().robot,
                                                   sensor_height=window.sensor_height))  # fmt: skip
        direct = risk_costmap(window.cloud(), pred, 0.9, cost)
        layers = dict(zip(gm.layers, gm.data, strict=True))
        n = direct.grid.size
        np.testing.assert_array_equal(from_grid_map_data(layers["cvar_090"].data, n), direct.cvar)
        np.testing.assert_array_equal(from_grid_map_data(layers["mu"].data, n), direct.mu)


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--time", "3"], "--start/--end"),
        (["--no-npz"], "write nothing"),
        (["--limit", "0"], "--limit"),
    ],
)
def test_bad_options(checkpoint, sim_bag, extra, message, capsys):
    with pytest.raises(SystemExit) as err:
        main([str(sim_bag), "--model", str(checkpoint), *extra])
    assert err.value.code == 2 and message in capsys.readouterr().err


def test_not_a_directory_of_scans(checkpoint, tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    for bad, message in ((tmp_path / "empty", "no point cloud files"),
                         (KITTI / "000000.bin", "takes a single file")):  # fmt: skip
        with pytest.raises(SystemExit):
            main([str(bad), "--model", str(checkpoint), "-o", str(tmp_path / "o")])
        assert message in capsys.readouterr().err


def test_bag_range_and_limit(checkpoint, sim_bag, tmp_path):
    out = tmp_path / "maps"
    main([str(sim_bag), "--model", str(checkpoint), "--start", "2.5", "--end", "3.5",
          "--period", "0.5", "-o", str(out), "--no-baseline", "-q"])  # fmt: skip
    names = sorted(p.stem for p in out.glob("*.npz"))
    assert names == ["run_t2.500", "run_t3.000", "run_t3.500"]
    z = np.load(out / "run_t3.000.npz")
    assert float(z["time"]) == pytest.approx(3.0) and "mu" not in z
    main([str(sim_bag), "--model", str(checkpoint), "--limit", "2", "-o", str(tmp_path / "two"),
          "-q", "--prefetch", "0"])  # fmt: skip
    assert len(list((tmp_path / "two").glob("*.npz"))) == 2


def test_a_failed_write_behind_stops_the_stream(checkpoint, tmp_path, capsys):
    scans = tmp_path / "scans"
    scans.mkdir()
    for name in ("a", "b", "c"):
        shutil.copy(KITTI / "000000.bin", scans / f"{name}.bin")
    out = tmp_path / "maps"
    (out / "b.npz").mkdir(parents=True)  # the second costmap cannot be written
    with pytest.raises(SystemExit) as err:
        main([str(scans), "--model", str(checkpoint), "--kitti", "-o", str(out), "-q"])
    line = capsys.readouterr().err
    assert err.value.code == 2 and "cannot write" in line and "b.npz: Is a directory" in line, line
    assert (out / "a.npz").is_file()


def test_level_auto_levels_every_sample_with_the_first_ones_ground():
    """A KITTI scan given 0.6 m for its 1.73 m sensor: ``levelled`` ("auto") lifts the cloud
    so the road is at z = 0 and the sensor height to the ground's, in every sample; "check"
    leaves the samples as they are."""
    loaded = cloud_from_file(KITTI / "000000.bin", SensorPose(z=0.6))
    given = SensorPose(z=0.6).matrix()
    samples = [Sample(loaded.cloud, "kitti", f"s{i}", i, i, None, 0.6, 0.0, given, {})
               for i in range(2)]  # fmt: skip
    same = list(levelled(samples, "check"))
    assert [s.cloud for s in same] == [s.cloud for s in samples]
    out = list(levelled(samples, "auto"))
    assert len(out) == 2
    for s in out:
        assert s.sensor_height == pytest.approx(1.73, abs=0.1)
        near = np.hypot(*s.cloud.xyz[:, :2].T) < 10
        assert np.median(s.cloud.xyz[near, 2]) == pytest.approx(0.0, abs=0.15)


def _scans(folder: Path, names: list[str]) -> Path:
    folder.mkdir()
    for i, name in enumerate(names):
        shutil.copy(KITTI / ("000000.bin" if i % 2 == 0 else "000001.bin"), folder / f"{name}.bin")
    return folder


def test_two_workers_write_what_one_writes(default_checkpoint, tmp_path):
    """Two clouds mapped at once (the default on 2 cores) give every npz one worker gives, bit
    for bit, and the uncompressed npz holds what a compressed one does."""
    scans = _scans(tmp_path / "scans", ["a", "b", "c", "d", "e"])
    outs = {}
    for workers, extra in ((1, ["--compress"]), (2, [])):
        outs[workers] = tmp_path / f"maps{workers}"
        args = [str(scans), "--model", str(default_checkpoint), "--kitti", "-o", str(outs[workers]),
                "--workers", str(workers), "--warmup", "0", "-q", *extra]  # fmt: skip
        assert main(args) == 0
    for name in "abcde":
        with np.load(outs[1] / f"{name}.npz") as one, np.load(outs[2] / f"{name}.npz") as two:
            assert sorted(one.files) == sorted(two.files)
            for key in one.files:
                np.testing.assert_array_equal(one[key], two[key], err_msg=f"{name}: {key}")
    assert (outs[2] / "a.npz").stat().st_size > (outs[1] / "a.npz").stat().st_size


def test_a_bad_cloud_mid_stream_ends_it_after_the_ones_before(checkpoint, tmp_path, capsys):
    scans = _scans(tmp_path / "scans", ["a", "b", "c", "d"])
    (scans / "c.bin").write_bytes(b"\0" * 15)  # not a whole number of points
    out = tmp_path / "maps"
    with pytest.raises(SystemExit) as err:
        main([str(scans), "--model", str(checkpoint), "--kitti", "-o", str(out), "--workers", "2",
              "-q"])  # fmt: skip
    assert err.value.code == 2 and "c.bin" in capsys.readouterr().err
    assert sorted(p.name for p in out.glob("*.npz")) == ["a.npz", "b.npz"]
