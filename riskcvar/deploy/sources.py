"""A point cloud file and the sensor's pose on the robot -> a cloud in the robot frame, without
the points that are no returns or the robot itself.

The sensor pose is ``robot_T_sensor`` in the frame of ``riskcvar.grid``: gravity-aligned, x
forward, y left, z up, z = 0 on the ground under the robot's centre; x, y, z in metres, roll,
pitch, yaw in radians (``R = Rz(yaw) Ry(pitch) Rx(roll)``, as ROS: roll about x first, then
pitch about y, then yaw about z, all about the robot's fixed axes). A sensor ``h`` above the
ground, level, the robot's centre under it, is ``SensorPose(z=h)``; KITTI's Velodyne is
``SensorPose(z=1.73)``. Roll and pitch matter (they level the cloud); x, y and yaw move the map
with the robot's centre and heading (a sensor mounted backwards has yaw = pi).

Dropped, counted per reason (``DROP_REASONS``): NaN / inf points; points at the sensor's
origin (within ``ORIGIN_EPSILON``; Ouster writes no-return as exact zeros, which would make
the robot's own cell lethal); points inside the robot's ``SelfBox`` (its body, legs, mast).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from riskcvar.cost import RobotSpec
from riskcvar.frames import pose_from_rpy
from riskcvar.io.pointcloud import PointCloud, aggregate, drop_nonfinite, rows_all
from riskcvar.io.readers import KITTI_SENSOR_HEIGHT, read_points

log = logging.getLogger("riskcvar.deploy")
#: Why points are dropped before mapping, in the order the counts are logged and saved.
DROP_REASONS = ("nonfinite", "origin", "self_box", "out_of_bounds")
#: Points closer than this (m) to their sensor are no returns (Ouster: exact zeros).
ORIGIN_EPSILON = 1e-3


@dataclass(frozen=True)
class SensorPose:
    """Where the sensor sits on the robot (see the module docstring); the default is Spot's
    VLP-16, level, ``RobotSpec.sensor_height`` (0.6 m) above the ground."""

    x: float = 0.0
    y: float = 0.0
    z: float = RobotSpec.sensor_height
    roll: float = 0.0
    pitch: float = 0.0
    yaw: float = 0.0

    def __post_init__(self) -> None:
        values = (self.x, self.y, self.z, self.roll, self.pitch, self.yaw)
        if not np.isfinite(values).all():
            raise ValueError(f"sensor pose must be finite numbers, got {values}")
        if self.z <= 0:
            raise ValueError(f"the sensor must be above the ground (z > 0), got z = {self.z}")

    @classmethod
    def kitti(cls) -> SensorPose:
        """KITTI's Velodyne HDL-64E, 1.73 m above the road."""
        return cls(z=KITTI_SENSOR_HEIGHT)

    def matrix(self) -> np.ndarray:
        """``robot_T_sensor`` (4 x 4)."""
        return pose_from_rpy((self.x, self.y, self.z), (self.roll, self.pitch, self.yaw))

    def values(self) -> np.ndarray:
        """(x, y, z, roll, pitch, yaw) as an array (what the costmap's npz records)."""
        return np.array([self.x, self.y, self.z, self.roll, self.pitch, self.yaw])


@dataclass(frozen=True)
class SelfBox:
    """The robot's own body as a box in the robot frame (m): returns from inside it are the
    robot seeing itself (a blob of lethal cost beside it) and are dropped. An empty box
    (``SelfBox.none()``) drops nothing."""

    x_min: float
    x_max: float
    y_min: float
    y_max: float
    z_min: float
    z_max: float

    def __post_init__(self) -> None:
        values = (self.x_min, self.x_max, self.y_min, self.y_max, self.z_min, self.z_max)
        if not np.isfinite(values).all():
            raise ValueError(f"self box must be finite numbers, got {values}")
        if self.x_min > self.x_max or self.y_min > self.y_max or self.z_min > self.z_max:
            raise ValueError(f"self box needs min <= max on each axis, got {values}")

    @classmethod
    def none(cls) -> SelfBox:
        return cls(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)

    @classmethod
    def of_robot(cls, robot: RobotSpec, margin: float = 0.05, ground: float = 0.05) -> SelfBox:
        """The robot's footprint (``length`` x ``width`` about its centre, ``margin`` wider)
        from ``ground`` above the ground (which stays: the robot stands on it) to ``height +
        margin``."""
        hx, hy = 0.5 * robot.length + margin, 0.5 * robot.width + margin
        return cls(-hx, hx, -hy, hy, ground, robot.height + margin)

    @property
    def empty(self) -> bool:
        return self.x_min == self.x_max or self.y_min == self.y_max or self.z_min == self.z_max

    def inside(self, xyz: np.ndarray) -> np.ndarray:
        """(N,) bool: the points (N, 3) strictly inside the box."""
        if self.empty:
            return np.zeros(len(xyz), bool)
        lo = np.array([self.x_min, self.y_min, self.z_min], np.float32)
        hi = np.array([self.x_max, self.y_max, self.z_max], np.float32)
        return rows_all((xyz > lo) & (xyz < hi))

    def __str__(self) -> str:
        if self.empty:
            return "none"
        return (f"x {self.x_min:g}..{self.x_max:g}, y {self.y_min:g}..{self.y_max:g}, "
                f"z {self.z_min:g}..{self.z_max:g} m")  # fmt: skip


