"""Robot logs in ROS1 / ROS2 bags: PointCloud2 scans and odometry, read with ``rosbags``.

A bag holds what the simulator's ``Realisation`` holds: scans in their sensor frame with their
times, and the robot's believed poses (odometry). ``BagLog`` opens a bag, resolves the topics
(the ones named, or the bag's only PointCloud2 / odometry topic), reads the odometry and the
static transforms once, then streams *scan windows*: the scans of ``history_s`` seconds ending
at a time, every ``scan_stride``-th one counted back from the newest, aggregated by
``riskcvar.io.pointcloud.aggregate`` in the robot frame at the newest scan's pose -- what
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
* per-point time stamps (motion de-skewing) and the dynamic /tf tree are not used;
* a bag cut short (or whose index is missing) is read in file order up to its cut
  (``riskcvar.io.bag_recovery``): its scans and windows before the cut, then one
  ``TruncatedBag`` error that names it and says after how many messages it is cut.
"""

from __future__ import annotations

import logging
import struct
from collections import deque
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from riskcvar.frames import pose_from_quaternion, pose_from_rpy
from riskcvar.io.bag_recovery import Cut, recover, sqlite_cut
from riskcvar.io.odometry import Odometry
from riskcvar.io.pointcloud import drop_nonfinite
from riskcvar.io.ros_messages import BagError, decode_pointcloud2, pose_of, stamp_of
from riskcvar.io.tf import static_transform
from riskcvar.io.windows import ScanWindow, StampedScan, insert_sorted, nth

log = logging.getLogger("riskcvar.io")


CLOUD_TYPES = ("sensor_msgs/msg/PointCloud2",)
POSE_TYPES = (
    "nav_msgs/msg/Odometry",
    "geometry_msgs/msg/PoseStamped",
    "geometry_msgs/msg/PoseWithCovarianceStamped",
)
TF_STATIC = "/tf_static"
_EPS = 1e-6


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


#: The first bytes of a ROS 1 bag, a ROS 2 bag's sqlite3 storage and its MCAP storage.
ROS1_MAGIC, SQLITE_MAGIC, MCAP_MAGIC = b"#ROSBAG V2.0\n", b"SQLite format 3\x00", b"\x89MCAP0\r\n"


def check_bag(path: Path) -> None:
    """Refuse, in words, what is no bag before ``rosbags`` parses it (whose errors on such
    input are a decoding error or a missing key): a ``.bag`` without ROS 1's header, a ROS 2
    directory whose ``metadata.yaml`` is empty or not a bag's, storage without its magic."""
    if path.is_dir():
        meta = path / "metadata.yaml"
        try:
            import yaml

            info = yaml.safe_load(meta.read_text(errors="replace")) if meta.is_file() else None
        except yaml.YAMLError:
            info = None
        if not isinstance(info, dict) or not isinstance(
            info.get("rosbag2_bagfile_information"), dict
        ):
            raise BagError(f"{path}: not a ROS 2 bag (its metadata.yaml is missing, empty or "
                           "not a rosbag2 bagfile's)")  # fmt: skip
        return
    with path.open("rb") as f:
        head = f.read(16)
    magic = {".bag": ROS1_MAGIC, ".db3": SQLITE_MAGIC, ".mcap": MCAP_MAGIC}.get(path.suffix)
    if magic is not None and not head.startswith(magic):
        kind = {".bag": "a ROS 1 bag", ".db3": "an sqlite3 file", ".mcap": "an MCAP file"}
        raise BagError(f"{path}: not {kind[path.suffix]} (its first bytes are not "
                       f"{magic!r}): a damaged or misnamed file")  # fmt: skip


def _frame(name: str) -> str:
    return name.lstrip("/")


