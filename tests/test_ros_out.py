"""``riskcvar.deploy.ros_out``: costmaps written as OccupancyGrid and GridMap messages, read back
with rosbags and compared value by value, with their headers and grid geometry."""

from __future__ import annotations

import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from riskcvar.deploy.result import RiskCostmap
from riskcvar.deploy.ros_out import (
    CostmapBagWriter,
    alpha_tag,
    from_grid_map_data,
    grid_map_data,
    occupancy_values,
    typestore,
)
from riskcvar.frames import invert, pose_from_quaternion, pose_from_rpy
from riskcvar.grid import GridSpec

GRID = GridSpec(8, 0.5)


def _costmap(alpha: float, seed: int = 0, frame: np.ndarray | None = None) -> RiskCostmap:
    rng = np.random.default_rng(seed)
    known = rng.random(GRID.shape) > 0.3
    nan = np.float32(np.nan)
    var = np.where(known, rng.random(GRID.shape, np.float32) * alpha, nan)
    cvar = np.where(known, np.minimum(var + 0.1, 1), nan).astype(np.float32)
    elevation = np.where(known, rng.normal(0, 0.1, GRID.shape), nan).astype(np.float32)
    mu = np.where(known, rng.random(GRID.shape, np.float32), nan)
    sigma = np.where(known, rng.random(GRID.shape, np.float32) * 0.2, nan)
    img = np.full(GRID.shape, alpha, np.float32)
    return RiskCostmap(GRID, str(alpha), img, var, cvar, known, elevation, mu, sigma, var, cvar,
                       np.eye(4) if frame is None else frame, 1.0, "scan", "model")  # fmt: skip


def _read(path, ros1=False) -> dict[str, list]:
    out: dict[str, list] = {}
    with AnyReader([path], default_typestore=typestore(ros1)) as reader:
        for con, ns, raw in reader.messages():
            out.setdefault(con.topic, []).append((ns, reader.deserialize(raw, con.msgtype)))
    return out


def test_layouts_and_values():
    a = np.arange(12, dtype=np.float32).reshape(3, 4)[:3, :3]
    # grid_map's cell (0, 0) is our last row's last column (+x, +y); column-major from there
    assert grid_map_data(a)[:3].tolist() == [a[2, 2], a[2, 1], a[2, 0]]
    np.testing.assert_array_equal(from_grid_map_data(grid_map_data(a), 3), a)
    known = np.array([[True, True, True, False]])
    v = occupancy_values(np.array([[0.0, 0.004, 1.0, np.nan]]), known)
    assert v.dtype == np.int8 and v.tolist() == [[0, 0, 100, -1]]
    assert (alpha_tag("0.9"), alpha_tag("0.05"), alpha_tag("radial")) == ("090", "005", "radial")


@pytest.mark.parametrize("ros1", [False, True])
def test_bag_holds_the_costmaps_exactly(tmp_path, ros1):
    frame = pose_from_rpy((3.0, -2.0, 0.4), (0.0, 0.0, 0.7))  # a bag's map frame in odom
    stamps = [1_700_000_000.123456789, 1_700_000_000.223456789]
    clouds = [[_costmap(a, seed, frame) for a in (0.1, 0.9)] for seed in (0, 1)]
    path = tmp_path / ("out.bag" if ros1 else "out")
    with CostmapBagWriter(path, "odom", topic_prefix="/robot/risk") as bag:
        for maps, stamp in zip(clouds, stamps, strict=True):
            bag.write(maps, stamp)
    with pytest.raises(FileExistsError):
        CostmapBagWriter(path)
    msgs = _read(path, ros1)
    assert sorted(msgs) == ["/robot/risk/cvar_010", "/robot/risk/cvar_090", "/robot/risk/grid_map"]
    for i, (maps, stamp) in enumerate(zip(clouds, stamps, strict=True)):
        sec, nsec = divmod(round(stamp * 1e9), 10**9)  # float seconds: ~0.2 us at 1.7e9 s
        assert abs(sec + 1e-9 * nsec - stamp) < 1e-6
        for m in maps:
            ns, grid = msgs[f"/robot/risk/cvar_{alpha_tag(m.alpha_spec)}"][i]
            assert ns == sec * 10**9 + nsec
            assert (grid.header.stamp.sec, grid.header.stamp.nanosec) == (sec, nsec)
            assert grid.header.frame_id == "odom"
            info = grid.info
            assert (info.width, info.height) == (8, 8) and info.resolution == pytest.approx(0.5)
            # row-major from (0, 0) at the origin: a cell's centre in odom is origin @ (x, y)
            o = info.origin
            origin = pose_from_quaternion(
                (o.position.x, o.position.y, o.position.z),
                (o.orientation.x, o.orientation.y, o.orientation.z, o.orientation.w),
            )
            np.testing.assert_allclose(invert(frame) @ origin[:, 3], [-2.0, -2.0, 0, 1],
                                       atol=1e-9)  # fmt: skip
            expected = np.where(m.known, np.rint(100 * np.nan_to_num(m.cvar)), -1)
            np.testing.assert_array_equal(np.asarray(grid.data).reshape(8, 8), expected)
        _, gm = msgs["/robot/risk/grid_map"][i]
        header = gm.info.header if ros1 else gm.header
        assert (header.stamp.sec, header.stamp.nanosec, header.frame_id) == (sec, nsec, "odom")
        assert list(gm.layers) == ["var_010", "cvar_010", "var_090", "cvar_090", "elevation",
                                   "mu", "sigma"]  # fmt: skip
        assert gm.info.length_x == gm.info.length_y == pytest.approx(4.0)
        p = gm.info.pose.position
        np.testing.assert_allclose([p.x, p.y, p.z], frame[:3, 3], atol=1e-12)
        assert [d.label for d in gm.data[0].layout.dim] == ["column_index", "row_index"]
        layer = dict(zip(gm.layers, gm.data, strict=True))
        ours = {"var_010": maps[0].var, "cvar_090": maps[1].cvar, "elevation": maps[0].elevation,
                "mu": maps[0].mu, "sigma": maps[0].sigma}  # fmt: skip
        for name, a in ours.items():
            np.testing.assert_array_equal(from_grid_map_data(layer[name].data, 8), a, name)


