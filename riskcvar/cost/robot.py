"""The robot the handcrafted cost is computed for: its size and its mobility limits.

The limits are the *lethal* thresholds of the cost components (``riskcvar.cost.handcrafted``),
so a simulator that varies the robot-ground interaction per label realisation (the step
height it clears, say) replaces fields here: ``dataclasses.replace(robot, max_step=0.25)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from riskcvar.lidar import Beams, check_elevations


@dataclass(frozen=True)
class RobotSpec:
    """A Spot-sized legged robot (metres, degrees).

    ``length`` x ``width``: the body footprint (Spot: 1.1 x 0.5 m). ``body_clearance``: the
    belly's height above the ground; obstacles below it are stepped over (the step cost), those
    between it and ``height`` (the top of the robot and its sensor head) hit the body.
    ``max_step``: the highest step it climbs, ``max_drop`` the deepest it steps down,
    ``max_slope_deg`` the steepest slope it walks. ``sensor_height``: the LiDAR above the ground
    (Spot's VLP-16 at ~0.6 m; 1.73 m for KITTI's car) and ``sensor_beam_spacing_deg`` the
    angle between its beams (VLP-16: 2; KITTI's HDL-64E: ~0.4): together they say how long a
    gap between rings of returns is expected to be, and so how deep an unseen hole must be.
    ``sensor_beam_elevations_deg``: the beams' elevation table (deg, ``riskcvar.lidar``) for a
    sensor whose beams are not evenly spaced (VLP-32C); when given it replaces the spacing.
    """

    length: float = 1.1
    width: float = 0.5
    body_clearance: float = 0.3
    height: float = 0.8
    max_step: float = 0.3
    max_drop: float = 0.3
    max_slope_deg: float = 30.0
    sensor_height: float = 0.6
    sensor_beam_spacing_deg: float = 2.0
    sensor_beam_elevations_deg: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        sizes = (self.length, self.width, self.height, self.max_step, self.max_drop)
        if min(sizes) <= 0 or self.sensor_height <= 0:
            raise ValueError(f"robot sizes and limits must be > 0: {self}")
        if not 0 <= self.body_clearance < self.height:
            raise ValueError(f"need 0 <= body_clearance < height: {self}")
        if not 0 < self.max_slope_deg < 90:
            raise ValueError(f"max_slope_deg must lie in (0, 90): {self}")
        if not 0 <= self.sensor_beam_spacing_deg < 90:
            raise ValueError(f"sensor_beam_spacing_deg must lie in [0, 90): {self}")
        table = self.sensor_beam_elevations_deg
        if len(table):  # configs give a list: keep a sorted, hashable tuple
            table = check_elevations(table, "sensor_beam_elevations_deg")
        object.__setattr__(self, "sensor_beam_elevations_deg", tuple(table))

    @property
    def beams(self) -> Beams:
        """What the line-of-sight bound needs: the elevation table, else the even spacing."""
        return self.sensor_beam_elevations_deg or self.sensor_beam_spacing_deg

    @property
    def inscribed_radius(self) -> float:
        """An obstacle this close to the robot's centre hits it whatever its heading."""
        return 0.5 * min(self.length, self.width)

    @property
    def circumscribed_radius(self) -> float:
        """An obstacle further than this from the centre misses it whatever its heading."""
        return 0.5 * math.hypot(self.length, self.width)


def with_kitti_sensor(robot: RobotSpec | None = None) -> RobotSpec:
    """The robot seeing through KITTI's Velodyne (1.73 m up, ~0.4 deg between beams): the
    sensor geometry the negative-obstacle bound needs on real KITTI scans."""
    from riskcvar.io.readers import KITTI_BEAM_SPACING_DEG, KITTI_SENSOR_HEIGHT

    return replace(
        robot or RobotSpec(),
        sensor_height=KITTI_SENSOR_HEIGHT,
        sensor_beam_spacing_deg=KITTI_BEAM_SPACING_DEG,
    )
