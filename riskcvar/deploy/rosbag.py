"""Robot logs in ROS1 / ROS2 bags: PointCloud2 scans and odometry, read with ``rosbags``.

A bag holds what the simulator's ``Realisation`` holds: scans in their sensor frame with their
times, and the robot's believed poses (odometry). ``BagLog`` opens a bag, resolves the topics
(the ones named, or the bag's only PointCloud2 / odometry topic), reads the odometry and the
static transforms once, then streams *scan windows*: the scans of ``history_s`` seconds ending
at a time, every ``scan_stride``-th one counted back from the newest, aggregated by
``riskcvar.frames.aggregate`` in the robot frame at the newest scan's pose -- what
``riskcvar.data.sample`` does with simulated scans.

Conventions and assumptions:

* times are the messages' header stamps in seconds (the bag's own time where a stamp is 0);
  *relative* times count from the first scan's stamp;
* the odometry's world frame is gravity-aligned (z up), as IMU-fused odometry is;
* the sensor's pose in the odometry's child frame (the robot's base) is ``extrinsic`` (x, y, z,
  roll, pitch, yaw) when given, else it comes from /tf_static, else it is the identity when the
  cloud's frame is that child frame itself; ``base_height`` is the base frame's height above
  the ground (0 for a footprint frame);
* poses between odometry messages are interpolated (linear position, slerp rotation); a scan
  further than ``max_odom_gap_s`` from every odometry message is an error;
* per-point time stamps (motion de-skewing) and the dynamic /tf tree are not used.
"""

from __future__ import annotations

import argparse
import bisect
import logging
from collections import deque
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from riskcvar.frames import aggregate, invert, pose_from_quaternion, pose_from_rpy, robot_frame
from riskcvar.io.pointcloud import INTENSITY_NAMES, PointCloud, drop_nonfinite

log = logging.getLogger("riskcvar.deploy")

CLOUD_TYPES = ("sensor_msgs/msg/PointCloud2",)
POSE_TYPES = (
    "nav_msgs/msg/Odometry",
    "geometry_msgs/msg/PoseStamped",
    "geometry_msgs/msg/PoseWithCovarianceStamped",
)
TF_STATIC = "/tf_static"
#: sensor_msgs/PointField datatypes -> numpy
POINTFIELD_DTYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}
_EPS = 1e-6


class BagError(ValueError):
    """A bag that cannot give what was asked for; the message names the bag and the topic."""


@dataclass
class BagConfig:
    """Which topics, and how scans become one cloud (module docstring). ``cloud_topic`` /
    ``odom_topic`` None: the bag's only PointCloud2 / odometry (Odometry, PoseStamped,
    PoseWithCovarianceStamped) topic. ``extrinsic``: the sensor's x, y, z (m), roll, pitch,
    yaw (rad) in the odometry's child frame; None: from /tf_static. The defaults match the
    simulator's samples (``SimConfig``: 2 s of scans, every 2nd)."""

    cloud_topic: str | None = None
    odom_topic: str | None = None
    history_s: float = 2.0
    scan_stride: int = 2
    base_height: float = 0.0
    extrinsic: list[float] | None = None
    max_odom_gap_s: float = 0.25

    def __post_init__(self) -> None:
        if self.history_s < 0 or self.scan_stride < 1 or self.max_odom_gap_s < 0:
            raise ValueError(
                f"need history_s >= 0, scan_stride >= 1 and max_odom_gap_s >= 0: {self}"
            )
        if self.extrinsic is not None and len(self.extrinsic) != 6:
            raise ValueError(
                f"extrinsic must be 6 numbers (x y z roll pitch yaw), got {self.extrinsic}"
            )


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


def is_bag(path: str | Path) -> bool:
    """A ROS1 ``.bag`` file, a ROS2 bag directory (``metadata.yaml``) or one of its storage
    files (``.db3``, ``.mcap``)."""
    p = Path(path)
    return p.suffix in (".bag", ".db3", ".mcap") or (p.is_dir() and (p / "metadata.yaml").is_file())


def bag_root(path: str | Path) -> Path:
    """What ``rosbags`` opens: the ``.bag`` file, or the ROS2 bag's directory."""
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"no bag at {p}")
    if p.suffix in (".db3", ".mcap") and (p.parent / "metadata.yaml").is_file():
        return p.parent
    return p


