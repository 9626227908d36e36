"""Point cloud files in, robot frame out: formats, bad files, sanitising, poses, aggregation."""

import math
import warnings

import numpy as np
import open3d as o3d
import pytest

from riskcvar.frames import invert, pose_from_quaternion, pose_from_rpy, robot_frame, rpy_of
from riskcvar.io.pointcloud import PointCloud, aggregate, sanitize, transform
from riskcvar.io.readers import read_points

RNG = np.random.default_rng(0)
XYZ = RNG.uniform(-5, 5, (200, 3)).astype(np.float32)
INTENSITY = RNG.uniform(0, 1, 200).astype(np.float32)


def _write_open3d(path, ascii_: bool):
    pcd = o3d.t.geometry.PointCloud()
    pcd.point.positions = o3d.core.Tensor(XYZ)
    pcd.point.intensity = o3d.core.Tensor(INTENSITY[:, None])
    o3d.t.io.write_point_cloud(str(path), pcd, write_ascii=ascii_)
    return path


@pytest.mark.parametrize("suffix", [".pcd", ".ply"])
@pytest.mark.parametrize("ascii_", [False, True])
def test_pcd_and_ply_keep_intensity(tmp_path, suffix, ascii_):
    cloud = read_points(_write_open3d(tmp_path / f"c{suffix}", ascii_))
    np.testing.assert_allclose(cloud.xyz, XYZ, atol=1e-5)
    np.testing.assert_allclose(cloud.intensity, INTENSITY, atol=1e-5)


def test_kitti_bin_npz_npy(tmp_path):
    np.column_stack([XYZ, INTENSITY]).astype("<f4").tofile(tmp_path / "a.bin")
    cloud = read_points(tmp_path / "a.bin")
    np.testing.assert_array_equal(cloud.xyz, XYZ)
    np.testing.assert_array_equal(cloud.intensity, INTENSITY)
    np.savez(tmp_path / "b.npz", points=XYZ, age=np.arange(200.0))
    cloud = read_points(tmp_path / "b.npz")
    assert cloud.intensity is None and cloud.age[5] == 5.0
    np.savez(tmp_path / "c.npz", points=np.column_stack([XYZ, INTENSITY]))
    np.testing.assert_array_equal(read_points(tmp_path / "c.npz").intensity, INTENSITY)
    np.save(tmp_path / "d.npy", XYZ)
    np.testing.assert_array_equal(read_points(tmp_path / "d.npy").xyz, XYZ)


def _truncate(path, keep: float = 0.6):
    raw = path.read_bytes()
    path.write_bytes(raw[: int(len(raw) * keep)])
    return path


@pytest.mark.parametrize("name", ["c.pcd", "c.ply"])
@pytest.mark.parametrize("ascii_", [False, True])
def test_truncated_open3d_files_name_the_file(tmp_path, name, ascii_):
    path = _truncate(_write_open3d(tmp_path / name, ascii_))
    with pytest.raises(ValueError, match=name):
        read_points(path)


def test_malformed_files_name_the_file(tmp_path):
    bad = {
        "short.bin": b"\x00" * 30,  # not a multiple of 16 bytes
        "junk.pcd": b"hello world\n",
        "junk.ply": b"ply\nformat ascii 1.0\nend_header\n",
        "junk.npz": b"PK\x03\x04 not really a zip",
        "junk.txt": b"1 2 3\n",
    }
    for name, data in bad.items():
        (tmp_path / name).write_bytes(data)
        with pytest.raises(ValueError, match=name.replace(".", r"\.")):
            read_points(tmp_path / name)
    np.savez(tmp_path / "nokey.npz", xyz=XYZ)
    with pytest.raises(ValueError, match=r"nokey\.npz.*'points'"):
        read_points(tmp_path / "nokey.npz")
    np.savez(tmp_path / "shape.npz", points=XYZ[:, :2])
    with pytest.raises(ValueError, match=r"shape\.npz.*\(N, 3\)"):
        read_points(tmp_path / "shape.npz")
    with pytest.raises(FileNotFoundError, match=r"missing\.bin"):
        read_points(tmp_path / "missing.bin")


