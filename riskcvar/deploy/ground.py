"""The ground near the robot, estimated from the cloud itself: a check of the sensor pose a
user typed, and (``--level auto``) its replacement.

A wrong sensor height or tilt gives a wrong map without a word: 0.6 m given for a sensor
1.31 m up shifted every elevation and changed the learned CVaR by 0.09. The cloud says where
its ground is. Candidates come from the mapping's own ground segmentation
(``riskcvar.mapping.segmentation``: lowest points per cell under a cone, so walls and ceilings
never count -- a plain RANSAC plane locks onto a tunnel's wall), inside ``near_radius`` of
the robot; open3d's RANSAC ``segment_plane`` (seeded, on one thread: the same cloud gives
the same plane bit for bit) then finds the dominant plane among them (the road, not a kerb,
a car's flank or a sidewalk), and a least-squares fit to its inliers gives the plane.
Twice: the second pass segments the cloud levelled by the first, so a tilt of tens of
degrees still finds the floor.

The ground near the robot is taken as level (perpendicular to gravity): its plane gives the
sensor's height above it and the roll and pitch that level it. Yaw, x and y cannot be seen
from the ground and stay as given. Where the ground itself slopes the estimate says so: on
the KITTI street scans the ground within 12 m is rolled ~2 deg against the Velodyne (the lane
falls to the left, a kerb rises on the right), hence the 3 deg default tolerance.
"""

from __future__ import annotations

import logging
import math
import threading
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from riskcvar.frames import pose_from_rpy
from riskcvar.grid import GridSpec
from riskcvar.mapping.segmentation import GROUND, SegmentationConfig, segment

log = logging.getLogger("riskcvar.deploy")
#: held while open3d is limited to one thread (its seed and thread limit are process-wide)
_OPEN3D_THREADS = threading.Lock()


@dataclass(frozen=True)
class GroundCheckConfig:
    """How the ground is found and when a sensor pose disagrees with it (m, deg).

    ``near_radius``: points this close to the robot (horizontally) take part; ``cell``: the
    segmentation's cells; ``inlier_distance``: the RANSAC plane's band (RANSAC runs on
    ``ransac_points`` of the ground points, the fit on all in the band); ``min_points``: fewer
    ground inliers than this give no estimate. A pose whose ground lies more than
    ``height_tolerance`` from z = 0, or is tilted more than ``tilt_tolerance_deg`` in roll or
    pitch, is warned about.
    """

    near_radius: float = 12.0
    cell: float = 0.25
    inlier_distance: float = 0.08
    ransac_iterations: int = 500
    ransac_points: int = 5000
    min_points: int = 200
    height_tolerance: float = 0.15
    tilt_tolerance_deg: float = 3.0

    def __post_init__(self) -> None:
        sizes = (self.near_radius, self.cell, self.inlier_distance, self.height_tolerance)
        if not all(math.isfinite(v) and v > 0 for v in sizes) or self.tilt_tolerance_deg <= 0:
            raise ValueError(f"ground check sizes and tolerances must be > 0: {self}")
        if self.min_points < 3 or min(self.ransac_iterations, self.ransac_points - 2) < 1:
            raise ValueError(
                f"need min_points >= 3, ransac_iterations >= 1, ransac_points >= 3: {self}"
            )


@dataclass(frozen=True)
class GroundPlane:
    """The ground ``normal . p + offset = 0`` in the frame of the cloud it was fitted to
    (``normal`` a unit vector pointing up), from ``inliers`` points with ``rms`` residual (m)."""

    normal: np.ndarray
    offset: float
    inliers: int
    rms: float

    @property
    def height(self) -> float:
        """The ground's height at the frame's origin (x = y = 0): 0 for a correct pose."""
        return -self.offset / float(self.normal[2])

    @property
    def roll_pitch(self) -> tuple[float, float]:
        """(roll, pitch) in radians of the rotation ``Ry(pitch) Rx(roll)`` that turns the
        normal up; for a sensor-frame normal, the sensor's roll and pitch."""
        return level_angles(self.normal)

    def levelling(self) -> np.ndarray:
        """The 4 x 4 pose that maps this frame to one where the plane is z = 0 (yaw kept)."""
        roll, pitch = self.roll_pitch
        return pose_from_rpy((0.0, 0.0, self.offset), (roll, pitch, 0.0))

    def transformed(self, T: np.ndarray) -> GroundPlane:
        """The same plane in the frame ``T`` maps to (points ``q = T p``)."""
        R, t = T[:3, :3], T[:3, 3]
        normal = R @ self.normal
        return GroundPlane(normal, self.offset - float(normal @ t), self.inliers, self.rms)


