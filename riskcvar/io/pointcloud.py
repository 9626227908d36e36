"""Point clouds: the ``PointCloud`` type, sanitising, scan aggregation.

A file is read in its own (sensor) frame (``riskcvar.io.readers``); ``aggregate`` brings scans,
with their poses (``riskcvar.frames``), into the robot frame that everything downstream
(``riskcvar.mapping``, ``riskcvar.cost``) works in.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from riskcvar.frames import check_pose, invert, robot_frame


def rows_all(mask: np.ndarray) -> np.ndarray:
    """``mask.all(axis=1)`` of an (N, 3) mask, column by column: numpy's reductions along a
    short last axis are ~10x slower than three whole-column operations."""
    return mask[:, 0] & mask[:, 1] & mask[:, 2]


def rows_max(a: np.ndarray) -> np.ndarray:
    """``a.max(axis=1)`` of (N, 3) values, column by column (NaN propagates)."""
    return np.maximum(np.maximum(a[:, 0], a[:, 1]), a[:, 2])


def norms(xyz: np.ndarray) -> np.ndarray:
    """The points' (N, 3) distances from the origin: ``np.linalg.norm(xyz, axis=1)``, the same
    values (float32 in, float32 out), in a third of its time."""
    return np.sqrt(np.einsum("ij,ij->i", xyz, xyz))


@dataclass
class PointCloud:
    """Points with optional per-point attributes (all float32, one value per point).

    ``intensity``: the sensor's return strength (KITTI reflectance 0..1), None when absent.
    ``age``: seconds since the point was measured (aggregated scans: older points weigh less in
    the obstacle channel and carry more odometry drift), None for "now".
    ``ranges``: the sensor-to-point range at measurement (m), which drives the point's height
    noise; ``aggregate`` fills it, and where it is None the mapping uses the distance from the
    robot. A NaN intensity is one the sensor did not report: the point stays.
    ``checked``: ``riskcvar.io.bounds.check_cloud`` passed it (a subset of it stays checked).
    """

    xyz: np.ndarray
    intensity: np.ndarray | None = None
    age: np.ndarray | None = None
    ranges: np.ndarray | None = field(default=None)
    checked: bool = field(default=False, compare=False, repr=False)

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
            checked=self.checked,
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


def drop_nonfinite(cloud: PointCloud) -> tuple[PointCloud, int]:
    """The cloud without points that have a NaN / inf coordinate, age or range, and how many
    went (for callers that report the count themselves); a NaN intensity keeps its point."""
    keep = rows_all(np.isfinite(cloud.xyz))
    for value in (cloud.age, cloud.ranges):
        if value is not None:
            keep &= np.isfinite(value)
    dropped = int(len(keep) - keep.sum())
    return (cloud.select(keep) if dropped else cloud), dropped


def sanitize(cloud: PointCloud, *, source: str = "point cloud") -> PointCloud:
    """Drop points with a NaN / inf coordinate, age or range, warning how many went."""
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
        ranges = scan.ranges if scan.ranges is not None else norms(scan.xyz)
        age = None
        if times is not None:
            age = np.full(len(scan), ages[i], np.float32)
            if scan.age is not None:
                age += scan.age
        elif scan.age is not None:
            age = scan.age
        out.append(replace(moved, ranges=ranges, age=age))
    return out[0] if len(out) == 1 else PointCloud.concat(out)


def to_robot_frame(
    cloud: PointCloud, sensor_pose: np.ndarray | None = None, *, base_height: float = 0.0
) -> PointCloud:
    """One scan (sensor frame) in the robot frame, the sensor at ``sensor_pose`` (world_T_sensor,
    identity by default) taken as the robot, ``base_height`` above the ground; roll and pitch
    of the pose are removed. A KITTI scan: ``to_robot_frame(read_points(p),
    base_height=KITTI_SENSOR_HEIGHT)``."""
    pose = np.eye(4) if sensor_pose is None else sensor_pose
    return aggregate([cloud], [pose], pose, base_height=base_height)
