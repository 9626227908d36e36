"""The readers against issue 15's reproducers: every malformed class refused with its specific
message, every valid file (mixed PLY types, upper-case X Y Z, all PCD encodings) read to its
exact points; property tests (hypothesis) over generated and mutated files."""

import re

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from riskcvar.io.readers import read_points
from tests.helpers.malformed import (
    CLASSES,
    Case,
    pcd_valid,
    ply_valid,
    random_case,
    read_as_deployed,
    same_points,
)

SEEDS = (0, 1, 2)


def _outcome(case: Case, path) -> str:
    """Read as deployed: 'points' when the file's exact points came back, else the error."""
    try:
        cloud = read_as_deployed(path)
    except ValueError as err:
        assert str(path) in str(err), f"the error does not name the file: {err}"
        return str(err)
    assert same_points(case, cloud.xyz, cloud.intensity), f"{case.name}: wrong points"
    return "points"


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("name", sorted(CLASSES))
def test_each_reproducer_class(tmp_path, name, seed):
    case = CLASSES[name](np.random.default_rng(seed))
    got = _outcome(case, case.write(tmp_path))
    if case.error is None:  # a valid file: its exact points
        assert got == "points", f"{case.name} refused: {got}"
    elif got != "points":  # a truncated file may still hold all of its points (faces cut)
        assert re.search(case.error, got), f"{case.name}: {got}"
    else:
        assert "truncated" in case.name, f"{case.name} was accepted"


def test_named_reproducers(tmp_path):
    """The issue's own examples, with their exact messages."""
    head = ("VERSION 0.7\nFIELDS x y z intensity\nSIZE 4 4 4 4\nTYPE F F F F\nCOUNT -1 1 1 1\n"
            "WIDTH 3\nHEIGHT 1\nPOINTS 3\nDATA ascii\n")  # fmt: skip
    seg = tmp_path / "segfault.pcd"
    seg.write_text(head + "1 2 3 4\n5 6 7 8\n9 10 11 12\n")
    with pytest.raises(ValueError, match=r"segfault\.pcd: COUNT of field 'x' must not be negat"):
        read_points(seg)
    # float x, float y, double z: a valid PLY that corrupted open3d's heap
    xyz = np.array([[1.5, -2.25, 3.125], [4.0, 5.0, -6.5]])
    body = np.zeros(2, [("x", "<f4"), ("y", "<f4"), ("z", "<f8")])
    body["x"], body["y"], body["z"] = xyz.T
    ply = tmp_path / "mixed.ply"
    head = (b"ply\nformat binary_little_endian 1.0\nelement vertex 2\nproperty float x\n"
            b"property float y\nproperty double z\nend_header\n")  # fmt: skip
    ply.write_bytes(head + body.tobytes())
    np.testing.assert_array_equal(read_points(ply).xyz, xyz.astype(np.float32))
    # no z property: open3d read z from uninitialised memory
    (tmp_path / "noz.ply").write_text(
        "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\n"
        "end_header\n1 2\n"
    )
    with pytest.raises(ValueError, match=r"noz\.ply: no z field"):
        read_points(tmp_path / "noz.ply")
    # an N x 3 float32 .bin (N % 4 == 0) was read as N x 4
    three = tmp_path / "n3.bin"
    np.array([[1, -2, -1.7]] * 8, "<f4").tofile(three)
    with pytest.raises(ValueError, match=r"n3\.bin: .*negative reflectance.*N x 3"):
        read_points(three)


def test_binary_compressed_against_open3d(tmp_path):
    """open3d's own binary_compressed writer: our LZF reading gives its points exactly."""
    import open3d as o3d

    rng = np.random.default_rng(3)
    xyz = rng.uniform(-20, 20, (500, 3)).astype(np.float32)
    pcd = o3d.t.geometry.PointCloud()
    pcd.point.positions = o3d.core.Tensor(xyz)
    pcd.point.intensity = o3d.core.Tensor(rng.uniform(0, 1, (500, 1)).astype(np.float32))
    o3d.t.io.write_point_cloud(str(tmp_path / "c.pcd"), pcd, compressed=True)
    assert b"binary_compressed" in (tmp_path / "c.pcd").read_bytes()[:400]
    cloud = read_points(tmp_path / "c.pcd")
    np.testing.assert_array_equal(cloud.xyz, xyz)
    np.testing.assert_array_equal(cloud.intensity, pcd.point.intensity.numpy()[:, 0])


def test_physical_bounds_drop_and_refuse(tmp_path):
    """Part of the cloud at age -1e10: those points dropped and counted; most: refused."""
    from riskcvar.io.bounds import PhysicalBounds, check_cloud
    from riskcvar.io.pointcloud import PointCloud

    xyz = np.ones((10, 3), np.float32)
    age = np.zeros(10, np.float32)
    age[:3] = -1e10
    assert len(check_cloud(PointCloud(xyz, age=age), source="c.npz")) == 7
    age[:6] = -1e10
    with pytest.raises(ValueError, match=r"c\.npz: 6 of 10 points .*\(6 age"):
        check_cloud(PointCloud(xyz, age=age), source="c.npz")
    with pytest.raises(ValueError, match="must be finite and > 0"):
        PhysicalBounds(max_range=0)
    loose = PhysicalBounds(max_age=1e11)
    assert len(check_cloud(PointCloud(xyz, age=np.abs(age)), loose)) == 10


_SETTINGS = settings(
    max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)


@_SETTINGS
@given(seed=st.integers(0, 2**32 - 1))
def test_property_generated_files(tmp_path, seed):
    """Any generated case: its exact points, or a ValueError naming the file."""
    case = random_case(np.random.default_rng(seed))
    got = _outcome(case, case.write(tmp_path, "case"))
    assert got == "points" or case.error is not None, f"{case.name} refused: {got}"


@_SETTINGS
@given(
    seed=st.integers(0, 2**32 - 1),
    edits=st.lists(st.tuples(st.floats(0, 1), st.integers(0, 255)), min_size=1, max_size=4),
    cut=st.none() | st.floats(0, 1),
)
def test_property_mutated_files(tmp_path, seed, edits, cut):
    """Valid files with bytes overwritten and / or cut short: the reader refuses them with a
    ValueError naming the file or returns finite points within the physical bounds, of the
    header's count or fewer (dropped) -- never another exception, never garbage sizes."""
    rng = np.random.default_rng(seed)
    case = (pcd_valid if seed % 2 else ply_valid)(rng)
    data = bytearray(case.data)
    for where, byte in edits:
        data[int(where * (len(data) - 1))] = byte
    if cut is not None:
        data = data[: int(cut * len(data))]
    path = tmp_path / f"m{case.suffix}"
    path.write_bytes(bytes(data))
    try:
        cloud = read_as_deployed(path)
    except ValueError as err:
        assert str(path) in str(err)
        return
    assert len(cloud) * 3 <= len(data)  # a point takes at least 3 bytes in any encoding
    assert np.isfinite(cloud.xyz).all() and (np.abs(cloud.xyz) <= 1000).all()
