"""``riskcvar-costmap``'s input, from parsed arguments through the input checks: the sensor pose
(``--kitti`` / ``--sensor-pose`` / ``--sensor-height``, else the model's robot's), the baseline's
cost config with the input's sensor geometry, a file or a bag window with its origin, self-box
and out-of-bounds points dropped (counted), and the ground check of ``--level`` (``auto``: the
pose from the ground). ``riskcvar-stream`` takes the same arguments (its parser's parent)."""

from __future__ import annotations

import argparse
import logging
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from riskcvar.commands.bag_options import BAG_OPTIONS
from riskcvar.commands.bag_options import config_from_args as bag_config
from riskcvar.cost import CostConfig
from riskcvar.deploy.ground import LevelCheck, check_level, ground_or_fail, sensor_level
from riskcvar.deploy.sources import (
    SelfBox,
    SensorPose,
    cloud_from_file,
    in_robot_frame,
    window_cloud,
)
from riskcvar.frames import invert
from riskcvar.io.bounds import check_cloud
from riskcvar.io.pointcloud import PointCloud, transform
from riskcvar.io.rosbag import BagLog
from riskcvar.lidar import lidar
from riskcvar.mapping import SegmentationConfig

log = logging.getLogger("riskcvar.deploy")
#: ``--level``: how the sensor pose is set. check: as given, checked against the ground;
#: auto: height, roll and pitch from the ground; off: as given, unchecked.
LEVELS = ("check", "auto", "off")
#: The frame and angle conventions, as ``--help`` states them.
POSE_CONVENTION = (
    "Frames: the sensor pose is robot_T_sensor in the robot frame of riskcvar.grid "
    "(gravity-aligned, x forward, y left, z up, z = 0 on the ground under the robot's centre); "
    "x y z in metres, roll pitch yaw in radians, R = Rz(yaw) Ry(pitch) Rx(roll) as in ROS (roll "
    "about x first, then pitch about y, then yaw about z; a sensor mounted backwards has yaw = "
    "pi). The costmap's grid: arrays [row, col] = [y, x], cell [0, 0]'s lower-left corner at "
    "'origin' (x, y), cell centres half a cell in, the robot at the grid's centre; 'map_frame' "
    "is world_T_map of that frame (a bag's odometry; the identity for a file)."
)


def sensor_from_args(args: argparse.Namespace, robot_height: float) -> SensorPose:
    """The sensor pose of ``--kitti`` / ``--sensor-pose`` / ``--sensor-height``, else a level
    sensor at the model's robot's ``robot_height``."""
    if args.kitti:
        return SensorPose.kitti()
    if args.sensor_pose is not None:
        return SensorPose(*args.sensor_pose)
    if args.sensor_height is not None:
        return SensorPose(z=args.sensor_height)
    return SensorPose(z=robot_height)


def cost_from_args(
    args: argparse.Namespace, sensor_height: float, cost: CostConfig
) -> CostConfig | None:
    """The baseline's cost config (``cost``: ``riskcvar.deploy.robot.baseline_cost``), its
    robot's sensor geometry set from the input's: the height, and the beams of ``--lidar`` /
    ``--beam-elevations-deg`` / ``--beam-spacing-deg`` (``--kitti``: the HDL-64E's table)."""
    if args.no_baseline:
        return None
    robot = replace(cost.robot, sensor_height=sensor_height)
    table = args.beam_elevations_deg
    name = args.lidar or ("hdl64e" if args.kitti and args.beam_spacing_deg is None else None)
    if name is not None:
        table = lidar(name).elevations_deg
    if table is not None:
        robot = replace(robot, sensor_beam_elevations_deg=table)
    elif args.beam_spacing_deg is not None:
        robot = replace(robot, sensor_beam_spacing_deg=args.beam_spacing_deg,
                        sensor_beam_elevations_deg=())  # fmt: skip
    return replace(cost, robot=robot)