class BagLog:
    """An open bag: its scan and odometry topics, odometry, and scan windows (module docstring).

    Use as a context manager, or call ``close()``."""

    def __init__(self, path: str | Path, cfg: BagConfig | None = None) -> None:
        self.path, self.cfg = bag_root(path), cfg or BagConfig()
        check_bag(self.path)
        #: where a truncated bag was cut (None: a whole bag): ``riskcvar.io.bag_recovery``
        self.cut: Cut | None = None
        self._cut_raised = False
        self.reader = self._open()
        try:
            self._setup()
        except BagError as err:
            if self.cut is None:
                self.close()
                raise
            self._cut_raised = True
            self.close()
            raise BagError(f"{err}; the bag is {self.cut.summary}") from None
        except BaseException:
            self.close()
            raise
        if self.cut is not None:
            log.info("%s: read in file order up to its cut", self.cut.error())

    def _open(self) -> Any:
        """``rosbags``' reader of the bag, or where the bag is truncated (or its index is
        missing) the messages before the cut (``bag_recovery.recover``: ``self.cut`` says
        where it is, and reading past it raises ``cut_error()``)."""
        from rosbags.highlevel import AnyReader, AnyReaderError
        from rosbags.typesys import Stores, get_typestore

        store = get_typestore(Stores.ROS2_HUMBLE)
        failed: BaseException | None = None
        if not sqlite_cut(self.path):  # rosbags would read the cut page as zeros
            try:
                reader = AnyReader([self.path], default_typestore=store)
                reader.open()
                return reader
            except (AnyReaderError, UnicodeDecodeError, KeyError, IndexError, struct.error) as err:
                failed = err
        why = type(failed).__name__ if failed else "a short database"
        damaged = BagError(
            f"{self.path}: cannot read the bag: its index or metadata is damaged ({why})"
        )
        try:
            recovered = recover(self.path, store)
        except (AnyReaderError, UnicodeDecodeError, KeyError, IndexError, struct.error):
            raise damaged from None
        if recovered is None:
            raise damaged from None
        reader, self.cut = recovered
        return reader

    def cut_error(self) -> BagError:
        """The one error of a truncated bag read up to its cut: it names the bag and says
        after how many messages it is cut."""
        assert self.cut is not None
        self._cut_raised = True
        return self.cut.error()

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
        """Close the bag; a truncated one whose cut nobody read up to says so (a warning)."""
        if getattr(self.reader, "stack", None):
            self.reader.close()
        if self.cut is not None and not self._cut_raised:
            self._cut_raised = True
            log.warning("%s; what was read lies before the cut", self.cut.error())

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
        times, poses, child, world = [], [], "", ""
        for msg, bag_ns, msgtype in self._messages(self.odom_topic):
            times.append(stamp_of(msg, bag_ns))
            try:
                poses.append(pose_of(msg, msgtype))
            except ValueError as err:
                raise BagError(f"{source}: bad pose at t = {times[-1]:.3f} s: {err}") from err
            child = child or _frame(getattr(msg, "child_frame_id", "") or "")
            world = world or _frame(msg.header.frame_id or "")
        #: the odometry's (world) frame, in which a window's ``map_frame`` is expressed
        self.world_frame = world or "odom"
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
        """Every scan of the cloud topic, in bag order, NaN / inf points dropped (counted); of
        a truncated bag, those before the cut, then ``cut_error()``."""
        yield from self._scans()
        if self.cut is not None:
            raise self.cut_error()

    def _scans(self) -> Iterator[StampedScan]:
        source = f"{self.path}:{self.cloud_topic}"
        for msg, bag_ns, _ in self._messages(self.cloud_topic):
            cloud = decode_pointcloud2(msg, source)
            clean, _ = drop_nonfinite(cloud)
            t = stamp_of(msg, bag_ns)
            if self.first_time is None:
                self.first_time = t
            yield StampedScan(t, clean, _frame(msg.header.frame_id), len(cloud))

    def _window_scans(self) -> Iterator[StampedScan]:
        """The scans windows are made of: of a truncated bag, those the odometry before the
        cut covers (a scan after its last pose is after the cut as well)."""
        last = self.odometry.times[-1] + self.cfg.max_odom_gap_s + _EPS
        for scan in self._scans():
            if self.cut is not None and scan.time > last:
                return
            yield scan

    def windows(self, ends: Iterable[float | None], strict: bool = True) -> Iterator[ScanWindow]:
        """The scan windows ending at increasing relative times ``ends`` (s after the first
        scan; None: the last scan), streamed in one pass over the bag. An end after the last
        scan is an error (``strict``) or ends the stream; a window whose newest scan is the
        previous window's is skipped. Of a truncated bag: every window before the cut, then
        for an end after it (or None: its last scan is unknown) ``cut_error()``."""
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

        for scan in self._window_scans():
            while end not in (_DONE, None) and scan.time > self._absolute(end) + _EPS:
                yield from emit()
                end = next(wanted, _DONE)
            if end is _DONE:
                return
            insert_sorted(buffer, scan)
            while buffer[0].time < buffer[-1].time - keep:
                buffer.popleft()
        if not buffer:
            if self.cut is not None:
                raise self.cut_error()
            raise BagError(f"{self.path}:{self.cloud_topic}: no scans")
        last = buffer[-1].time - self.first_time
        while end is not _DONE:
            if self.cut is not None and (end is None or end > last + _EPS):
                raise self.cut_error()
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
            nth(self.cfg.scan_stride),
            f"{window.points:,}",
            f"{window.dropped:,}",
        )
        return window


_DONE = object()
