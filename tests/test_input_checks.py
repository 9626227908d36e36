"""Input checks of ``riskcvar-costmap`` on the real KITTI scans (the Velodyne 1.73 m above the
road): the ground near the robot against the sensor pose given (a wrong height warned about,
``--level auto`` recovering height, roll and pitch, also of scans tilted on purpose), points at
the sensor's origin and inside the robot's self box dropped and counted, and the LiDAR's beams
reaching the cost config."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import riskcvar
from riskcvar.commands.costmap import main as costmap_main
from riskcvar.commands.costmap import parser
from riskcvar.commands.inputs import cost_from_args
from riskcvar.cost import CostConfig, RobotSpec
from riskcvar.deploy.ground import fit_ground, level_angles, sensor_level
from riskcvar.deploy.sources import DROP_REASONS, SelfBox, SensorPose, parse_self_box
from riskcvar.frames import rotation
from riskcvar.io.readers import KITTI_SENSOR_HEIGHT, read_points
from riskcvar.lidar import LIDARS, VLP32C
from riskcvar.risk import gaussian_cvar

KITTI = Path(__file__).parent / "fixtures" / "kitti"
SCANS = ("000000", "000001")
#: roll, pitch (deg) of the sensor mounts tried on the real scans
TILTS = [(5.0, -3.0), (-12.0, 8.0), (25.0, 10.0)]


@pytest.fixture(scope="module", params=SCANS)
def scan(request) -> np.ndarray:
    return read_points(KITTI / f"{request.param}.bin").xyz.astype(np.float64)


def _road_level(xyz: np.ndarray) -> tuple[float, float]:
    """(roll, pitch) of a plain least-squares plane through every point 3..12 m from the sensor
    within 0.25 m of the road's nominal height: the ground the estimate sees, without the
    segmentation and RANSAC under test. On these scans it is rolled 1.4 deg: the lane falls
    to the left, a kerb rises on the right (the lane right under the car: 0.2..0.9 deg)."""
    p = xyz + np.array([0.0, 0.0, KITTI_SENSOR_HEIGHT])
    r = np.hypot(p[:, 0], p[:, 1])
    road = (r > 3) & (r < 12) & (np.abs(p[:, 2]) < 0.25)
    a, b, _ = np.linalg.lstsq(np.column_stack([p[road, :2], np.ones(road.sum())]), p[road, 2])[0]
    return level_angles(np.array([-a, -b, 1.0]) / math.hypot(a, b, 1.0))


def _level_with(xyz: np.ndarray, given: SensorPose):
    T = given.matrix()
    return sensor_level(T, fit_ground(xyz @ T[:3, :3].T + T[:3, 3]))


@pytest.mark.parametrize("height", [0.6, KITTI_SENSOR_HEIGHT, 3.0])
def test_ground_gives_the_kitti_sensors_height_and_level(scan, height):
    level = _level_with(scan, SensorPose(z=height))
    assert level.height == pytest.approx(KITTI_SENSOR_HEIGHT, abs=0.1)
    road_roll, road_pitch = _road_level(scan)
    assert math.degrees(abs(level.roll - road_roll)) < 1.0
    assert math.degrees(abs(level.pitch - road_pitch)) < 1.0
    assert abs(math.degrees(level.pitch)) < 1.0 and abs(math.degrees(level.roll)) < 3.0


@pytest.mark.parametrize("tilt", TILTS)
def test_ground_recovers_a_tilt_applied_to_the_real_scan(scan, tilt):
    """The scan as a sensor mounted at roll, pitch would see it (points ``R^T p``): the
    estimate is that mount composed with the untilted scan's own level, within 1 deg."""
    R = rotation(math.radians(tilt[0]), math.radians(tilt[1]), 0.0)
    untilted = _level_with(scan, SensorPose(z=0.6))
    up = R.T @ rotation(untilted.roll, untilted.pitch, 0.0).T @ [0.0, 0.0, 1.0]
    expected = np.degrees(level_angles(up))
    for given in (SensorPose(z=0.6), SensorPose(z=0.6, yaw=1.0)):
        level = _level_with(scan @ R, given)
        assert level.height == pytest.approx(KITTI_SENSOR_HEIGHT, abs=0.1)
        np.testing.assert_allclose(np.degrees([level.roll, level.pitch]), expected, atol=1.0)
        assert abs(math.degrees(level.roll) - tilt[0]) < 3.5  # the mount, give or take the road


