"""``riskcvar-stream``: one costmap per cloud over a directory of scans or a bag's whole range.

The command, over a directory of point cloud files (one costmap each, in name order) or a bag's
whole time range (a window every ``--period`` s from ``--start`` to ``--end``)::

    riskcvar-stream scans/ --model model.onnx --kitti --alpha 0.9 -o outputs/stream/kitti
    riskcvar-stream run.bag --model model.onnx --alpha 0.5 0.9 --ros-out costmaps --no-npz

It takes ``riskcvar-costmap``'s options (sensor pose, mapping, cost, bag topics, ...: the same
parser), writes one npz per sample (and alpha) into ``-o`` and, with ``--ros-out``, an output
bag of OccupancyGrid and GridMap messages (``riskcvar.deploy.ros_out``). Reading and writing run
in background threads (``--prefetch``), so they overlap the mapping of the cloud between. At the
end it prints the steady-state rate (samples after ``--warmup``, reading and writing included)
and the mean time of each stage.

A separate command, not a mode of ``riskcvar-costmap``: its input (a directory, a bag's whole
range), its outputs (a directory, a bag) and its report differ, while ``parser`` still reuses
every option of ``riskcvar-costmap`` (its parser is this one's parent).
"""

from __future__ import annotations

import argparse
import itertools
import logging
import math
import os
import sys
from collections.abc import Iterator
from pathlib import Path

import torch

from riskcvar.cli import check_output_dir, configure_logging, run_command
from riskcvar.commands import costmap as costmap_cmd
from riskcvar.commands.bag_options import BAG_OPTIONS
from riskcvar.commands.bag_options import config_from_args as bag_config
from riskcvar.commands.inputs import cost_from_args, sensor_from_args
from riskcvar.cost import CostConfig
from riskcvar.deploy.deployed_rule import deployed_rule
from riskcvar.deploy.predictor import load_predictor
from riskcvar.deploy.robot import baseline_cost
from riskcvar.deploy.ros_out import DEFAULT_FRAME, DEFAULT_PREFIX, CostmapBagWriter
from riskcvar.deploy.sources import (
    SensorPose,
    parse_self_box,
)
from riskcvar.deploy.stream import WARMUP, CostmapStream, StageTimer, stream_samples
from riskcvar.deploy.stream_inputs import (
    BAG_PERIOD,
    Sample,
    bag_samples,
    file_samples,
    levelled,
    scan_files,
)
from riskcvar.io.rosbag import BagLog, is_bag
from riskcvar.mapping import MappingConfig
from riskcvar.models.metadata import load_section

log = logging.getLogger("riskcvar.deploy")
OUT_DIR = Path("outputs/stream")


