"""``riskcvar-costmap``: risk-aware costmaps of a robot's point cloud at one or more risk levels.

    riskcvar-costmap scan.bin --kitti                     # the shipped model, alpha 0.9
    riskcvar-costmap scan.bin --model model.ckpt --kitti --alpha 0.9
    riskcvar-costmap scan.pcd --model model.onnx --sensor-pose 0.1 0 0.6 0 0.05 0 --alpha radial
    riskcvar-costmap run.bag  --model model.ckpt --cloud-topic /points --odom-topic /odom \
        --time 42.0 --alpha 0.5
    riskcvar-costmap scan.bin --model model.onnx --kitti --alpha 0.1 0.5 0.9   # one npz each

Input: a point cloud file (KITTI .bin, PCD, PLY, npz, npy) with the sensor's pose on the
robot (``riskcvar.deploy.sources``), or a ROS1 / ROS2 bag whose scans of ``--history`` seconds
ending at ``--time`` are aggregated with the odometry (``riskcvar.io.rosbag``). The cloud
goes through the same mapping code as the training data, with the mapping config the model
records (``riskcvar.deploy.predictor``), then through the model at the alpha image (a constant
in [0, 1], or ``radial``: 1 at the robot, 0 at the edge). The handcrafted baseline (mu, sigma,
Gaussian VaR / CVaR) comes along unless ``--no-baseline``, for the model's robot (the cost
config its labels were made with) unless ``--cost`` names another (with a warning:
``riskcvar.deploy.robot``); a file's sensor sits at that robot's sensor height by default.

Input checks (``run``): points at the sensor's origin and inside the robot's self box are
dropped, counted per reason; the ground near the robot (``riskcvar.deploy.ground``) is
compared with the sensor pose, a disagreement warned about, and ``--level auto`` levels the
cloud with the ground instead. The LiDAR's beams (``--lidar``, ``--beam-elevations-deg``)
feed the handcrafted cost's line-of-sight bound.

Output: an npz (``RiskCostmap.arrays``: var, cvar, known, alpha, resolution, origin, ...; grid
convention of ``riskcvar.grid``: arrays [row, col] = [y, x], the robot at the centre; unknown
cells NaN; the input checks' ``dropped_points`` per ``dropped_reasons``, ``sensor_level``
given / from the ground, ``level``; ``unfamiliar_score`` / ``unfamiliar_threshold``) and a PNG
next to it. A scan whose unfamiliar-terrain score (``riskcvar.unfamiliar``) is above the
model's threshold gets a warning: the learned costmap is then extrapolating. By default
``var`` / ``cvar`` are the label-free fallback blend (``riskcvar.deploy.deployed_rule``), which
leans on the handcrafted pair as the score rises, with the rule shipped in the package:
``model_var`` / ``model_cvar`` hold the network's own pair and ``fallback_weight`` the
handcrafted weight. ``--fallback RULE`` (a rule file of ``riskcvar-fallback``) applies another
rule, ``--no-fallback`` the model alone. Several ``--alpha`` give one npz each
(``NAME_a<alpha>.npz``) of the cloud mapped once (``riskcvar.deploy.risk_maps``): each
further alpha costs one network pass.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

import numpy as np

from riskcvar.alpha import parse_alpha
from riskcvar.calibrate import load_calibration
from riskcvar.cli import check_output, check_output_dir, configure_logging, run_command
from riskcvar.commands.bag_options import POSE_METAVAR
from riskcvar.commands.bag_options import add_arguments as add_bag_arguments
from riskcvar.commands.inputs import (
    LEVELS,
    POSE_CONVENTION,
    bag_input,
    cost_from_args,
    file_input,
)
from riskcvar.deploy.deployed_rule import deployed_rule
from riskcvar.deploy.output import check_alphas, npz_names, save
from riskcvar.deploy.predictor import load_predictor
from riskcvar.deploy.result import RiskCostmap
from riskcvar.deploy.risk_maps import risk_costmaps
from riskcvar.deploy.robot import baseline_cost
from riskcvar.deploy.sources import SensorPose, drop_record, drop_summary, parse_self_box
from riskcvar.io.rosbag import is_bag
from riskcvar.lidar import LIDARS, lidar, parse_elevations
from riskcvar.mapping import MappingConfig
from riskcvar.models.metadata import load_section

log = logging.getLogger("riskcvar.deploy")
#: Where the costmaps go without ``-o``.
OUT_DIR = Path("outputs/costmap")


# --- the command --------------------------------------------------------------------------


def _alpha_arg(text: str) -> float | str:
    try:
        return parse_alpha(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="riskcvar-costmap",
        description="Risk-aware (VaR / CVaR) costmap of a point cloud file or a ROS bag.",
        epilog=POSE_CONVENTION,
    )
    p.add_argument(
        "input",
        type=Path,
        help="point cloud file (.bin .pcd .ply .npz .npy) or "
        "bag (.bag, ROS2 bag directory, .db3, .mcap)",
    )
    p.add_argument(
        "--model",
        "--checkpoint",
        "--onnx",
        dest="model",
        type=Path,
        help="trained model: a .ckpt checkpoint or an .onnx file (riskcvar-export); default "
        "the shipped model (make train-full's, docs/model-card.md)",
    )
    p.add_argument(
        "--alpha",
        type=_alpha_arg,
        nargs="+",
        default=[0.9],
        help="risk levels in [0, 1] or 'radial' (default 0.9); several: one npz each "
        "(NAME_a<alpha>.npz), the cloud mapped once and each further alpha one network pass",
    )
    p.add_argument(
        "-o",
        "--out",
        type=Path,
        help="output npz (default outputs/costmap/<input name>.npz; several alphas: "
        "<name>_a<alpha>.npz); the PNG goes next to it",
    )
    p.add_argument(
        "--calibration",
        type=Path,
        help="alpha recalibration (riskcvar.calibrate JSON; replaces one an ONNX file records)",
    )
    rules = p.add_mutually_exclusive_group()
    rules.add_argument(
        "--fallback",
        type=Path,
        help="the fallback rule (riskcvar-fallback's rule file) of the blend of the learned "
        "and handcrafted maps by the unfamiliar-terrain score (default: the shipped rule)",
    )
    rules.add_argument("--no-fallback", action="store_true",
                       help="serve the model's own VaR / CVaR, no blend")  # fmt: skip
    p.add_argument("--no-png", action="store_true", help="write the npz only")
    p.add_argument("--compress", action="store_true",
                   help="deflate the npz (about a third smaller, slower to write)")  # fmt: skip
    p.add_argument(
        "--mapping",
        type=Path,
        help="mapping config instead of the model's: "
        "conf/mapping/*.yaml, a dataset.yaml or a .ckpt",
    )
    p.add_argument(
        "--cost",
        type=Path,
        help="cost config of the handcrafted baseline: a shipped robot (spot, husky), "
        "conf/cost/*.yaml, a dataset.yaml or a .ckpt (default: the model's robot; "
        "Spot for a model that records none)",
    )
    p.add_argument("--no-baseline", action="store_true", help="skip the handcrafted baseline")
    p.add_argument(
        "--pose-sigma",
        type=float,
        help="robot position uncertainty (m) the elevation map carries "
        "(default: the model's mapping.pose_sigma, as its training data)",
    )
    beams = p.add_mutually_exclusive_group()
    beams.add_argument(
        "--lidar",
        type=_lidar_arg,
        metavar="PRESET",
        help=f"the LiDAR's beam table for the negative-obstacle bound: {', '.join(LIDARS)} "
        "(riskcvar.lidar; --kitti: hdl64e)",
    )
    beams.add_argument(
        "--beam-elevations-deg",
        type=_elevations_arg,
        metavar="LIST",
        help="the beams' elevations in degrees, comma-separated (a unit's own calibration, "
        "e.g. an Ouster's beam_altitude_angles)",
    )
    beams.add_argument(
        "--beam-spacing-deg",
        type=float,
        help="one angle between the LiDAR's beams, evenly spaced "
        "(the negative-obstacle bound; default: the cost config's, VLP-16 2.0)",
    )
    p.add_argument(
        "--level",
        choices=LEVELS,
        default="check",
        help="the sensor's height, roll and pitch: 'check' (default) uses the given pose and "
        "warns when the ground near the robot disagrees; 'auto' takes them from that ground "
        "(x, y, yaw stay as given); 'off' trusts the pose unchecked",
    )
    p.add_argument(
        "--self-box",
        nargs="+",
        default=["robot"],
        metavar="BOX",
        help="the robot's body, whose points are dropped: 'robot' (default: the cost config's "
        "robot footprint, from 5 cm above the ground to its height, 5 cm margin), 'none', or "
        "X_MIN X_MAX Y_MIN Y_MAX Z_MIN Z_MAX (m, robot frame)",
    )
    p.add_argument("--threads", type=int, help="onnxruntime threads (default: all cores)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress messages")
    f = p.add_argument_group("point cloud file")
    where = f.add_mutually_exclusive_group()
    where.add_argument(
        "--sensor-height",
        type=float,
        help="a level sensor this high (m) above the ground under the robot (default: the "
        f"model's robot's sensor height; {SensorPose().z} for Spot)",
    )
    where.add_argument("--sensor-pose", type=float, nargs=6, metavar=POSE_METAVAR,
                       help="the sensor's pose in the robot frame (m, rad: see below)")  # fmt: skip
    where.add_argument(
        "--kitti",
        action="store_true",
        help="KITTI's Velodyne HDL-64E: 1.73 m above the road, --lidar hdl64e",
    )
    f.add_argument(
        "--bin-columns",
        type=int,
        choices=(3, 4),
        default=4,
        help="float32 columns of a .bin file: 4 (x, y, z, reflectance: KITTI, the default) or "
        "3 (x, y, z); a 4-column read whose reflectance is often negative is refused as N x 3",
    )
    bag = p.add_argument_group("ROS bag")
    bag.add_argument("--time", type=float, help="end of the scan window, seconds after the "
                     "first scan (default: the last scan)")  # fmt: skip
    add_bag_arguments(bag)
    return p


def _lidar_arg(text: str) -> str:
    try:
        return lidar(text).name
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


def _elevations_arg(text: str) -> tuple[float, ...]:
    try:
        return parse_elevations(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


def run(args: argparse.Namespace) -> list[RiskCostmap]:
    """The command's work, from parsed arguments; returns the costmaps it wrote, one per
    alpha (the cloud mapped once: ``risk_maps.risk_costmaps``)."""
    inputs = (args.input, args.model)
    check_alphas(args.alpha)
    outs = None
    if args.out is not None:
        out = check_output(args.out, ".npz", inputs)
        outs = [check_output(out.with_name(n), ".npz", inputs)
                for n in npz_names(out.stem, args.alpha)]  # fmt: skip
    else:  # the name of a bag's map is known after reading: check its folder now
        check_output_dir(OUT_DIR)
    mapping = load_section(MappingConfig, args.mapping, "mapping") if args.mapping else None
    predictor = load_predictor(args.model, mapping, args.threads)
    if args.calibration is not None:
        predictor.calibration = load_calibration(args.calibration)
    fallback = deployed_rule(predictor, args.fallback, not args.no_fallback,
                             not args.no_baseline)  # fmt: skip
    robot = baseline_cost(predictor, args.cost)
    box = parse_self_box(args.self_box, robot.robot)
    segmentation = predictor.mapping.segmentation
    read = bag_input if is_bag(args.input) else file_input
    got = read(args, box, segmentation, robot.robot.sensor_height)
    log.info("input checks: dropped %s; self box %s", drop_summary(got.counts, got.points), box)
    results = risk_costmaps(
        got.cloud,
        predictor,
        args.alpha,
        cost_from_args(args, got.sensor_height, robot),
        pose_sigma=args.pose_sigma,
        map_frame=got.map_frame,
        time=got.time,
        source=str(args.input),
        fallback=fallback,
    )
    if outs is None:
        outs = [check_output(OUT_DIR / n, ".npz", inputs) for n in npz_names(got.name, args.alpha)]
    for result, npz in zip(results, outs, strict=True):
        result.inputs = {
            **drop_record(got.counts),
            "sensor_level": got.check.array(),
            "level": np.asarray(args.level),
        }
        png = None if args.no_png else npz.with_suffix(".png")
        save(result, npz, png, compress=args.compress)
        log.info("wrote %s%s", npz, "" if png is None else f" and {png}")
    return results


def main(argv: list[str] | None = None) -> int:
    p = parser()
    args = p.parse_args(argv)
    configure_logging(args.quiet, p.prog)
    inputs = [args.input, args.model, args.mapping, args.cost, args.calibration, args.fallback]
    return run_command(p.prog, lambda: run(args), inputs)


if __name__ == "__main__":
    sys.exit(main())
