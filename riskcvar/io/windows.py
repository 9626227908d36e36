"""Scan windows: the scans of a few seconds ending at a time, with their sensor poses and the
robot's pose, aggregated in the robot frame as the simulator's samples are."""

from __future__ import annotations

import bisect
from collections import deque
from dataclasses import dataclass

import numpy as np

from riskcvar.frames import invert, robot_frame
from riskcvar.io.pointcloud import PointCloud, aggregate


@dataclass
class StampedScan:
    """One scan: its stamp (s), its cloud in the sensor frame (finite points), its frame, and
    how many points it had before NaN / inf ones were dropped."""

    time: float
    cloud: PointCloud
    frame_id: str
    points: int

    @property
    def dropped(self) -> int:
        return self.points - len(self.cloud)


@dataclass
class ScanWindow:
    """The scans of one window (newest first) with their sensor poses ``world_T_sensor``, the
    robot's odometry pose ``world_T_base`` at the newest scan (``time``), and the base's
    height above the ground. ``cloud()`` aggregates them in the robot frame."""

    scans: list[StampedScan]
    sensor_poses: np.ndarray
    robot_pose: np.ndarray
    time: float
    relative_time: float
    base_height: float

    @property
    def times(self) -> np.ndarray:
        return np.array([s.time for s in self.scans])

    @property
    def map_frame(self) -> np.ndarray:
        """world_T_map: the gravity-aligned robot frame of the grid (z = 0 on the ground)."""
        return robot_frame(self.robot_pose, self.base_height)

    @property
    def points(self) -> int:
        return sum(s.points for s in self.scans)

    @property
    def dropped(self) -> int:
        return sum(s.dropped for s in self.scans)

    @property
    def sensor_height(self) -> float:
        """The newest scan's sensor height above the ground under the robot (m)."""
        return float((invert(self.map_frame) @ self.sensor_poses[0])[2, 3])

    def cloud(
        self, sensor_poses: np.ndarray | None = None, robot_pose: np.ndarray | None = None
    ) -> PointCloud:
        """The scans in the robot frame (``ranges`` from each sensor, ``age`` since the newest
        scan); ``sensor_poses`` and ``robot_pose`` replace the odometry's (a label draw's
        perturbed poses)."""
        poses = self.sensor_poses if sensor_poses is None else sensor_poses
        robot = self.robot_pose if robot_pose is None else robot_pose
        scans = [s.cloud for s in self.scans]
        return aggregate(
            scans, list(poses), robot, list(self.times), base_height=self.base_height, now=self.time
        )


def insert_sorted(buffer: deque[StampedScan], scan: StampedScan) -> None:
    """Keep the buffer sorted by time (bags are in receive order; stamps may interleave)."""
    if not buffer or scan.time >= buffer[-1].time:
        buffer.append(scan)
        return
    times = [s.time for s in buffer]
    buffer.insert(bisect.bisect_right(times, scan.time), scan)


def nth(n: int) -> str:
    """``scan``, ``2nd``, ``3rd``, ``4th``: how every n-th scan reads in a log line."""
    return "scan" if n == 1 else f"{n}{'nd' if n == 2 else 'rd' if n == 3 else 'th'}"