def parser() -> argparse.ArgumentParser:
    """``riskcvar-costmap``'s options (its parser is the parent), with the stream's input,
    outputs and report."""
    p = argparse.ArgumentParser(
        prog="riskcvar-stream",
        parents=[costmap_cmd.parser()],
        conflict_handler="resolve",
        add_help=False,
        description="Risk-aware costmaps of every scan of a directory or every window of a "
        "bag, the model loaded once; prints the steady-state rate and per-stage times.",
        epilog="Frames: the robot frame of riskcvar.grid (gravity-aligned, x forward, z = 0 on "
        "the ground under the robot); angles in radians. The output bag's grids: "
        "riskcvar.deploy.ros_out.",
    )
    (source,) = (a for a in p._actions if a.dest == "input")  # the parent's positional
    source.help = (
        "a directory of point cloud files (.bin .pcd .ply .npz .npy; one costmap each, in name "
        "order) or a bag (.bag, ROS2 bag directory, .db3, .mcap)"
    )
    p.add_argument(
        "-o",
        "--out",
        type=Path,
        help=f"output directory of the npz files (default {OUT_DIR}/<input name>)",
    )
    p.add_argument("--no-npz", action="store_true", help="write no npz (with --ros-out)")
    p.add_argument(
        "--png",
        action=argparse.BooleanOptionalAction,
        default=False,
        help="a PNG beside each npz (slow: ~1 s a figure at 400 x 400; default off)",
    )
    s = p.add_argument_group("stream")
    s.add_argument(
        "--ros-out",
        type=Path,
        help="output bag of nav_msgs/OccupancyGrid and grid_map_msgs/GridMap messages: "
        "a ROS2 bag directory, or NAME.bag for ROS1",
    )
    s.add_argument(
        "--storage",
        choices=("sqlite3", "mcap"),
        default="sqlite3",
        help="ROS2 storage of --ros-out (default sqlite3)",
    )
    s.add_argument(
        "--topic-prefix",
        default=DEFAULT_PREFIX,
        help=f"output topics' prefix (default {DEFAULT_PREFIX})",
    )
    s.add_argument(
        "--frame-id",
        default=DEFAULT_FRAME,
        help=f"files: the robot frame's name in the output bag (default {DEFAULT_FRAME}; "
        "a bag's costmaps are in its odometry frame)",
    )
    s.add_argument(
        "--grid-map-frame",
        help="write the GridMap in this frame (the gravity-aligned robot frame at each scan, "
        "on /tf from the header frame), axis-aligned as grid_map's tools assume "
        "(default: in the header frame, the map's heading in info.pose)",
    )
    s.add_argument(
        "--period",
        type=float,
        help=f"bag: seconds between windows (default {BAG_PERIOD}); files: seconds "
        "between the files' stamps (default: every stamp 0)",
    )
    s.add_argument(
        "--start",
        type=float,
        help="bag: the first window's end, s after the first "
        "scan (default: --history, the first full window)",
    )
    s.add_argument("--end", type=float, help="bag: the last window's end (default: the last scan)")
    s.add_argument("--limit", type=int, help="at most this many samples")
    s.add_argument(
        "--warmup",
        type=int,
        default=WARMUP,
        help=f"samples left out of the steady-state rate (default {WARMUP})",
    )
    s.add_argument(
        "--prefetch",
        type=int,
        default=2,
        help="clouds read ahead, and costmaps written behind, in background threads "
        "(default 2; 0: none)",
    )
    s.add_argument(
        "--workers",
        type=int,
        default=min(2, len(os.sched_getaffinity(0))),
        help="clouds mapped at once, each in a thread (default: 2 where 2 cores are free to "
        "use, else 1); onnxruntime then gets the cores / workers threads each",
    )
    s.add_argument("--time", type=float, help=argparse.SUPPRESS)  # riskcvar-costmap's; refused
    return p


def _check_args(args: argparse.Namespace) -> None:
    costmap_cmd.check_alphas(args.alpha)
    if args.time is not None:
        raise ValueError("--time is riskcvar-costmap's (one window): a stream takes --start/--end")
    if args.limit is not None and args.limit < 1:
        raise ValueError(f"--limit must be >= 1, got {args.limit}")
    if args.no_npz and args.ros_out is None:
        raise ValueError("--no-npz without --ros-out would write nothing")
    if args.period is not None and not (math.isfinite(args.period) and args.period >= 0):
        raise ValueError(f"--period must be a finite number >= 0, got {args.period}")


def _samples(
    args: argparse.Namespace, stack: list, robot: CostConfig, sensor: SensorPose
) -> tuple[Iterator[Sample], str]:
    """The input's samples (before ``levelled``; ``robot``'s self box, a file's ``sensor``)
    and the output bag's frame."""
    box = parse_self_box(args.self_box, robot.robot)
    if is_bag(args.input):
        bag = BagLog(args.input, bag_config(args))
        stack.append(bag)
        period = BAG_PERIOD if args.period is None else args.period
        return bag_samples(bag, args.start, args.end, period, box), bag.world_frame
    if not args.input.is_dir():
        raise ValueError(f"{args.input}: neither a directory of point cloud files nor a bag "
                         "(riskcvar-costmap takes a single file)")  # fmt: skip
    bag_options = [args.start, args.end, *(getattr(args, k) for k in BAG_OPTIONS)]
    if any(v is not None for v in bag_options):
        raise ValueError(f"{args.input} is a directory of files: --start, --end and the bag "
                         "options are for bags")  # fmt: skip
    files = scan_files(args.input)
    return file_samples(files, sensor, args.period, box, args.bin_columns), args.frame_id


