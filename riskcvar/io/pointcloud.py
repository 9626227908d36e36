"""Point clouds: the ``PointCloud`` type, file readers, sanitising, scan aggregation.

A file is read in its own (sensor) frame; ``aggregate`` brings scans, with their poses
(``riskcvar.frames``), into the robot frame that everything downstream (``riskcvar.mapping``,
``riskcvar.cost``) works in.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from riskcvar.frames import check_pose, invert, robot_frame

#: Where a point array lies inside a ``.npz`` file: (N, 3) xyz or (N, 4) xyz + intensity.
NPZ_KEY = "points"
#: Optional per-point arrays a ``.npz`` may hold next to ``points``.
NPZ_OPTIONAL = ("intensity", "age", "ranges")
#: Attribute names (lower case) that PCD / PLY writers use for LiDAR intensity.
INTENSITY_NAMES = ("intensity", "intensities", "reflectance", "remission", "scalar_intensity")
SUFFIXES = (".bin", ".pcd", ".ply", ".npz", ".npy")
#: KITTI's Velodyne HDL-64E: 1.73 m above the road, about 0.4 deg between its beams.
KITTI_SENSOR_HEIGHT = 1.73
KITTI_BEAM_SPACING_DEG = 0.4


@dataclass
class PointCloud:
    """Points with optional per-point attributes (all float32, one value per point).

    ``intensity``: the sensor's return strength (KITTI reflectance 0..1), None when absent.
    ``age``: seconds since the point was measured (aggregated scans: older points weigh less in
    the obstacle channel and carry more odometry drift), None for "now".
    ``ranges``: the sensor-to-point range at measurement (m), which drives the point's height
    noise; ``aggregate`` fills it, and where it is None the mapping uses the distance from the
    robot.
    """

    xyz: np.ndarray
    intensity: np.ndarray | None = None
    age: np.ndarray | None = None
    ranges: np.ndarray | None = field(default=None)

    def __post_init__(self) -> None:
        self.xyz = np.ascontiguousarray(self.xyz, dtype=np.float32).reshape(-1, 3)
        n = len(self.xyz)
        for name in ("intensity", "age", "ranges"):
            value = getattr(self, name)
            if value is None:
                continue
            value = np.ascontiguousarray(value, dtype=np.float32).reshape(-1)
            if len(value) != n:
                raise ValueError(f"PointCloud.{name} has {len(value)} values for {n} points")
            setattr(self, name, value)

    def __len__(self) -> int:
        return len(self.xyz)

    def select(self, index: np.ndarray) -> PointCloud:
        """The points at ``index`` (a boolean mask or integer indices), attributes included."""
        return PointCloud(
            self.xyz[index],
            None if self.intensity is None else self.intensity[index],
            None if self.age is None else self.age[index],
            None if self.ranges is None else self.ranges[index],
        )

    @staticmethod
    def concat(clouds: Sequence[PointCloud]) -> PointCloud:
        """One cloud of all points; an attribute survives where every cloud has it."""
        if not clouds:
            return PointCloud(np.zeros((0, 3), np.float32))
        out = {}
        for name in ("intensity", "age", "ranges"):
            values = [getattr(c, name) for c in clouds]
            have = [v is not None for v in values]
            if all(have):
                out[name] = np.concatenate(values)
            elif any(have):
                warnings.warn(
                    f"PointCloud.concat: '{name}' is missing from {have.count(False)} of "
                    f"{len(clouds)} clouds; it is dropped",
                    stacklevel=2,
                )
        return PointCloud(np.concatenate([c.xyz for c in clouds]), **out)


# ---------------------------------------------------------------------------------------------
# reading


def read_points(path: str | Path, *, key: str = NPZ_KEY) -> PointCloud:
    """Read a point cloud file, in its own (sensor) frame.

    * ``.bin``: KITTI Velodyne, N x 4 little-endian float32 (x, y, z, reflectance).
    * ``.pcd`` / ``.ply``: ``riskcvar.io.pcd`` / ``riskcvar.io.ply``, which check the header
      against the data before numpy parses it; an ``intensity`` field survives (also read
      under the names in ``INTENSITY_NAMES``).
    * ``.npz``: array ``key`` (default ``points``) of shape (N, 3) or (N, 4) (4th column:
      intensity), optionally ``intensity``, ``age`` and ``ranges`` arrays of N values.
    * ``.npy``: one (N, 3) or (N, 4) array.

    A missing file raises FileNotFoundError; a truncated, malformed or unsupported file raises
    ValueError naming the file. NaN / inf points are kept: ``sanitize`` drops them, counted.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no point cloud file at {path}")
    suffix = path.suffix.lower()
    if suffix == ".bin":
        return _read_kitti(path)
    if suffix in (".pcd", ".ply"):
        return _read_columns(path)
    if suffix in (".npz", ".npy"):
        return _read_numpy(path, key)
    raise ValueError(f"{path}: unsupported point cloud format '{suffix}' (use one of {SUFFIXES})")


