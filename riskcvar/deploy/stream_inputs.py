"""The stream command's inputs: the samples of a directory of scans or of a bag's windows,
through the input checks (``riskcvar.deploy.sources``; the ground check once, ``levelled``),
read ahead in a background thread (``prefetched``)."""

from __future__ import annotations

import itertools
import logging
import math
import queue
import threading
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from time import perf_counter
from typing import Any

import numpy as np

from riskcvar.deploy.ground import check_level, ground_or_fail
from riskcvar.deploy.sources import (
    SelfBox,
    SensorPose,
    cloud_from_file,
    window_cloud,
)
from riskcvar.frames import invert
from riskcvar.io.pointcloud import PointCloud, transform
from riskcvar.io.readers import SUFFIXES
from riskcvar.io.rosbag import BagLog

log = logging.getLogger("riskcvar.deploy")

#: Seconds between a bag's windows (a window whose newest scan is the previous one's is skipped,
#: so a period below the scan interval gives one costmap per scan).
BAG_PERIOD = 0.1


@dataclass
class Sample:
    """One cloud of the command's input, robot frame: where it came from, its output name, its
    stamp (s; NaN for a file without ``--period``: 0 in a bag), the map frame, the sensor height,
    how long reading it took, the sensor's pose on the robot (``robot_T_sensor``, what the
    ground check compares with) and the points the input checks dropped, per reason."""

    cloud: PointCloud
    source: str
    name: str
    stamp: float
    relative_time: float
    map_frame: np.ndarray | None
    sensor_height: float
    read_s: float
    robot_T_sensor: np.ndarray
    counts: dict[str, int]


def scan_files(directory: str | Path) -> list[Path]:
    """The point cloud files (``riskcvar.io.pointcloud.SUFFIXES``) of a directory, by name."""
    directory = Path(directory)
    files = sorted(p for p in directory.iterdir() if p.suffix.lower() in SUFFIXES and p.is_file())
    if not files:
        raise ValueError(f"{directory}: no point cloud files ({', '.join(SUFFIXES)}) in it")
    return files


def file_samples(
    files: Sequence[Path],
    sensor: SensorPose,
    period: float | None = None,
    self_box: SelfBox | None = None,
    bin_columns: int = 4,
) -> Iterator[Sample]:
    """Each file as a sample, through ``cloud_from_file`` (origin and ``self_box`` points
    dropped; ``.bin`` files of ``bin_columns`` columns); file i at time ``i * period`` (None:
    NaN, as ``riskcvar-costmap`` gives a file, and stamp 0 in a bag)."""
    for i, path in enumerate(files):
        t0 = perf_counter()
        loaded = cloud_from_file(path, sensor, self_box, bin_columns)
        t = math.nan if period is None else i * period
        yield Sample(loaded.cloud, str(path), path.stem, t, t, None, sensor.z,
                     perf_counter() - t0, sensor.matrix(), loaded.counts)  # fmt: skip


def bag_samples(
    bag: BagLog,
    start: float | None = None,
    end: float | None = None,
    period: float = BAG_PERIOD,
    self_box: SelfBox | None = None,
) -> Iterator[Sample]:
    """A window every ``period`` s from ``start`` (default: the first full window,
    ``history_s``) to ``end`` (default: the last scan), each aggregated in the robot frame
    without origin and ``self_box`` points (``sources.window_cloud``). Of a truncated bag
    (``BagLog.cut``): every window before the cut, then its one error (``TruncatedBag``) where
    ``end`` lies after the cut, so the stream writes the costmaps before it and stops."""
    if period <= 0:
        raise ValueError(f"the period between windows must be > 0, got {period}")
    first = bag.cfg.history_s if start is None else start
    ends: Iterable[float] = itertools.count(first, period)
    if end is not None:
        ends = itertools.takewhile(lambda t: t <= end + 1e-9, ends)
    bag.window_level = logging.DEBUG  # one line per window is too many; the bar counts them
    windows = bag.windows(ends, strict=False)
    stem = Path(bag.path).stem
    while True:
        t0 = perf_counter()
        window = next(windows, None)
        if window is None:
            return
        cloud, counts = window_cloud(window, self_box)
        rel = window.relative_time
        robot_T_sensor = invert(window.map_frame) @ window.sensor_poses[0]
        yield Sample(cloud, f"{bag.path}:{bag.cloud_topic}", f"{stem}_t{rel:.3f}", window.time,
                     rel, window.map_frame, window.sensor_height, perf_counter() - t0,
                     robot_T_sensor, counts)  # fmt: skip


def levelled(samples: Iterable[Sample], level: str, segmentation: Any = None) -> Iterator[Sample]:
    """The samples after ``--level``'s ground check, run once, on the first sample (0.1 s of
    CPU: too slow for every cloud at sensor rate): ``check`` warns where the ground disagrees
    with the sensor pose, ``auto`` levels every sample with the first one's ground (a mount
    error is the same in every cloud; a bag's map frame takes the correction), ``off`` skips."""
    it = iter(samples)
    first = next(it, None)
    if first is None:
        return
    if level == "off":
        yield first
        yield from it
        return
    check = check_level(first.cloud.xyz, first.robot_T_sensor, source=first.source,
                        segmentation=segmentation)  # fmt: skip
    if level != "auto":
        yield first
        yield from it
        return
    check = ground_or_fail(check, Path(first.source))
    levelling = check.plane.levelling()
    lift = check.ground.height - check.given.height
    log.info("levelled every sample with the first one's ground: sensor %s", check.ground)
    for s in itertools.chain([first], it):
        frame = None if s.map_frame is None else s.map_frame @ invert(levelling)
        yield replace(s, cloud=transform(s.cloud, levelling), map_frame=frame,
                      sensor_height=s.sensor_height + lift,
                      robot_T_sensor=levelling @ s.robot_T_sensor)  # fmt: skip


class _Failed:
    def __init__(self, error: BaseException) -> None:
        self.error = error


_END = object()


def prefetched(items: Iterator[Any], depth: int = 2) -> Iterator[Any]:
    """``items`` produced in a background thread, up to ``depth`` ahead (0: in this thread),
    so reading the next cloud overlaps the work on this one (numpy and file reads release the
    GIL). An error of the producer is raised here, in order."""
    if depth <= 0:
        yield from items
        return
    q: queue.Queue = queue.Queue(maxsize=depth)
    stop = threading.Event()

    def put(item: Any) -> bool:
        while not stop.is_set():
            try:
                q.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def produce() -> None:
        try:
            for item in items:
                if not put(item):
                    return
        except BaseException as err:  # handed to the consumer, raised there
            put(_Failed(err))
        put(_END)

    thread = threading.Thread(target=produce, name="riskcvar-read", daemon=True)
    thread.start()
    try:
        while (item := q.get()) is not _END:
            if isinstance(item, _Failed):
                raise item.error
            yield item
    finally:
        stop.set()
        thread.join(timeout=5)  # before the caller closes what the producer reads