@dataclass
class CheckedInput:
    """A checked robot-frame cloud and what the costmap records of it."""

    cloud: PointCloud
    name: str
    map_frame: np.ndarray | None
    time: float
    sensor_height: float
    points: int
    counts: dict[str, int]
    check: LevelCheck


def file_input(
    args: argparse.Namespace, box: SelfBox, segmentation: SegmentationConfig, robot_height: float
) -> CheckedInput:
    """A point cloud file through the input checks; ``--level auto`` brings its points in
    again with the ground's height, roll and pitch."""
    if any(getattr(args, k) is not None for k in (*BAG_OPTIONS, "time")):
        raise ValueError(
            f"{args.input} is a point cloud file, not a bag: the bag options (--cloud-topic,"
            " --odom-topic, --time, --history, --stride, --extrinsic, --base-height) are "
            "for bags"
        )
    sensor = sensor_from_args(args, robot_height)
    loaded = cloud_from_file(args.input, sensor, box, args.bin_columns)
    counts = loaded.counts
    cloud = in_bounds(loaded.cloud, counts, args.input)
    check = level_check(args, cloud, sensor.matrix(), segmentation)
    if args.level == "auto":
        ground = ground_or_fail(check, args.input).ground
        sensor = replace(sensor, z=ground.height, roll=ground.roll, pitch=ground.pitch)
        log.info("levelled with the ground: sensor pose %s", pose_text(sensor))
        raw, counts["self_box"] = in_robot_frame(loaded.sensor_cloud, sensor, box)
        cloud = in_bounds(raw, counts, args.input)
    return CheckedInput(cloud, Path(args.input).stem, None, float("nan"), sensor.z, loaded.points,
                  counts, check)  # fmt: skip


def bag_input(
    args: argparse.Namespace, box: SelfBox, segmentation: SegmentationConfig, robot_height: float
) -> CheckedInput:
    """A bag's scan window through the input checks; ``--level auto`` levels the aggregated
    cloud (and the map frame) with the ground. ``robot_height`` is unused: a bag's sensor
    height comes from its mount (the same signature as ``file_input``)."""
    with BagLog(args.input, bag_config(args)) as bag:
        window = bag.window_at(args.time)
    raw, counts = window_cloud(window, box)
    cloud = in_bounds(raw, counts, args.input)
    frame = window.map_frame
    check = level_check(args, cloud, invert(frame) @ window.sensor_poses[0], segmentation)
    height = window.sensor_height
    if args.level == "auto":
        levelling = ground_or_fail(check, args.input).plane.levelling()
        cloud, frame = transform(cloud, levelling), frame @ invert(levelling)
        height = check.ground.height
        log.info("levelled with the ground: sensor %s", check.ground)
    name = f"{Path(args.input).stem}_t{window.relative_time:.1f}"
    return CheckedInput(
        cloud, name, frame, window.relative_time, height, window.points, counts, check
    )


def in_bounds(cloud: PointCloud, counts: dict[str, int], source: Path) -> PointCloud:
    """``check_cloud`` of the cloud, its drops counted as ``out_of_bounds``."""
    counts["out_of_bounds"] = 0  # a levelled cloud is checked again: its count replaces
    return check_cloud(cloud, source=str(source), counts=counts)


def level_check(
    args: argparse.Namespace,
    cloud: PointCloud,
    robot_T_sensor: np.ndarray,
    segmentation: SegmentationConfig,
) -> LevelCheck:
    """The ground check of ``--level`` (none with ``off``)."""
    if args.level == "off":
        return LevelCheck(sensor_level(robot_T_sensor), None, None, [])
    return check_level(cloud.xyz, robot_T_sensor, source=str(args.input),
                       segmentation=segmentation)  # fmt: skip


def pose_text(sensor: SensorPose) -> str:
    return " ".join(f"{v:.3f}" for v in sensor.values()) + " (x y z m, roll pitch yaw rad)"