def _read_kitti(path: Path) -> PointCloud:
    size = path.stat().st_size
    if size % 16:
        raise ValueError(
            f"{path}: {size} bytes is not a whole number of KITTI points (N x 4 float32 = 16 "
            "bytes each): truncated or not a KITTI .bin file"
        )
    data = np.fromfile(path, dtype="<f4").reshape(-1, 4)
    _check_float32(path, data)
    negative = int((data[:, 3] < 0).sum())
    if negative:  # reflectance is >= 0: an N x 3 file read as N x 4 puts coordinates there
        raise ValueError(
            f"{path}: {negative} points have negative reflectance when read as KITTI x, y, z, "
            "reflectance: not N x 4 float32 (an N x 3 file?)"
        )
    return PointCloud(data[:, :3], intensity=data[:, 3])


#: No LiDAR coordinate lies beyond 100 km or, unless exactly 0, within a micrometre of 0: values
#: outside mean the bytes are not float32 (float32 data saved as float64 reads as ~1e-19, 2, 4e19).
_ABSURD_RANGE = (1e-6, 1e5)


def _check_float32(path: Path, data: np.ndarray) -> None:
    """Refuse a .bin whose bytes are not float32 points (float64, integers): read as float32
    their coordinates are mostly absurd (``_ABSURD_RANGE``, NaN). A few NaN points of a real
    scan are fine (``sanitize`` drops them, counted)."""
    xyz = data[:, :3]
    if not len(xyz):
        return
    with np.errstate(invalid="ignore", over="ignore"):
        mag = np.abs(xyz)
        lo, hi = _ABSURD_RANGE
        absurd = ~np.isfinite(xyz) | (mag > hi) | ((mag > 0) & (mag < lo))
    share = float(absurd.any(axis=1).mean())
    if share > 0.5:
        raise ValueError(
            f"{path}: {share:.0%} of the points have absurd coordinates when read as KITTI "
            "float32 x, y, z, reflectance: wrong dtype (float64 or integer data?)"
        )


