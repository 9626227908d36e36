"""The bag options of ``riskcvar-costmap`` and ``riskcvar-import-bag`` (argparse <-> BagConfig)."""

from __future__ import annotations

import argparse
from dataclasses import replace

from riskcvar.io.rosbag import BagConfig

POSE_METAVAR = ("X", "Y", "Z", "ROLL", "PITCH", "YAW")
#: BagConfig fields the commands' options set (option -> field)
BAG_OPTIONS = {
    "cloud_topic": "cloud_topic",
    "odom_topic": "odom_topic",
    "history": "history_s",
    "stride": "scan_stride",
    "extrinsic": "extrinsic",
    "base_height": "base_height",
}


def add_arguments(group: argparse._ArgumentGroup | argparse.ArgumentParser) -> None:
    """The bag options of ``riskcvar-costmap`` and ``riskcvar-import-bag`` (defaults: None, the
    config's value)."""
    d = BagConfig()
    group.add_argument("--cloud-topic", help="PointCloud2 topic (default: the bag's only one)")
    group.add_argument(
        "--odom-topic",
        help="Odometry / PoseStamped / PoseWithCovariance"
        "Stamped topic (default: the bag's only one)",
    )
    group.add_argument(
        "--history",
        type=float,
        help=f"seconds of scans aggregated per window (default {d.history_s})",
    )
    group.add_argument(
        "--stride", type=int, help=f"every n-th scan of them (default {d.scan_stride})"
    )
    group.add_argument(
        "--extrinsic",
        type=float,
        nargs=6,
        metavar=POSE_METAVAR,
        help="the sensor's pose in the odometry's child frame (default: /tf_static)",
    )
    group.add_argument(
        "--base-height",
        type=float,
        help="the odometry child frame's height "
        f"above the ground (default {d.base_height}: a footprint frame)",
    )


def config_from_args(args: argparse.Namespace, base: BagConfig | None = None) -> BagConfig:
    """``base`` (default: the defaults) with the bag options that were given."""
    given = {f: getattr(args, o) for o, f in BAG_OPTIONS.items() if getattr(args, o) is not None}
    return replace(base or BagConfig(), **given)
