"""What the robot records around one sample time: the physical hits of its sensors over a short
history (cast once, from the true poses), and any number of independent noise realisations of
that record, each with its own sensor noise, dropouts and believed (drifted) poses.

A realisation is exactly what a robot log holds: scans in the body frame, their times, the
believed ``world_T_body`` of each scan, and the believed body pose now.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from riskcvar.frames import robot_frame
from riskcvar.sim.odometry import OdometryConfig, registration_errors
from riskcvar.sim.sensors import (
    DepthCameraConfig,
    Hits,
    LidarConfig,
    RayGroup,
    Returns,
    Scene,
    camera_rays,
    cast_group,
    lidar_rays,
    realise,
)
from riskcvar.sim.trajectory import Trajectory, TrajectoryConfig


@dataclass
class SimConfig:
    """Sensors, odometry, motion and the sample's history: ``history_s`` seconds of scans are
    aggregated per sample, every ``scan_stride``-th LiDAR scan of them (10 Hz / 2 = 5 Hz by
    default), one sample every ``sample_period_s`` seconds of the traverse."""

    lidar: LidarConfig = field(default_factory=LidarConfig)
    cameras: DepthCameraConfig = field(default_factory=DepthCameraConfig)
    odometry: OdometryConfig = field(default_factory=OdometryConfig)
    trajectory: TrajectoryConfig = field(default_factory=TrajectoryConfig)
    history_s: float = 2.0
    scan_stride: int = 2
    sample_period_s: float = 2.0

    def __post_init__(self) -> None:
        if self.history_s < 0 or self.scan_stride < 1 or self.sample_period_s <= 0:
            raise ValueError(f"need history_s >= 0, scan_stride >= 1, sample_period_s > 0: {self}")


def sensor_groups(cfg: SimConfig) -> list[RayGroup]:
    """The robot's sensors: the VLP-16, and the depth cameras when enabled."""
    groups = [lidar_rays(cfg.lidar)]
    if cfg.cameras.enabled:
        groups.append(camera_rays(cfg.cameras))
    return groups


def scan_times(now: float, rate_hz: float, history_s: float, stride: int = 1) -> np.ndarray:
    """Times of a sensor's scans within ``history_s`` before ``now``, newest first."""
    n = int(np.floor(history_s * rate_hz / stride + 1e-9))
    return np.round(now - np.arange(n + 1) * stride / rate_hz, 6)


@dataclass
class GroupRecord:
    """One sensor's scans: ``times`` (S,), true ``body_poses`` (S, 4, 4), physical ``hits``."""

    group: RayGroup
    times: np.ndarray
    body_poses: np.ndarray
    hits: Hits


@dataclass
class Record:
    """The physical truth around a sample: every sensor's scans and the robot now."""

    now: float
    body_pose: np.ndarray  # true world_T_body now
    map_frame: np.ndarray  # true world_T_map (gravity-aligned robot frame of riskcvar.grid)
    groups: list[GroupRecord]
    distance: float  # metres travelled by now


@dataclass
class Scan:
    """One noise realisation of one scan: points (N, 3) in the body frame, intensity and range
    (N,), time, believed ``world_T_body``, sensor name."""

    xyz: np.ndarray
    intensity: np.ndarray | None
    ranges: np.ndarray
    time: float
    pose: np.ndarray
    sensor: str


@dataclass
class Realisation:
    """A robot log: scans (newest first per sensor) and the believed body pose now."""

    scans: list[Scan]
    body_pose: np.ndarray
    now: float


def record(
    scene: Scene, trajectory: Trajectory, now: float, cfg: SimConfig, groups: list[RayGroup]
) -> Record:
    """Cast every sensor's history of scans before ``now`` from the true poses."""
    out = []
    for g in groups:
        stride = cfg.scan_stride if g.name == "lidar" else 1
        t = scan_times(now, g.rate_hz, cfg.history_s, stride)
        t = t[t >= 0]
        poses = trajectory.body_poses(t)
        out.append(GroupRecord(g, t, poses, cast_group(scene, g, poses)))
    body = trajectory.body_poses(np.array([now]))[0]
    dist = float(trajectory.distance_at(np.array([now]))[0])
    return Record(now, body, robot_frame(body), out, dist)


def realisation(
    rec: Record,
    trajectory: Trajectory,
    cfg: SimConfig,
    rng: np.random.Generator,
    intensity: bool = True,
) -> Realisation:
    """One independent draw of sensor noise, dropouts and odometry error for the record.

    Errors are drawn for the union of scan times (and now), newest first, so a LiDAR scan and
    a camera frame taken at about the same time share their drift. Without ``intensity`` the
    scans' intensities are None (label draws do not need them)."""
    times = np.unique(np.concatenate([[rec.now], *[g.times for g in rec.groups]]))[::-1]
    poses = trajectory.body_poses(times)
    to_map = np.linalg.inv(rec.map_frame)
    mount = np.array([cfg.lidar.mount_x, 0.0, cfg.lidar.mount_height, 1.0])
    centres = np.einsum("ij,sjk,k->si", to_map, poses, mount)[:, :3]
    back_d = rec.distance - trajectory.distance_at(times)
    err = registration_errors(back_d, rec.now - times, centres, cfg.odometry, rng)
    # believed world_T_body = M E M^-1 true
    believed = rec.map_frame[None] @ err @ to_map[None] @ poses
    index = {t: i for i, t in enumerate(times)}
    scans = []
    for g in rec.groups:
        ret: Returns = realise(g.hits, g.group, rng, intensity)
        for k, t in enumerate(g.times):
            sl = ret.scan(k)
            inten = None if ret.intensity is None else ret.intensity[sl]
            scans.append(
                Scan(
                    ret.points[sl],
                    inten,
                    ret.ranges[sl],
                    float(t),
                    believed[index[t]],
                    g.group.name,
                )
            )
    return Realisation(scans, believed[index[rec.now]], rec.now)


def to_map_frame(real: Realisation) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(xyz (N, 3), intensity, range, age) of all scans in the believed robot-centred frame:
    for tests and pictures; the data pipeline hands the log to ``riskcvar.io.pointcloud``."""
    frame = np.linalg.inv(robot_frame(real.body_pose))
    xyz, inten, rng_, age = [], [], [], []
    for s in real.scans:
        t = frame @ s.pose
        xyz.append(s.xyz @ t[:3, :3].T + t[:3, 3])
        inten.append(s.intensity if s.intensity is not None else np.zeros(len(s.xyz), np.float32))
        rng_.append(s.ranges)
        age.append(np.full(len(s.xyz), real.now - s.time, np.float32))
    return (np.concatenate(xyz).astype(np.float32), np.concatenate(inten),
            np.concatenate(rng_), np.concatenate(age))  # fmt: skip