# --- messages -> arrays -----------------------------------------------------------------------


def stamp_of(msg: Any, bag_ns: int) -> float:
    """A message's header stamp (s), or the bag's time where the stamp is 0."""
    st = msg.header.stamp
    t = int(st.sec) + 1e-9 * int(st.nanosec)
    return t if t > 0 else bag_ns * 1e-9


def decode_pointcloud2(msg: Any, source: str) -> PointCloud:
    """A sensor_msgs/PointCloud2 as a PointCloud (sensor frame, float32); x, y, z required,
    intensity under any name of ``INTENSITY_NAMES``; NaN points kept (callers drop, counted).
    ``source`` names the bag and topic in errors."""
    fields = {f.name.lower(): f for f in msg.fields}
    names = [f.name for f in msg.fields]
    missing = [c for c in "xyz" if c not in fields]
    if missing:
        raise BagError(f"{source}: PointCloud2 has no field {missing} (fields {names})")
    n, step, row_step = int(msg.width) * int(msg.height), int(msg.point_step), int(msg.row_step)
    if n == 0:
        return PointCloud(np.zeros((0, 3), np.float32))
    if step <= 0 or row_step < int(msg.width) * step:
        raise BagError(
            f"{source}: PointCloud2 point_step {step} / row_step {row_step} are "
            f"inconsistent with width {msg.width}"
        )
    data = np.asarray(msg.data, dtype=np.uint8)
    need = row_step * int(msg.height)
    if data.size < need:
        raise BagError(
            f"{source}: PointCloud2 data is truncated: {data.size} bytes, header "
            f"says {msg.height} x {row_step}"
        )
    rows = data[:need].reshape(int(msg.height), row_step)[:, : int(msg.width) * step]
    order = ">" if msg.is_bigendian else "<"
    wanted = ["x", "y", "z", *[a for a in INTENSITY_NAMES if a in fields][:1]]
    formats = []
    for name in wanted:
        f = fields[name]
        if f.datatype not in POINTFIELD_DTYPES:
            raise BagError(
                f"{source}: field {f.name!r} has unknown PointField datatype "
                f"{f.datatype} (known: {sorted(POINTFIELD_DTYPES)})"
            )
        dt = np.dtype(order + POINTFIELD_DTYPES[f.datatype])
        if f.offset + dt.itemsize > step:
            raise BagError(
                f"{source}: field {f.name!r} (offset {f.offset}, {dt}) lies beyond "
                f"point_step {step}"
            )
        formats.append(dt)
    offsets = [int(fields[name].offset) for name in wanted]
    dtype = np.dtype({"names": wanted, "formats": formats, "offsets": offsets, "itemsize": step})
    points = np.ascontiguousarray(rows).view(dtype).reshape(-1)
    xyz = np.stack([points[c].astype(np.float32) for c in "xyz"], axis=1)
    intensity = points[wanted[3]].astype(np.float32) if len(wanted) == 4 else None
    return PointCloud(xyz, intensity)


def pose_of(msg: Any, msgtype: str) -> np.ndarray:
    """world_T_base of an Odometry / PoseStamped / PoseWithCovarianceStamped message."""
    pose = msg.pose.pose if msgtype != "geometry_msgs/msg/PoseStamped" else msg.pose
    p, q = pose.position, pose.orientation
    return pose_from_quaternion((p.x, p.y, p.z), (q.x, q.y, q.z, q.w))


def _frame(name: str) -> str:
    return name.lstrip("/")


# --- odometry ---------------------------------------------------------------------------------