def test_sanitize_counts_what_it_drops():
    xyz = XYZ.copy()
    xyz[3, 0], xyz[7, 2], xyz[9, 1] = np.nan, np.inf, -np.inf
    intensity = INTENSITY.copy()
    intensity[11] = np.nan  # not measured: the point stays
    with pytest.warns(UserWarning, match="dropped 3 of 200 points"):
        clean = sanitize(PointCloud(xyz, intensity))
    assert len(clean) == 197 and np.isfinite(clean.xyz).all()
    assert np.isnan(clean.intensity).sum() == 1
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert sanitize(PointCloud(XYZ)) is not None  # clean input: no warning


def test_rpy_quaternion_inverse_and_transform():
    T = pose_from_rpy((1.0, 2.0, 3.0), (0.1, -0.2, 0.3))
    np.testing.assert_allclose(rpy_of(T), (0.1, -0.2, 0.3))
    half = 0.5 * math.pi / 2  # 90 deg about z
    Q = pose_from_quaternion((1.0, 0.0, 0.0), (0.0, 0.0, math.sin(half), math.cos(half)))
    np.testing.assert_allclose(Q, pose_from_rpy((1, 0, 0), (0, 0, math.pi / 2)), atol=1e-12)
    np.testing.assert_allclose(invert(T) @ T, np.eye(4), atol=1e-12)
    moved = transform(PointCloud(np.array([[1.0, 0.0, 0.0]]), intensity=[0.5]), Q)
    np.testing.assert_allclose(moved.xyz, [[1.0, 1.0, 0.0]], atol=1e-6)
    assert moved.intensity[0] == 0.5
    with pytest.raises(ValueError, match="quaternion"):
        pose_from_quaternion((0, 0, 0), (0, 0, 0, 0))
    with pytest.raises(ValueError, match="rigid"):
        transform(PointCloud(XYZ), np.diag([2.0, 1, 1, 1]))


def test_robot_frame_removes_roll_and_pitch_keeps_heading():
    pose = pose_from_rpy((5.0, -2.0, 1.6), (0.2, -0.15, 0.7))
    frame = robot_frame(pose, base_height=0.6)
    np.testing.assert_allclose(rpy_of(frame), (0.0, 0.0, 0.7), atol=1e-12)
    np.testing.assert_allclose(frame[:3, 3], (5.0, -2.0, 1.0))


def test_aggregate_two_scans_into_the_robot_frame():
    # A world point at (10, 0, 0) on the ground, seen by two sensors 0.6 m above the ground.
    p_world = np.array([10.0, 0.0, 0.0, 1.0])
    poses = [pose_from_rpy((0, 0, 0.6), (0, 0.1, 0)), pose_from_rpy((2, 1, 0.6), (0.05, 0, 0.4))]
    scans = [PointCloud((invert(T) @ p_world)[None, :3]) for T in poses]
    cloud = aggregate(scans, poses, poses[1], times=[0.0, 0.5], base_height=0.6)
    # robot frame: origin on the ground under the second sensor, x along its heading (0.4 rad)
    expected = pose_from_rpy((2, 1, 0), (0, 0, 0.4))
    np.testing.assert_allclose(
        cloud.xyz, np.repeat((invert(expected) @ p_world)[None, :3], 2, 0), atol=1e-5
    )
    np.testing.assert_allclose(cloud.age, [0.5, 0.0])
    np.testing.assert_allclose(cloud.ranges, [np.linalg.norm(s.xyz) for s in scans], rtol=1e-6)
    with pytest.raises(ValueError, match="2 scans but 1 poses"):
        aggregate(scans, poses[:1], poses[1])


def test_empty_cloud_and_bad_attribute_length():
    empty = PointCloud(np.zeros((0, 3)))
    assert len(empty) == 0 and len(aggregate([], [], np.eye(4))) == 0
    with pytest.raises(ValueError, match="intensity has 3 values for 200 points"):
        PointCloud(XYZ, intensity=[1, 2, 3])