def run(args: argparse.Namespace) -> StageTimer:
    """The command's work, from parsed arguments; returns the stream's timer."""
    _check_args(args)
    inputs = (args.input, args.model)
    out = None
    if not args.no_npz:
        out = check_output_dir(args.out or OUT_DIR / args.input.stem, inputs)
    ros_out = None if args.ros_out is None else check_output_dir(args.ros_out, inputs)
    if ros_out is not None and ros_out.exists():
        raise FileExistsError(f"output bag {ros_out} exists: choose another --ros-out")
    mapping = load_section(MappingConfig, args.mapping, "mapping") if args.mapping else None
    if args.workers < 1:
        raise ValueError(f"--workers must be >= 1, got {args.workers}")
    # each worker's network on its share of the cores: threads that outnumber them only spin
    threads = args.threads or max(1, len(os.sched_getaffinity(0)) // args.workers)
    torch.set_num_threads(threads)
    predictor = load_predictor(args.model, mapping, threads)
    robot = baseline_cost(predictor, args.cost)
    sensor = sensor_from_args(args, robot.robot.sensor_height)
    stream = CostmapStream(
        predictor,
        args.alpha[0],
        cost=cost_from_args(args, sensor.z, robot),
        baseline=not args.no_baseline,
        mapping=mapping,
        threads=threads,
        calibration=args.calibration,
        fallback=deployed_rule(
            predictor, args.fallback, not args.no_fallback, not args.no_baseline
        ),
        pose_sigma=args.pose_sigma,
        warmup=args.warmup,
    )
    g = stream.mapping.grid
    stack: list = []  # what to close, the output bag last in, first out
    try:
        samples, frame = _samples(args, stack, robot, sensor)
        samples = levelled(samples, args.level, stream.mapping.segmentation)
        writer = None
        if ros_out is not None:
            writer = CostmapBagWriter(ros_out, frame, topic_prefix=args.topic_prefix,
                                      storage=args.storage,
                                      grid_map_frame=args.grid_map_frame)  # fmt: skip
            stack.append(writer)
        stream_samples(stream, itertools.islice(samples, args.limit), alphas=args.alpha, out=out,
                       writer=writer, png=args.png, compress=args.compress,
                       prefetch=args.prefetch, workers=args.workers,
                       write_behind=args.prefetch, progress=not args.quiet,
                       desc=f"costmaps of {args.input.name} ({g.size} x {g.size})")  # fmt: skip
    finally:
        for item in reversed(stack):
            item.close()
    if not len(stream.timer):
        raise ValueError(f"{args.input}: no sample (a bag shorter than its first window?)")
    where = [str(p) for p in (out, ros_out) if p is not None]
    log.info("wrote %d costmaps to %s", len(stream.timer), " and ".join(where))
    print(f"{g.size} x {g.size} cells of {g.resolution} m, model {predictor.path}, alpha "
          f"{', '.join(map(str, args.alpha))}")  # fmt: skip
    print(stream.timer.report())
    return stream.timer


def main(argv: list[str] | None = None) -> int:
    p = parser()
    args = p.parse_args(argv)
    configure_logging(args.quiet, p.prog)
    inputs = [args.input, args.model, args.mapping, args.cost, args.calibration, args.fallback]
    return run_command(p.prog, lambda: run(args), inputs)


if __name__ == "__main__":
    sys.exit(main())