@dataclass
class Odometry:
    """Odometry poses ``world_T_base`` (N, 4, 4) at increasing ``times`` (N,) (s)."""

    times: np.ndarray
    poses: np.ndarray
    source: str
    child_frame: str = ""
    max_gap_s: float = 0.25
    _slerp: Any = field(default=None, repr=False)

    def __post_init__(self) -> None:
        order = np.argsort(self.times, kind="stable")
        t, keep = np.unique(np.asarray(self.times, np.float64)[order], return_index=True)
        self.times, self.poses = t, np.asarray(self.poses, np.float64)[order][keep]
        if len(self.times) == 0:
            raise BagError(f"{self.source}: no odometry messages")
        if len(self.times) > 1:
            self._slerp = Slerp(self.times, Rotation.from_matrix(self.poses[:, :3, :3]))
        steps = np.linalg.norm(np.diff(self.poses[:, :3, 3], axis=0), axis=1)
        self._distance = np.concatenate([[0.0], np.cumsum(steps)])

    def _check(self, t: np.ndarray) -> np.ndarray:
        t = np.atleast_1d(np.asarray(t, np.float64))
        i = np.clip(np.searchsorted(self.times, t), 1, max(1, len(self.times) - 1))
        near = np.minimum(
            np.abs(t - self.times[i - 1]), np.abs(t - self.times[i % len(self.times)])
        )
        bad = near > self.max_gap_s + _EPS
        if bad.any():
            raise BagError(
                f"{self.source}: no odometry within {self.max_gap_s} s of t = "
                f"{t[bad][0]:.3f} s (odometry covers {self.times[0]:.3f} .. {self.times[-1]:.3f} s)"
            )
        return t

    def at(self, t: Sequence[float] | np.ndarray) -> np.ndarray:
        """Interpolated poses (len(t), 4, 4); a time within ``max_gap_s`` beyond the ends gets
        the end pose."""
        t = self._check(t)
        out = np.tile(np.eye(4), (len(t), 1, 1))
        if self._slerp is None:
            out[:] = self.poses[0]
            return out
        tc = np.clip(t, self.times[0], self.times[-1])
        out[:, :3, :3] = self._slerp(tc).as_matrix()
        for k in range(3):
            out[:, k, 3] = np.interp(tc, self.times, self.poses[:, k, 3])
        return out

    def distance_at(self, t: Sequence[float] | np.ndarray) -> np.ndarray:
        """Path length (m) travelled from the first odometry message to each time."""
        return np.interp(self._check(t), self.times, self._distance)


# --- static transforms ------------------------------------------------------------------------


def static_transform(
    edges: dict[tuple[str, str], np.ndarray], parent: str, child: str
) -> np.ndarray | None:
    """``parent_T_child`` through a tree of ``(parent, child) -> parent_T_child`` edges (walked
    both ways), None when the frames are not connected."""
    graph: dict[str, list[tuple[str, np.ndarray]]] = {}
    for (a, b), T in edges.items():
        graph.setdefault(a, []).append((b, T))
        graph.setdefault(b, []).append((a, invert(T)))
    todo, seen = deque([(parent, np.eye(4))]), {parent}
    while todo:
        frame, T = todo.popleft()
        if frame == child:
            return T
        for nxt, step in graph.get(frame, []):
            if nxt not in seen:
                seen.add(nxt)
                todo.append((nxt, T @ step))
    return None


# --- windows ----------------------------------------------------------------------------------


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