def _from_array(path: Path, points: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
    if points.ndim != 2 or points.shape[1] not in (3, 4):
        raise ValueError(f"{path}: points must be (N, 3) or (N, 4), got shape {points.shape}")
    if not np.issubdtype(points.dtype, np.number):
        raise ValueError(f"{path}: points must be numeric, got dtype {points.dtype}")
    return points[:, :3], (points[:, 3] if points.shape[1] == 4 else None)


def _read_numpy(path: Path, key: str) -> PointCloud:
    from riskcvar.io.numpy_files import read_npy, read_npz  # headers checked against sizes

    if path.suffix.lower() == ".npy":
        xyz, intensity = _from_array(path, read_npy(path))
        return PointCloud(xyz, intensity)
    extra = read_npz(path, key, NPZ_OPTIONAL)
    xyz, intensity = _from_array(path, extra.pop(key))
    if intensity is not None and "intensity" in extra:
        raise ValueError(f"{path}: intensity given twice ((N, 4) '{key}' and 'intensity')")
    if intensity is not None:
        extra["intensity"] = intensity
    try:
        return PointCloud(xyz, **extra)
    except ValueError as err:
        raise ValueError(f"{path}: {err}") from err


def _read_columns(path: Path) -> PointCloud:
    """A PCD or PLY file through the validating readers of ``riskcvar.io`` (never open3d,
    whose readers trust the header: a bad COUNT can crash the process)."""
    from riskcvar.io.pcd import read_pcd
    from riskcvar.io.ply import read_ply

    columns = read_pcd(path) if path.suffix.lower() == ".pcd" else read_ply(path)
    xyz = np.column_stack([columns["x"], columns["y"], columns["z"]])
    intensity = next((columns[a] for a in INTENSITY_NAMES if a in columns), None)
    with np.errstate(over="ignore"):  # doubles beyond float32 become inf: dropped, counted
        return PointCloud(xyz, intensity)


def drop_nonfinite(cloud: PointCloud) -> tuple[PointCloud, int]:
    """The cloud without points that have a NaN / inf coordinate or attribute, and how many
    went (for callers that report the count themselves)."""
    keep = np.isfinite(cloud.xyz).all(axis=1)
    for value in (cloud.intensity, cloud.age, cloud.ranges):
        if value is not None:
            keep &= np.isfinite(value)
    dropped = int(len(keep) - keep.sum())
    return (cloud.select(keep) if dropped else cloud), dropped


def sanitize(cloud: PointCloud, *, source: str = "point cloud") -> PointCloud:
    """Drop points with a NaN / inf coordinate or attribute, warning how many went."""
    clean, dropped = drop_nonfinite(cloud)
    if dropped:
        warnings.warn(
            f"{source}: dropped {dropped} of {len(cloud)} points with NaN/inf values", stacklevel=2
        )
    return clean


# ---------------------------------------------------------------------------------------------
# scans in the robot frame


def transform(cloud: PointCloud, T: np.ndarray) -> PointCloud:
    """The cloud with its points mapped by pose ``T`` (``x' = R x + t``), attributes kept."""
    T = check_pose(T, "T")
    xyz = cloud.xyz.astype(np.float64) @ T[:3, :3].T + T[:3, 3]
    return replace(cloud, xyz=xyz.astype(np.float32))


def aggregate(
    scans: Sequence[PointCloud],
    poses: Sequence[np.ndarray],
    robot_pose: np.ndarray,
    times: Sequence[float] | None = None,
    *,
    base_height: float = 0.0,
    now: float | None = None,
) -> PointCloud:
    """Scans (each in its sensor frame, at ``world_T_sensor`` pose) in the robot frame.

    ``robot_pose`` is ``world_T_base`` now, ``base_height`` the height of its origin above the
    ground (0 for a footprint frame; 1.73 m for KITTI's Velodyne as the "robot"). The world
    frame must be gravity-aligned (z up), as odometry with an IMU is. ``ranges`` are the
    points' distances from their sensor; ``age = now - time`` of each scan (``now`` defaults to
    the latest time; a scan's own per-point age adds to it). One scan with its pose also covers
    "a file and the sensor pose": ``aggregate([cloud], [T], T, base_height=h)``.
    """
    if len(scans) != len(poses):
        raise ValueError(f"aggregate: {len(scans)} scans but {len(poses)} poses")
    if times is not None and len(times) != len(scans):
        raise ValueError(f"aggregate: {len(scans)} scans but {len(times)} times")
    to_robot = invert(robot_frame(robot_pose, base_height))
    if times is not None:
        t = np.asarray(times, dtype=np.float64)
        now = float(t.max()) if now is None and len(t) else now
        ages = now - t if len(t) else t
        if (ages < 0).any():
            raise ValueError(f"aggregate: scan times after now={now}: {t[ages < 0]}")
    out = []
    for i, (scan, pose) in enumerate(zip(scans, poses, strict=True)):
        moved = transform(scan, to_robot @ check_pose(pose, f"poses[{i}]"))
        ranges = scan.ranges if scan.ranges is not None else np.linalg.norm(scan.xyz, axis=1)
        age = None
        if times is not None:
            age = np.full(len(scan), ages[i], np.float32)
            if scan.age is not None:
                age += scan.age
        elif scan.age is not None:
            age = scan.age
        out.append(replace(moved, ranges=ranges, age=age))
    return PointCloud.concat(out)


def to_robot_frame(
    cloud: PointCloud, sensor_pose: np.ndarray | None = None, *, base_height: float = 0.0
) -> PointCloud:
    """One scan (sensor frame) in the robot frame, the sensor at ``sensor_pose`` (world_T_sensor,
    identity by default) taken as the robot, ``base_height`` above the ground; roll and pitch
    of the pose are removed. A KITTI scan: ``to_robot_frame(read_points(p),
    base_height=KITTI_SENSOR_HEIGHT)``."""
    pose = np.eye(4) if sensor_pose is None else sensor_pose
    return aggregate([cloud], [pose], pose, base_height=base_height)