def test_file_costmap_is_in_the_robot_frame(tmp_path):
    with CostmapBagWriter(tmp_path / "out", storage="mcap") as bag:
        bag.write([_costmap(0.5)], float("nan"))  # a file: no stamp
    (ns, grid), = _read(tmp_path / "out")["/riskcvar/cvar_050"]  # fmt: skip
    assert ns == 0 and grid.header.frame_id == "base_footprint"
    assert (grid.info.origin.position.x, grid.info.origin.position.y) == (-2.0, -2.0)
    assert grid.info.origin.orientation.w == pytest.approx(1.0)


def test_bad_writes(tmp_path):
    with pytest.raises(ValueError, match="topic prefix"):
        CostmapBagWriter(tmp_path / "a", topic_prefix="risk")
    with CostmapBagWriter(tmp_path / "b") as bag:
        other = _costmap(0.5)
        other.source = "another scan"
        with pytest.raises(ValueError, match="one cloud"):
            bag.write([_costmap(0.1), other], 1.0)
        bad = _costmap(0.5)
        bad.cvar[bad.known] = 1.5
        with pytest.raises(
            ValueError, match=r"refusing to write .*cvar: 0 non-finite and \d+ outside"
        ):
            bag.write([bad], 1.0)
    assert "/riskcvar/cvar_050" not in _read(tmp_path / "b")


def test_ros1_definitions_match_ros():
    """ROS1 tools accept a connection only when its md5 is the message's own (grid_map_msgs'
    and nav_msgs' published sums)."""
    store = typestore(ros1=True)
    assert store.generate_msgdef("grid_map_msgs/msg/GridMap", ros_version=1)[1] == (
        "95681e052b1f73bf87b7eb984382b401"
    )
    assert store.generate_msgdef("nav_msgs/msg/OccupancyGrid", ros_version=1)[1] == (
        "3381f2d731d4076ec5c71b0759edbe4e"
    )


@pytest.mark.parametrize("ros1", [False, True])
def test_grid_map_in_its_own_frame_on_tf(tmp_path, ros1):
    frame = pose_from_rpy((3.0, -2.0, 0.4), (0.0, 0.0, 0.7))
    path = tmp_path / ("out.bag" if ros1 else "out")
    with CostmapBagWriter(path, "odom", grid_map_frame="risk_map") as bag:
        bag.write([_costmap(0.9, 0, frame)], 5.0)
    msgs = _read(path, ros1)
    (_, tf), = msgs["/tf"]  # fmt: skip
    (t,) = tf.transforms
    assert (t.header.frame_id, t.child_frame_id, t.header.stamp.sec) == ("odom", "risk_map", 5)
    q, v = t.transform.rotation, t.transform.translation
    T = pose_from_quaternion((v.x, v.y, v.z), (q.x, q.y, q.z, q.w))
    np.testing.assert_allclose(T, frame, atol=1e-12)
    (_, gm), = msgs["/riskcvar/grid_map"]  # fmt: skip
    header = gm.info.header if ros1 else gm.header
    assert header.frame_id == "risk_map" and gm.info.pose.orientation.w == pytest.approx(1)
    assert gm.info.pose.position.x == 0.0
    (_, grid), = msgs["/riskcvar/cvar_090"]  # fmt: skip
    assert grid.header.frame_id == "odom"  # the OccupancyGrid stays in the header frame
    with pytest.raises(ValueError, match="grid map's frame"):
        CostmapBagWriter(tmp_path / "x", "odom", grid_map_frame="odom")