def level_angles(normal: np.ndarray) -> tuple[float, float]:
    """(roll, pitch) that turn ``normal`` to z: ``Ry(pitch) Rx(roll) n = e_z`` (the ROS
    ``Rz Ry Rx`` order; a sensor's pose has ``R^T e_z = n`` for its ground normal ``n``)."""
    nx, ny, nz = (float(v) for v in normal)
    return math.atan2(ny, nz), math.atan2(-nx, math.hypot(ny, nz))


def fit_ground(
    xyz: np.ndarray,
    cfg: GroundCheckConfig | None = None,
    segmentation: SegmentationConfig | None = None,
) -> GroundPlane | None:
    """The ground plane of a robot-frame cloud (N, 3) near the robot (module docstring), or
    None when fewer than ``min_points`` points support one."""
    cfg = cfg or GroundCheckConfig()
    segmentation = segmentation or SegmentationConfig()
    xyz = np.asarray(xyz, dtype=np.float64)
    xyz = xyz[np.hypot(xyz[:, 0], xyz[:, 1]) < 1.5 * cfg.near_radius]  # levelling moves a few in
    first = _fit_once(xyz, cfg, segmentation)
    if first is None:
        return None
    T = first.levelling()
    second = _fit_once(xyz @ T[:3, :3].T + T[:3, 3], cfg, segmentation)
    if second is None:
        return first
    R_inv = T[:3, :3].T  # back to the cloud's frame: p = R^T (q - t)
    back = np.eye(4)
    back[:3, :3], back[:3, 3] = R_inv, -R_inv @ T[:3, 3]
    return second.transformed(back)


def _fit_once(
    xyz: np.ndarray, cfg: GroundCheckConfig, segmentation: SegmentationConfig
) -> GroundPlane | None:
    grid = GridSpec(max(1, math.ceil(2 * cfg.near_radius / cfg.cell)), cfg.cell)
    near = np.hypot(xyz[:, 0], xyz[:, 1]) < cfg.near_radius
    pts = xyz[near]
    row, col, inside = grid.cell_of(pts)
    pts, cells = pts[inside], (row * grid.size + col)[inside]
    if len(pts) < cfg.min_points:
        return None
    ground = pts[segment(pts.astype(np.float32), cells, grid, segmentation).labels == GROUND]
    if len(ground) < cfg.min_points:
        return None
    # RANSAC on a fixed subsample finds the plane; every ground point near it refines it
    sample = ground[np.random.default_rng(0).permutation(len(ground))[: cfg.ransac_points]]
    model = _ransac_plane(sample, cfg)
    inliers = ground[np.abs(ground @ model[:3] + model[3]) <= cfg.inlier_distance]
    if len(inliers) < cfg.min_points:
        return None
    centre = inliers.mean(axis=0)
    _, _, vt = np.linalg.svd(inliers - centre, full_matrices=False)
    normal = vt[2] if vt[2, 2] >= 0 else -vt[2]
    rms = float(np.sqrt(np.mean(((inliers - centre) @ normal) ** 2)))
    return GroundPlane(normal, -float(normal @ centre), len(inliers), rms)


def _ransac_plane(points: np.ndarray, cfg: GroundCheckConfig) -> np.ndarray:
    """(a, b, c, d) of the dominant plane ``a x + b y + c z + d = 0``, (a, b, c) a unit vector
    (open3d's RANSAC, seeded and on one thread).

    Seeded alone, ``segment_plane`` is not reproducible: its threads draw from one shared
    sampler and shorten the loop as the best fit improves, so which samples are tried depends
    on the threads' timing (the plane offset varied by 6e-3 m over twenty calls on a KITTI
    scan). On one thread the draws follow the seed. ``set_max_threads`` (open3d >= 0.20) is
    process-wide: the limit found is put back after the call, under a lock so that two
    threads fitting at once cannot leave it at one.
    """
    import open3d as o3d  # here: the deployment's other paths load without it

    if not hasattr(o3d.utility, "set_max_threads"):
        raise RuntimeError(
            f"the ground check needs open3d >= 0.20 (o3d.utility.set_max_threads) for a "
            f"reproducible RANSAC, found {o3d.__version__}: pip install -U open3d, or --level off"
        )
    with _OPEN3D_THREADS:
        threads = o3d.utility.get_max_threads()
        o3d.utility.set_max_threads(1)
        try:
            o3d.utility.random.seed(0)
            cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
            model, _ = cloud.segment_plane(cfg.inlier_distance, 3, cfg.ransac_iterations)
        finally:
            o3d.utility.set_max_threads(threads)
    model = np.asarray(model, dtype=np.float64)
    return model / np.linalg.norm(model[:3])