def test_a_tunnels_walls_and_ceiling_are_not_its_floor():
    """A corridor 3 m wide, 2.5 m high and 24 m long whose walls hold 1.5x the floor's points
    each (a plain RANSAC plane takes a wall). Seen by a sensor 0.6 m up, pitched 10 deg and
    rolled -6 deg, given as level at 1.2 m: the floor gives its height, roll and pitch."""
    rng = np.random.default_rng(1)
    n = 20_000
    floor = np.column_stack([rng.uniform(-12, 12, n), rng.uniform(-1.5, 1.5, n), np.zeros(n)])
    walls = np.column_stack([rng.uniform(-12, 12, 3 * n), np.repeat([-1.5, 1.5], 3 * n // 2),
                             rng.uniform(0, 2.5, 3 * n)])  # fmt: skip
    ceiling = floor[: n // 2] + np.array([0.0, 0.0, 2.5])
    robot_xyz = np.vstack([floor, walls, ceiling]) + rng.normal(0, 0.01, (int(4.5 * n), 3))
    mount = SensorPose(z=0.6, roll=math.radians(-6), pitch=math.radians(10))
    T = mount.matrix()
    sensor_xyz = (robot_xyz - T[:3, 3]) @ T[:3, :3]
    level = _level_with(sensor_xyz, SensorPose(z=1.2))
    assert level.height == pytest.approx(0.6, abs=0.03)
    np.testing.assert_allclose(np.degrees([level.roll, level.pitch]), [-6, 10], atol=0.5)


def _plane_values(plane) -> tuple[float, ...]:
    """The plane's normal and offset, compared exactly (``repr`` of a float round-trips)."""
    return (*plane.normal.tolist(), plane.offset)


def test_the_same_cloud_gives_the_same_ground_bit_for_bit():
    """Seeded but threaded, open3d's RANSAC gave 4 to 7 different planes in 20 calls on a
    KITTI scan (offset spread 6e-3 m): eight calls, on the scan as it is and tilted, now agree
    exactly, and open3d's thread limit is as it was."""
    import open3d as o3d

    threads = o3d.utility.get_max_threads()
    xyz = read_points(KITTI / "000001.bin").xyz.astype(np.float64)
    for cloud in (xyz, xyz @ rotation(math.radians(-12), math.radians(8), 0.0)):
        planes = {_plane_values(fit_ground(cloud)) for _ in range(8)}
        assert len(planes) == 1
    assert o3d.utility.get_max_threads() == threads


def test_another_process_gives_the_same_ground_bit_for_bit():
    """What a second ``riskcvar-costmap`` run on the same file sees: a fresh process."""
    path = KITTI / "000000.bin"
    code = ("import numpy as np; from riskcvar.deploy.ground import fit_ground; "
            "from riskcvar.io.readers import read_points; "
            f"p = fit_ground(read_points({str(path)!r}).xyz.astype(np.float64)); "
            "print(repr((*p.normal.tolist(), p.offset)))")  # fmt: skip
    root = Path(riskcvar.__file__).parents[1]  # the same package in the other process
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         cwd=root)  # fmt: skip
    here = fit_ground(read_points(path).xyz.astype(np.float64))
    assert out.stdout.strip() == repr(_plane_values(here))


def test_an_open3d_without_a_thread_limit_is_named(monkeypatch):
    """Before 0.20 open3d cannot run its RANSAC on one thread: say so, not a varying plane."""
    import open3d as o3d

    monkeypatch.delattr(o3d.utility, "set_max_threads")
    with pytest.raises(RuntimeError, match=r"open3d >= 0\.20"):
        fit_ground(read_points(KITTI / "000000.bin").xyz)


def test_too_few_ground_points_give_no_estimate_and_level_auto_stops(checkpoint, tmp_path, capsys):
    floor = np.random.default_rng(0).uniform(-3, 3, (100, 3)) * np.array([1, 1, 0])
    assert fit_ground(floor) is None  # fewer than min_points (200)
    floor[:, 2] = -0.6  # in the sensor's frame, 0.6 m below it
    np.savez(tmp_path / "sparse.npz", points=floor.astype(np.float32))
    with pytest.raises(SystemExit) as exc:
        _costmap(tmp_path / "sparse.npz", "--model", checkpoint, "--level", "auto",
                 "-o", tmp_path / "out.npz")  # fmt: skip
    assert exc.value.code == 2 and "--level auto found no ground" in capsys.readouterr().err
    assert not (tmp_path / "out.npz").exists()


def _costmap(*argv) -> None:
    costmap_main([str(a) for a in argv])


def test_wrong_height_is_warned_and_level_auto_recovers_it(checkpoint, tmp_path, capsys):
    bin_ = KITTI / "000000.bin"
    runs = {}
    for name, pose in (("wrong", ["--sensor-height", "0.6"]), ("kitti", ["--kitti"]),
                       ("auto", ["--sensor-height", "0.6", "--level", "auto"])):  # fmt: skip
        out = tmp_path / f"{name}.npz"
        _costmap(bin_, "--model", checkpoint, *pose, "-o", out, "--no-png")
        runs[name] = (np.load(out, allow_pickle=False), capsys.readouterr().err)
    z, err = runs["wrong"]
    assert "disagrees with the sensor pose: height 0.60 m given, 1.7" in err
    assert str(z["level"]) == "check"
    given, ground = z["sensor_level"]
    np.testing.assert_allclose(given, [0.6, 0.0, 0.0])
    assert ground[0] == pytest.approx(KITTI_SENSOR_HEIGHT, abs=0.1)
    assert np.nanmedian(z["elevation"]) < -1.0  # the road 1.1 m below the robot's ground
    z, err = runs["kitti"]
    assert "disagrees" not in err and "as given" in err
    # the handcrafted VaR / CVaR are clamped to [0, 1] like the learned ones (the raw Gaussian
    # CVaR of a lethal cell with sigma > 0 exceeds 1)
    known = z["known"]
    raw = gaussian_cvar(z["mu"][known], z["sigma"][known], 0.9)
    assert raw.max() > 1.0
    np.testing.assert_allclose(z["handcrafted_cvar"][known], np.clip(raw, 0, 1), atol=1e-6)
    z, err = runs["auto"]
    assert "levelled with the ground: sensor pose" in err
    assert z["sensor_level"][1][0] == pytest.approx(KITTI_SENSOR_HEIGHT, abs=0.1)
    assert abs(np.nanmedian(z["elevation"])) < 0.05  # the road is z = 0 again
    # the map of that pose given by hand, unchecked
    height, roll, pitch = z["sensor_level"][1]
    out = tmp_path / "explicit.npz"
    _costmap(bin_, "--model", checkpoint, "--sensor-pose", 0, 0, height, roll, pitch, 0,
             "--level", "off", "-o", out, "--no-png")  # fmt: skip
    explicit = np.load(out, allow_pickle=False)
    assert (
        np.isnan(explicit["sensor_level"][1]).all() and "disagrees" not in capsys.readouterr().err
    )
    np.testing.assert_array_equal(z["known"], explicit["known"])
    np.testing.assert_allclose(z["elevation"], explicit["elevation"], atol=1e-4)


def test_origin_and_self_box_points_are_dropped_and_counted(checkpoint, tmp_path, capsys):
    """53,364 no-returns at exactly (0, 0, 0) (what an Ouster writes) and a mast of 3,000
    points inside the self box, added to a real scan: both dropped and counted, and the
    costmap is the clean scan's."""
    raw = read_points(KITTI / "000001.bin")
    rng = np.random.default_rng(0)
    mast = rng.uniform([-0.3, -0.2, 0.2], [0.3, 0.2, 1.4], (3000, 3)) - [0, 0, 1.73]
    xyz = np.vstack([raw.xyz, np.zeros((53_364, 3)), mast]).astype(np.float32)
    intensity = np.concatenate([raw.intensity, np.zeros(53_364 + 3000)]).astype(np.float32)
    dirty = tmp_path / "dirty_scan.npz"
    np.savez(dirty, points=np.column_stack([xyz, intensity]))
    box = ["--self-box", "-0.6", "0.6", "-0.4", "0.4", "0.1", "1.5"]
    maps = {}
    for name, path in (("dirty", dirty), ("clean", KITTI / "000001.bin")):
        out = tmp_path / f"{name}.npz"
        _costmap(path, "--model", checkpoint, "--kitti", *box, "-o", out, "--no-png")
        maps[name] = np.load(out, allow_pickle=False)
    err = capsys.readouterr().err
    assert "53,364 origin, 3,000 self_box" in err
    assert list(maps["dirty"]["dropped_reasons"]) == list(DROP_REASONS)
    dropped = dict(zip(DROP_REASONS, maps["dirty"]["dropped_points"], strict=True))
    clean = dict(zip(DROP_REASONS, maps["clean"]["dropped_points"], strict=True))
    assert dropped["origin"] == 53_364 and clean["origin"] == 0
    assert dropped["self_box"] - clean["self_box"] == 3000
    for name in ("var", "cvar", "mu", "known"):
        np.testing.assert_array_equal(maps["dirty"][name], maps["clean"][name])


def test_self_box_options():
    robot = parse_self_box(["robot"], RobotSpec())  # Spot: 1.1 x 0.5 x 0.8 m, 5 cm margin
    assert (robot.x_min, robot.x_max, robot.y_max, robot.z_min, robot.z_max) == pytest.approx(
        (-0.6, 0.6, 0.3, 0.05, 0.85))  # fmt: skip
    assert parse_self_box(["none"], None).empty
    assert not SelfBox.none().inside(np.zeros((1, 3), np.float32)).any()
    assert parse_self_box(["-1", "1", "-1", "1", "0", "2"], None) == SelfBox(-1, 1, -1, 1, 0, 2)
    with pytest.raises(ValueError, match="six numbers"):
        parse_self_box(["1", "2"], None)
    with pytest.raises(ValueError, match="min <= max"):
        SelfBox(1, -1, 0, 1, 0, 1)


def _robot(*argv):
    args = parser().parse_args(["x.bin", "--model", "m.ckpt", *argv])
    return cost_from_args(args, 0.8, CostConfig()).robot


def test_lidar_options_reach_the_cost_config(capsys):
    assert _robot("--lidar", "VLP32C").sensor_beam_elevations_deg == VLP32C
    assert _robot("--kitti").beams == LIDARS["hdl64e"].elevations_deg
    assert _robot("--beam-elevations-deg=-2,0,2").beams == (-2.0, 0.0, 2.0)
    assert _robot("--kitti", "--beam-spacing-deg", "0.4").beams == 0.4
    assert _robot().beams == 2.0 and _robot().sensor_height == 0.8
    for bad, why in (
        (["--lidar", "vlp64"], "unknown LiDAR preset"),
        (["--beam-elevations-deg", "1,x"], "numbers in degrees"),
        (["--lidar", "vlp16", "--beam-spacing-deg", "2"], "not allowed with"),
    ):
        with pytest.raises(SystemExit):
            parser().parse_args(["x.bin", "--model", "m.ckpt", *bad])
        assert why in capsys.readouterr().err


def test_bag_windows_are_checked_and_levelled(sim_bag, checkpoint, tmp_path, capsys):
    """A simulated robot log: its mount (/tf_static) agrees with the ground; a base frame
    claimed 0.5 m above the ground (it is a footprint frame) is warned about, and --level auto
    puts the ground back at z = 0."""
    maps = {}
    for name, extra in (("right", []), ("wrong", ["--base-height", "0.5"]),
                        ("auto", ["--base-height", "0.5", "--level", "auto"])):  # fmt: skip
        out = tmp_path / f"{name}.npz"
        _costmap(sim_bag, "--model", checkpoint, "--time", "3.0", *extra, "-o", out, "--no-png")
        maps[name] = (np.load(out, allow_pickle=False), capsys.readouterr().err)
    right, err = maps["right"]
    assert "disagrees" not in err and "0 origin, 0 self_box" in err
    truth = right["sensor_level"][0]
    assert right["sensor_level"][1] == pytest.approx(truth, abs=0.05)
    wrong, err = maps["wrong"]
    assert "disagrees with the sensor pose: height" in err
    assert wrong["sensor_level"][0][0] == pytest.approx(truth[0] + 0.5, abs=1e-6)
    auto, _ = maps["auto"]
    assert auto["sensor_level"][1][0] == pytest.approx(truth[0], abs=0.05)
    both = auto["known"] & right["known"]
    assert both.mean() > 0.3
    assert np.abs(auto["elevation"][both] - right["elevation"][both]).mean() < 0.03
    np.testing.assert_allclose(auto["map_frame"][2, 3], right["map_frame"][2, 3], atol=0.05)