class BagLog:
    """An open bag: its scan and odometry topics, odometry, and scan windows (module docstring).

    Use as a context manager, or call ``close()``."""

    def __init__(self, path: str | Path, cfg: BagConfig | None = None) -> None:
        from rosbags.highlevel import AnyReader, AnyReaderError
        from rosbags.typesys import Stores, get_typestore

        self.path, self.cfg = bag_root(path), cfg or BagConfig()
        try:
            self.reader = AnyReader(
                [self.path], default_typestore=get_typestore(Stores.ROS2_HUMBLE)
            )
            self.reader.open()
        except AnyReaderError as err:
            raise BagError(f"{self.path}: cannot read the bag: {err}") from err
        try:
            self._setup()
        except BaseException:
            self.close()
            raise

    def _setup(self) -> None:
        topics = self.reader.topics
        if not topics or self.reader.message_count == 0:
            raise BagError(f"{self.path}: the bag is empty (no messages)")
        self.topics = {name: (info.msgtype, info.msgcount) for name, info in topics.items()}
        self.cloud_topic = self._resolve(
            self.cfg.cloud_topic, CLOUD_TYPES, "point cloud", "cloud_topic (--cloud-topic)"
        )
        self.odom_topic = self._resolve(
            self.cfg.odom_topic, POSE_TYPES, "odometry", "odom_topic (--odom-topic)"
        )
        self.odometry = self._read_odometry()
        self.static = self._read_static()
        self._extrinsics: dict[str, np.ndarray] = {}
        self.first_time: float | None = None
        self.window_level = logging.INFO  # of the one-line summary of each window

    def close(self) -> None:
        if getattr(self.reader, "stack", None):
            self.reader.close()

    def __enter__(self) -> BagLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _listing(self) -> str:
        return ", ".join(f"{n} ({t}, {c} msgs)" for n, (t, c) in sorted(self.topics.items()))

    def _resolve(self, topic: str | None, types: tuple[str, ...], what: str, option: str) -> str:
        if topic:
            if topic not in self.topics:
                raise BagError(
                    f"{self.path}: no topic {topic!r} in the bag; it has: {self._listing()}"
                )
            msgtype, count = self.topics[topic]
            if msgtype not in types:
                raise BagError(
                    f"{self.path}: topic {topic!r} holds {msgtype}, not {what} ({', '.join(types)})"
                )
            if count == 0:
                raise BagError(f"{self.path}: topic {topic!r} has no messages")
            return topic
        found = sorted(n for n, (t, c) in self.topics.items() if t in types and c > 0)
        if len(found) == 1:
            return found[0]
        if not found:
            raise BagError(
                f"{self.path}: no {what} topic ({', '.join(types)}) with messages; "
                f"the bag has: {self._listing()}"
            )
        raise BagError(f"{self.path}: several {what} topics {found}: choose one with {option}")

    def _connections(self, topic: str) -> list:
        return [c for c in self.reader.connections if c.topic == topic]

    def _messages(self, topic: str) -> Iterator[tuple[Any, int, str]]:
        for con, bag_ns, raw in self.reader.messages(connections=self._connections(topic)):
            yield self.reader.deserialize(raw, con.msgtype), bag_ns, con.msgtype

    def _read_odometry(self) -> Odometry:
        source = f"{self.path}:{self.odom_topic}"
        times, poses, child = [], [], ""
        for msg, bag_ns, msgtype in self._messages(self.odom_topic):
            times.append(stamp_of(msg, bag_ns))
            try:
                poses.append(pose_of(msg, msgtype))
            except ValueError as err:
                raise BagError(f"{source}: bad pose at t = {times[-1]:.3f} s: {err}") from err
            child = child or _frame(getattr(msg, "child_frame_id", "") or "")
        odom = Odometry(np.array(times), np.array(poses), source, child, self.cfg.max_odom_gap_s)
        log.info(
            "read %d odometry poses from %s (%.1f s)",
            len(odom.times),
            source,
            odom.times[-1] - odom.times[0],
        )
        return odom

    def _read_static(self) -> dict[tuple[str, str], np.ndarray]:
        edges: dict[tuple[str, str], np.ndarray] = {}
        if TF_STATIC not in self.topics:
            return edges
        for msg, _, _ in self._messages(TF_STATIC):
            for tf in msg.transforms:
                t, q = tf.transform.translation, tf.transform.rotation
                key = (_frame(tf.header.frame_id), _frame(tf.child_frame_id))
                edges[key] = pose_from_quaternion((t.x, t.y, t.z), (q.x, q.y, q.z, q.w))
        return edges

    def extrinsic(self, frame_id: str) -> np.ndarray:
        """``base_T_sensor`` of a cloud frame (module docstring for where it comes from)."""
        if self.cfg.extrinsic is not None:
            e = self.cfg.extrinsic
            return pose_from_rpy(e[:3], e[3:])
        if frame_id not in self._extrinsics:
            base = self.odometry.child_frame
            T = np.eye(4) if frame_id == base or not frame_id else None
            if T is None and base:
                T = static_transform(self.static, base, frame_id)
            if T is None:
                raise BagError(
                    f"{self.path}: no transform from the odometry's frame {base or '(unnamed)'!r}"
                    f" to the cloud's frame {frame_id!r} on {TF_STATIC}: give the sensor's pose "
                    "in the base frame (extrinsic, --extrinsic x y z roll pitch yaw)"
                )
            self._extrinsics[frame_id] = T
        return self._extrinsics[frame_id]

    def scans(self) -> Iterator[StampedScan]:
        """Every scan of the cloud topic, in bag order, NaN / inf points dropped (counted)."""
        source = f"{self.path}:{self.cloud_topic}"
        for msg, bag_ns, _ in self._messages(self.cloud_topic):
            cloud = decode_pointcloud2(msg, source)
            clean, _ = drop_nonfinite(cloud)
            t = stamp_of(msg, bag_ns)
            if self.first_time is None:
                self.first_time = t
            yield StampedScan(t, clean, _frame(msg.header.frame_id), len(cloud))

    def windows(self, ends: Iterable[float | None], strict: bool = True) -> Iterator[ScanWindow]:
        """The scan windows ending at increasing relative times ``ends`` (s after the first
        scan; None: the last scan), streamed in one pass over the bag. An end after the last
        scan is an error (``strict``) or ends the stream; a window whose newest scan is the
        previous window's is skipped."""
        wanted = iter(ends)
        end = next(wanted, _DONE)
        buffer: deque[StampedScan] = deque()
        keep = self.cfg.history_s + 1.0
        newest: list[float] = []

        def emit() -> Iterator[ScanWindow]:
            window = self._window(buffer, end)
            if not newest or window.time != newest[-1]:
                newest.append(window.time)
                yield window

        for scan in self.scans():
            while end not in (_DONE, None) and scan.time > self._absolute(end) + _EPS:
                yield from emit()
                end = next(wanted, _DONE)
            if end is _DONE:
                return
            _insert(buffer, scan)
            while buffer[0].time < buffer[-1].time - keep:
                buffer.popleft()
        if self.first_time is None:
            raise BagError(f"{self.path}:{self.cloud_topic}: no scans")
        last = buffer[-1].time - self.first_time
        while end is not _DONE:
            if end is not None and end > last + _EPS:
                if not strict:
                    return
                raise BagError(
                    f"{self.path}:{self.cloud_topic}: time {end:.3f} s is after "
                    f"the last scan ({last:.3f} s)"
                )
            yield from emit()
            end = next(wanted, _DONE)

    def window_at(self, end: float | None = None) -> ScanWindow:
        """The one scan window ending at relative time ``end`` (None: the last scan)."""
        return next(self.windows([end]))

    def _absolute(self, relative: float) -> float:
        assert self.first_time is not None
        return self.first_time + relative

    def _window(self, buffer: deque[StampedScan], end: float | None) -> ScanWindow:
        source = f"{self.path}:{self.cloud_topic}"
        t_end = buffer[-1].time if end is None else self._absolute(end)
        upto = [s for s in buffer if s.time <= t_end + _EPS]
        if not upto:
            raise BagError(
                f"{source}: no scan at or before t = {end:.3f} s (the first scan is at 0 s)"
            )
        newest = upto[-1].time
        inside = [s for s in upto if s.time >= newest - self.cfg.history_s - _EPS]
        chosen = inside[::-1][:: self.cfg.scan_stride]
        times = np.array([s.time for s in chosen])
        base = self.odometry.at(times)
        poses = np.stack(
            [b @ self.extrinsic(s.frame_id) for b, s in zip(base, chosen, strict=True)]
        )
        window = ScanWindow(
            chosen, poses, base[0], newest, newest - self.first_time, self.cfg.base_height
        )
        log.log(
            self.window_level,
            "aggregated %d scans of %s (%.2f s ending at t = %.2f s, every %s): %s points, %s "
            "dropped with NaN/inf",
            len(chosen),
            source,
            newest - times[-1],
            window.relative_time,
            _nth(self.cfg.scan_stride),
            f"{window.points:,}",
            f"{window.dropped:,}",
        )
        return window


_DONE = object()


def _insert(buffer: deque[StampedScan], scan: StampedScan) -> None:
    """Keep the buffer sorted by time (bags are in receive order; stamps may interleave)."""
    if not buffer or scan.time >= buffer[-1].time:
        buffer.append(scan)
        return
    times = [s.time for s in buffer]
    buffer.insert(bisect.bisect_right(times, scan.time), scan)


def _nth(n: int) -> str:
    return "scan" if n == 1 else f"{n}{'nd' if n == 2 else 'rd' if n == 3 else 'th'}"