@dataclass(frozen=True)
class SensorLevel:
    """A sensor's height above the ground (m) and the roll and pitch (rad) that level it."""

    height: float
    roll: float
    pitch: float

    def __str__(self) -> str:
        return (f"{self.height:.2f} m up, roll {math.degrees(self.roll):+.1f} deg, "
                f"pitch {math.degrees(self.pitch):+.1f} deg")  # fmt: skip


def sensor_level(robot_T_sensor: np.ndarray, plane: GroundPlane | None = None) -> SensorLevel:
    """The sensor's level above ``plane`` (robot frame; None: the frame's own ground z = 0,
    i.e. what the given pose says)."""
    R, t = robot_T_sensor[:3, :3], robot_T_sensor[:3, 3]
    normal, offset = (
        (np.array([0.0, 0.0, 1.0]), 0.0) if plane is None else (plane.normal, plane.offset)
    )
    roll, pitch = level_angles(R.T @ normal)
    return SensorLevel(float(normal @ t) + offset, roll, pitch)


def disagreement(given: SensorLevel, ground: SensorLevel, cfg: GroundCheckConfig) -> list[str]:
    """What of the given level the ground contradicts beyond the tolerances (empty: none)."""
    out = []
    if abs(ground.height - given.height) > cfg.height_tolerance:
        out.append(f"height {given.height:.2f} m given, {ground.height:.2f} m from the ground")
    for name in ("roll", "pitch"):
        a, b = math.degrees(getattr(given, name)), math.degrees(getattr(ground, name))
        if abs(b - a) > cfg.tilt_tolerance_deg:
            out.append(f"{name} {a:+.1f} deg given, {b:+.1f} deg from the ground")
    return out


@dataclass
class LevelCheck:
    """The sensor's level as given and as the ground near the robot says (None: no ground
    found), the ground plane in the robot frame of the given pose, and what disagrees."""

    given: SensorLevel
    ground: SensorLevel | None
    plane: GroundPlane | None
    disagrees: list[str]

    def array(self) -> np.ndarray:
        """(2, 3): given and ground level (height m, roll, pitch rad); NaN row without one."""
        rows = [self.given, self.ground]
        return np.array([[np.nan] * 3 if r is None else [r.height, r.roll, r.pitch] for r in rows])


def check_level(
    xyz: np.ndarray,
    robot_T_sensor: np.ndarray,
    *,
    source: str = "point cloud",
    cfg: GroundCheckConfig | None = None,
    segmentation: SegmentationConfig | None = None,
) -> LevelCheck:
    """Fit the ground of a robot-frame cloud (brought in with ``robot_T_sensor``) and compare
    the sensor's level it implies with the given one; warn above the tolerances."""
    cfg = cfg or GroundCheckConfig()
    given = sensor_level(robot_T_sensor)
    plane = fit_ground(xyz, cfg, segmentation)
    if plane is None:
        log.warning("%s: found no ground near the robot (fewer than %d ground points within "
                    "%g m) to check the sensor pose against", source, cfg.min_points,
                    cfg.near_radius)  # fmt: skip
        return LevelCheck(given, None, None, [])
    ground = sensor_level(robot_T_sensor, plane)
    disagrees = disagreement(given, ground, cfg)
    if disagrees:
        log.warning("%s: the ground near the robot disagrees with the sensor pose: %s (the "
                    "pose convention: --help; --level auto uses the ground's)", source,
                    "; ".join(disagrees))  # fmt: skip
    else:
        log.info("ground near the robot: sensor %s, as given", ground)
    return LevelCheck(given, ground, plane, disagrees)


def ground_or_fail(check: LevelCheck, source: Path) -> LevelCheck:
    """``check`` if it found a ground the sensor is above; else the error of ``--level auto``."""
    if check.ground is None:
        raise ValueError(f"{source}: --level auto found no ground near the robot to level "
                         "with: give the sensor pose (--sensor-pose), --level check")  # fmt: skip
    if check.ground.height <= 0:
        raise ValueError(f"{source}: --level auto: the ground found lies above the sensor "
                         f"({check.ground.height:.2f} m): give the sensor pose")  # fmt: skip
    return check
