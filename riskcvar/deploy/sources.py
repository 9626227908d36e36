"""A point cloud file and the sensor's pose on the robot -> a cloud in the robot frame.

The sensor pose is ``robot_T_sensor`` in the frame of ``riskcvar.grid``: gravity-aligned, x
forward, z = 0 on the ground under the robot's centre; x, y, z in metres, roll, pitch, yaw in
radians (``R = Rz(yaw) Ry(pitch) Rx(roll)``, as ROS). A sensor ``h`` above the ground, level,
the robot's centre under it, is ``SensorPose(z=h)``; KITTI's Velodyne is ``SensorPose(z=1.73)``.
Roll and pitch matter (they level the cloud); x, y and yaw move the map with the robot's centre
and heading.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from riskcvar.cost import RobotSpec
from riskcvar.frames import pose_from_rpy
from riskcvar.io.pointcloud import (
    KITTI_SENSOR_HEIGHT,
    PointCloud,
    aggregate,
    drop_nonfinite,
    read_points,
)

log = logging.getLogger("riskcvar.deploy")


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


@dataclass
class LoadedCloud:
    """A robot-frame cloud and what reading it found: points read, NaN / inf points dropped."""

    cloud: PointCloud
    points: int
    dropped: int
    source: str


def cloud_from_file(path: str | Path, sensor: SensorPose | None = None) -> LoadedCloud:
    """Read a point cloud file (KITTI .bin, PCD, PLY, npz, npy; ``riskcvar.io.pointcloud``), drop
    its NaN / inf points (counted) and bring it into the robot frame of ``sensor``."""
    sensor = sensor or SensorPose()
    raw = read_points(path)
    clean, dropped = drop_nonfinite(raw)
    if not len(clean):
        raise ValueError(f"{path}: no finite points (read {len(raw)}, all NaN/inf or none)")
    T = sensor.matrix()
    cloud = aggregate([clean], [T], np.eye(4))
    log.info(
        "read %s points from %s (%s dropped with NaN/inf); sensor at z = %.2f m",
        f"{len(raw):,}",
        path,
        f"{dropped:,}",
        sensor.z,
    )
    return LoadedCloud(cloud, len(raw), dropped, str(path))