def drop_origin(cloud: PointCloud) -> tuple[PointCloud, int]:
    """A sensor-frame cloud without its points at the sensor's origin, and how many went."""
    keep = np.einsum("ij,ij->i", cloud.xyz, cloud.xyz) >= ORIGIN_EPSILON**2
    n = int(len(keep) - keep.sum())
    return (cloud.select(keep) if n else cloud), n


def drop_self(cloud: PointCloud, box: SelfBox) -> tuple[PointCloud, int]:
    """A robot-frame cloud without its points inside ``box``, and how many went."""
    inside = box.inside(cloud.xyz)
    n = int(inside.sum())
    return (cloud.select(~inside) if n else cloud), n


def drop_record(counts: dict[str, int]) -> dict[str, np.ndarray]:
    """The drop counts as a costmap's ``inputs`` arrays (``dropped_points`` in the order of
    ``dropped_reasons`` = ``DROP_REASONS``)."""
    return {
        "dropped_points": np.array([counts.get(k, 0) for k in DROP_REASONS], np.int64),
        "dropped_reasons": np.array(DROP_REASONS),
    }


def drop_summary(counts: dict[str, int], points: int) -> str:
    """``"12 nonfinite, 53,364 origin, 0 self_box of 131,072"``: a log line's counts."""
    parts = ", ".join(f"{counts.get(k, 0):,} {k}" for k in DROP_REASONS if k in counts)
    return f"{parts} of {points:,} points"


@dataclass
class LoadedCloud:
    """A robot-frame cloud and what reading it found: the points read, and per reason
    (``DROP_REASONS``) how many were dropped; ``sensor_cloud`` the kept points in the sensor
    frame (before the self box), so another sensor pose can bring them in again."""

    cloud: PointCloud
    points: int
    counts: dict[str, int]
    source: str
    sensor_cloud: PointCloud | None = field(repr=False, default=None)

    @property
    def dropped(self) -> int:
        return sum(self.counts.values())


def read_sensor_cloud(
    path: str | Path, bin_columns: int = 4
) -> tuple[PointCloud, int, dict[str, int]]:
    """A point cloud file (KITTI .bin, PCD, PLY, npz, npy; ``riskcvar.io.readers``) in its
    sensor frame without NaN / inf and origin points: (cloud, points read, counts)."""
    raw = read_points(path, bin_columns=bin_columns)
    clean, nonfinite = drop_nonfinite(raw)
    clean, origin = drop_origin(clean)
    if not len(clean):
        raise ValueError(
            f"{path}: no finite points away from the sensor's origin (read {len(raw):,}: "
            f"{nonfinite:,} NaN/inf, {origin:,} at (0, 0, 0))"
        )
    return clean, len(raw), {"nonfinite": nonfinite, "origin": origin}


def in_robot_frame(
    sensor_cloud: PointCloud, sensor: SensorPose, self_box: SelfBox | None = None
) -> tuple[PointCloud, int]:
    """A sensor-frame cloud in the robot frame of ``sensor``, without the points in
    ``self_box``: (cloud, points dropped by the box)."""
    cloud = aggregate([sensor_cloud], [sensor.matrix()], np.eye(4))
    return drop_self(cloud, self_box or SelfBox.none())


def cloud_from_file(
    path: str | Path,
    sensor: SensorPose | None = None,
    self_box: SelfBox | None = None,
    bin_columns: int = 4,
) -> LoadedCloud:
    """Read a point cloud file (a ``.bin`` of ``bin_columns`` float32 columns), drop its
    NaN / inf and origin points, bring it into the robot frame of ``sensor`` and drop the points
    inside ``self_box`` (none by default), counted."""
    sensor = sensor or SensorPose()
    clean, points, counts = read_sensor_cloud(path, bin_columns)
    cloud, counts["self_box"] = in_robot_frame(clean, sensor, self_box)
    log.info("read %s from %s (dropped %s); sensor at z = %.2f m", f"{points:,} points", path,
             drop_summary(counts, points), sensor.z)  # fmt: skip
    return LoadedCloud(cloud, points, counts, str(path), clean)


def window_cloud(window, self_box: SelfBox | None = None) -> tuple[PointCloud, dict[str, int]]:
    """A bag's scan window (``riskcvar.io.windows.ScanWindow``) in the robot frame without
    origin points (per scan, in its sensor frame: the window's scans lose them) and self-box
    points: (cloud, counts)."""
    origin = 0
    for scan in window.scans:
        scan.cloud, n = drop_origin(scan.cloud)
        origin += n
    cloud, boxed = drop_self(window.cloud(), self_box or SelfBox.none())
    return cloud, {"nonfinite": window.dropped - origin, "origin": origin, "self_box": boxed}


def parse_self_box(values: Sequence[str], robot: RobotSpec) -> SelfBox:
    """A command line's self box: ``robot`` (the robot's footprint, ``SelfBox.of_robot``),
    ``none``, or six numbers ``x_min x_max y_min y_max z_min z_max`` (m, robot frame)."""
    if len(values) == 1 and values[0].lower() in ("robot", "none"):
        return SelfBox.of_robot(robot) if values[0].lower() == "robot" else SelfBox.none()
    try:
        numbers = [float(v) for v in values]
    except ValueError:
        numbers = []
    if len(numbers) != 6:
        raise ValueError(
            f"--self-box takes 'robot', 'none' or six numbers X_MIN X_MAX Y_MIN Y_MAX Z_MIN Z_MAX "
            f"(m, robot frame), got {' '.join(values)!r}"
        )
    return SelfBox(*numbers)
