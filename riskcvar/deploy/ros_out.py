"""Costmaps out to ROS tools: a bag of ``nav_msgs/OccupancyGrid`` and ``grid_map_msgs/GridMap``
messages, written with ``rosbags`` (no ROS install), for RViz and planners.

Per cloud (one ``RiskCostmap`` per alpha, all of the same cloud) the bag gets

* ``<prefix>/cvar_<tag>``: one ``nav_msgs/msg/OccupancyGrid`` per alpha (``tag``: ``090`` for
  alpha 0.9, ``radial``) holding the learned CVaR as ``round(100 * cvar)`` in 0..100, -1 where
  the cell is unknown;
* ``<prefix>/grid_map``: one ``grid_map_msgs/msg/GridMap`` with the float layers ``var_<tag>``
  and ``cvar_<tag>`` per alpha, ``elevation`` (m above the ground under the robot, the map
  frame's z = 0) and, with the baseline, the handcrafted ``mu`` and ``sigma``; NaN where unknown.

Every costmap is checked before it is written (``riskcvar.checks.check_costmap``: finite and in
[0, 1] on the known cells, NaN elsewhere), as the npz files are.

Header: ``frame_id`` is the frame the costmap's ``map_frame`` (world_T_map) is expressed in --
the odometry's frame for a bag, the robot frame (``--frame-id``) for a file, where
``map_frame`` is the identity -- and the stamp is the cloud's.

How our grid (``riskcvar.grid``: arrays ``[row, col] = [y, x]`` of the map frame, cell [0, 0]'s
lower-left corner at ``grid.origin`` = (-extent / 2, -extent / 2), the robot at the centre) maps:

* OccupancyGrid: ``data`` is row-major from cell (0, 0) at ``info.origin``, x along a row --
  exactly our layout, so ``data = values.ravel()`` and ``info.origin`` is ``map_frame`` moved to
  our ``grid.origin`` (position and the map's heading: RViz draws rotated grids);
* GridMap: ``info.pose`` is the map's centre (the robot) in the header's frame; grid_map's cell
  (0, 0) is at the (+x, +y) corner, its row index grows towards -x, its column index towards
  -y, and ``data`` is column-major (``dim[0]`` ``column_index``, ``dim[1]`` ``row_index``) with
  start indices 0. Our ``a[row, col]`` therefore goes out as ``a[::-1, ::-1].ravel()``
  (``grid_map_data``; ``from_grid_map_data`` is its inverse). grid_map's own converters take the
  pose's position and ignore its orientation (its maps are axis-aligned with their frame): a
  bag's map frame turns with the robot, so with ``grid_map_frame`` the GridMap is written in that
  frame instead (identity pose) and ``/tf`` gets the transform header frame -> ``grid_map_frame``
  (``map_frame``) at each stamp; without it read the heading from ``info.pose``.

ROS2 bags (sqlite3, or mcap) by default; a ``.bag`` path writes ROS1 (Noetic's messages, where
``GridMapInfo`` carries the header). grid_map_msgs is not in rosbags' type stores: its
definitions are registered from the text of GridMap.msg and GridMapInfo.msg (``typestore``).
"""

from __future__ import annotations

import contextlib
import errno
import math
import os
import sqlite3
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from riskcvar.checks import check_costmap
from riskcvar.io.files import OutputError, Pending, named

if TYPE_CHECKING:
    from riskcvar.deploy.result import RiskCostmap

#: grid_map_msgs of grid_map's ROS2 branch (GridMap.msg, GridMapInfo.msg).
GRID_MAP_MSG = """\
std_msgs/Header header
grid_map_msgs/GridMapInfo info
string[] layers
string[] basic_layers
std_msgs/Float32MultiArray[] data
uint16 outer_start_index
uint16 inner_start_index
"""
GRID_MAP_INFO_MSG = """\
float64 resolution
float64 length_x
float64 length_y
geometry_msgs/Pose pose
"""
#: ROS1 (noetic): no header in GridMap, the header is GridMapInfo's first field.
GRID_MAP_MSG_ROS1 = GRID_MAP_MSG.replace("std_msgs/Header header\n", "")
GRID_MAP_INFO_MSG_ROS1 = "std_msgs/Header header\n" + GRID_MAP_INFO_MSG
OCCUPANCY_GRID = "nav_msgs/msg/OccupancyGrid"
TF_MESSAGE, TF = "tf2_msgs/msg/TFMessage", "/tf"
GRID_MAP = "grid_map_msgs/msg/GridMap"
DEFAULT_PREFIX = "/riskcvar"
#: The robot frame of a file's costmap (REP 105's ground-level frame under the robot's centre).
DEFAULT_FRAME = "base_footprint"
UNKNOWN = -1


def typestore(ros1: bool = False) -> Any:
    """ROS2 Humble's (or ROS1 Noetic's) rosbags type store with grid_map_msgs registered."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    grid_map, info = (
        (GRID_MAP_MSG_ROS1, GRID_MAP_INFO_MSG_ROS1) if ros1 else (GRID_MAP_MSG, GRID_MAP_INFO_MSG)
    )
    types = dict(get_types_from_msg(info, "grid_map_msgs/msg/GridMapInfo"))
    types.update(get_types_from_msg(grid_map, GRID_MAP))
    if TF_MESSAGE not in store.types:  # Noetic's store lacks it
        types.update(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", TF_MESSAGE))
    store.register(types)
    return store


def alpha_tag(alpha_spec: str) -> str:
    """A topic- and layer-name-safe form of an alpha: ``0.9`` -> ``090``, ``radial`` kept."""
    try:
        value = float(alpha_spec)
    except ValueError:
        return alpha_spec
    return f"{round(100 * value):03d}"


def occupancy_values(cost: np.ndarray, known: np.ndarray) -> np.ndarray:
    """OccupancyGrid's int8 values of a cost map in [0, 1]: ``round(100 * cost)``, -1 unknown."""
    values = np.rint(100 * np.nan_to_num(np.asarray(cost, np.float64), nan=0.0))
    out = np.clip(values, 0, 100).astype(np.int8)
    out[~np.asarray(known, bool)] = UNKNOWN
    return out


def grid_map_data(a: np.ndarray) -> np.ndarray:
    """Our ``a[row, col]`` (y, x) as a GridMap layer's column-major data (module docstring)."""
    return np.ascontiguousarray(np.asarray(a, np.float32)[::-1, ::-1]).ravel()


def from_grid_map_data(data: np.ndarray, size: int) -> np.ndarray:
    """A GridMap layer's data back in our ``[row, col]`` layout (inverse of ``grid_map_data``)."""
    return np.asarray(data, np.float32).reshape(size, size)[::-1, ::-1]


def _quaternion(R: np.ndarray) -> tuple[float, float, float, float]:
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(R).as_quat()
    return float(x), float(y), float(z), float(w)


def stamp_parts(t: float) -> tuple[int, int]:
    """(sec, nanosec) of a time in seconds (NaN or negative: 0)."""
    if not math.isfinite(t) or t <= 0:
        return 0, 0
    ns = round(t * 1e9)
    return ns // 1_000_000_000, ns % 1_000_000_000


def _bag_error(err: Exception, path: Path) -> OutputError:
    """A failed write of the output bag as an ``OutputError`` naming it: the OS's reason, or
    sqlite3's (a ROS 2 bag's storage) in words."""
    if isinstance(err, OSError):
        return named(err, path)
    full = "full" in str(err).lower()
    reason = os.strerror(errno.ENOSPC) if full else f"its sqlite3 storage failed ({err})"
    return OutputError(errno.ENOSPC if full else errno.EIO, reason, str(path))


class CostmapBagWriter:
    """An output bag of costmaps (module docstring). Use as a context manager, or ``close()``.

    ``frame_id`` names the frame of the costmaps' ``map_frame``; ``storage``: ``sqlite3`` or
    ``mcap`` for ROS2; a path ending in ``.bag`` is a ROS1 bag; ``grid_map_frame`` puts the
    GridMap into the map's own frame, published on ``/tf`` (module docstring)."""

    def __init__(
        self,
        path: str | Path,
        frame_id: str = DEFAULT_FRAME,
        *,
        topic_prefix: str = DEFAULT_PREFIX,
        storage: str = "sqlite3",
        grid_map_frame: str | None = None,
    ) -> None:
        self.path, self.frame_id, self.grid_map_frame = Path(path), frame_id, grid_map_frame
        self.ros1 = self.path.suffix == ".bag"
        if not frame_id:
            raise ValueError("an output bag needs a frame id (--frame-id)")
        if not topic_prefix.startswith("/") or topic_prefix.endswith("/"):
            raise ValueError(f"topic prefix must start and not end with '/', got {topic_prefix!r}")
        if storage not in ("sqlite3", "mcap"):
            raise ValueError(f"storage must be 'sqlite3' or 'mcap', got {storage!r}")
        if grid_map_frame is not None and grid_map_frame in ("", frame_id):
            raise ValueError(f"the grid map's frame must be named, and not {frame_id!r}")
        if self.path.exists():
            raise FileExistsError(f"{self.path} exists: choose another output bag")
        self.prefix = topic_prefix
        self.store = typestore(self.ros1)
        self.types = self.store.types
        # written beside under a temporary name, in place at close: no partial bag at path
        self.pending = Pending(self.path, directory=not self.ros1)
        if self.ros1:
            from rosbags.rosbag1 import Writer

            self.writer, self._serialize = Writer(self.pending.tmp), self.store.serialize_ros1
        else:
            from rosbags.rosbag2 import StoragePlugin, Writer

            plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
            self.writer = Writer(self.pending.tmp, version=9, storage_plugin=plugin)
            self._serialize = self.store.serialize_cdr
        try:
            self.writer.open()
        except (OSError, sqlite3.Error) as err:
            self.abort()
            raise _bag_error(err, self.path) from None
        self._connections: dict[str, Any] = {}
        self._seq = 0
        self.messages = 0

    def close(self) -> None:
        """Finish the bag (a complete bag of the messages written so far) and put it in place;
        a failure removes it and names the bag."""
        try:
            self.writer.close()
        except (OSError, sqlite3.Error) as err:
            self.pending.discard()
            raise _bag_error(err, self.path) from None
        self.pending.commit()

    def abort(self) -> None:
        """Drop the bag: nothing is left at its path or beside it."""
        with contextlib.suppress(Exception):
            self.writer.close()
        self.pending.discard()

    def __enter__(self) -> CostmapBagWriter:
        return self

    def __exit__(self, exc_type: object, *exc: object) -> None:
        if exc_type is None or exc_type is KeyboardInterrupt:
            self.close()
        else:
            self.abort()

    def _connection(self, topic: str, msgtype: str) -> Any:
        if topic not in self._connections:
            self._connections[topic] = self.writer.add_connection(
                topic, msgtype, typestore=self.store
            )
        return self._connections[topic]

    def _put(self, topic: str, msg: Any, ns: int) -> None:
        msgtype = msg.__msgtype__
        try:
            self.writer.write(self._connection(topic, msgtype), ns, self._serialize(msg, msgtype))
        except (OSError, sqlite3.Error) as err:
            raise _bag_error(err, self.path) from None
        self.messages += 1

    def _header(self, stamp: float, frame_id: str) -> Any:
        sec, nanosec = stamp_parts(stamp)
        Header = self.types["std_msgs/msg/Header"]
        time = self.types["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec)
        extra = {"seq": self._seq} if self.ros1 else {}
        return Header(stamp=time, frame_id=frame_id, **extra)

    def _pose(self, T: np.ndarray) -> Any:
        g = self.types
        x, y, z, w = _quaternion(T[:3, :3])
        return g["geometry_msgs/msg/Pose"](
            position=g["geometry_msgs/msg/Point"](x=T[0, 3], y=T[1, 3], z=T[2, 3]),
            orientation=g["geometry_msgs/msg/Quaternion"](x=x, y=y, z=z, w=w),
        )

    def write(self, maps: Sequence[RiskCostmap], stamp: float, frame_id: str | None = None) -> None:
        """One cloud's costmaps (one per alpha, same grid and cloud) at ``stamp`` (s, the
        cloud's; NaN or <= 0: 0), in ``frame_id`` (default: the writer's)."""
        if not maps:
            raise ValueError("no costmaps to write")
        first = maps[0]
        if any(m.grid != first.grid or m.source != first.source for m in maps):
            raise ValueError("one write holds the costmaps of one cloud, on one grid")
        for m in maps:  # finite and in [0, 1] on the known cells, NaN elsewhere, or no message
            check_costmap(
                m.arrays(), m.known, target=f"{self.path} ({m.source}, alpha {m.alpha_spec})"
            )
        frame = frame_id or self.frame_id
        sec, nanosec = stamp_parts(stamp)
        ns = sec * 1_000_000_000 + nanosec
        for m in maps:
            self._put(f"{self.prefix}/cvar_{alpha_tag(m.alpha_spec)}",
                      self._occupancy_grid(m, stamp, frame), ns)  # fmt: skip
        grid_map = self._grid_map(maps, stamp, frame)
        if self.grid_map_frame is not None:
            self._put(TF, self._tf(first.map_frame, stamp, frame), ns)
        self._put(f"{self.prefix}/grid_map", grid_map, ns)
        self._seq += 1

    def _tf(self, T: np.ndarray, stamp: float, frame: str) -> Any:
        """``frame`` -> ``grid_map_frame``: the map frame (world_T_map) at ``stamp``."""
        g = self.types
        T = np.asarray(T, np.float64)
        x, y, z, w = _quaternion(T[:3, :3])
        tf = g["geometry_msgs/msg/TransformStamped"](
            header=self._header(stamp, frame),
            child_frame_id=self.grid_map_frame,
            transform=g["geometry_msgs/msg/Transform"](
                translation=g["geometry_msgs/msg/Vector3"](x=T[0, 3], y=T[1, 3], z=T[2, 3]),
                rotation=g["geometry_msgs/msg/Quaternion"](x=x, y=y, z=z, w=w),
            ),
        )
        return g[TF_MESSAGE](transforms=[tf])

    def _occupancy_grid(self, m: RiskCostmap, stamp: float, frame: str) -> Any:
        g = self.types
        x0, y0 = m.grid.origin
        corner = np.asarray(m.map_frame, np.float64) @ _translation(x0, y0)
        info = g["nav_msgs/msg/MapMetaData"](
            map_load_time=g["builtin_interfaces/msg/Time"](*stamp_parts(stamp)),
            resolution=float(m.grid.resolution),
            width=m.grid.size,
            height=m.grid.size,
            origin=self._pose(corner),
        )
        data = occupancy_values(m.cvar, m.known).ravel()
        return g[OCCUPANCY_GRID](header=self._header(stamp, frame), info=info, data=data)

    def _grid_map(self, maps: Sequence[RiskCostmap], stamp: float, frame: str) -> Any:
        g = self.types
        first = maps[0]
        layers: dict[str, np.ndarray] = {}
        for m in maps:
            tag = alpha_tag(m.alpha_spec)
            layers[f"var_{tag}"], layers[f"cvar_{tag}"] = m.var, m.cvar
        layers["elevation"] = first.elevation
        if first.mu is not None:
            layers["mu"], layers["sigma"] = first.mu, first.sigma
        n = first.grid.size
        dims = [
            g["std_msgs/msg/MultiArrayDimension"](label="column_index", size=n, stride=n * n),
            g["std_msgs/msg/MultiArrayDimension"](label="row_index", size=n, stride=n),
        ]
        layout = g["std_msgs/msg/MultiArrayLayout"](dim=dims, data_offset=0)
        data = [g["std_msgs/msg/Float32MultiArray"](layout=layout, data=grid_map_data(a))
                for a in layers.values()]  # fmt: skip
        # in its own frame (on /tf) the map is axis-aligned, as grid_map's converters assume
        own = self.grid_map_frame is not None
        header = self._header(stamp, self.grid_map_frame if own else frame)
        extent = float(first.grid.extent)
        pose = np.eye(4) if own else np.asarray(first.map_frame, np.float64)
        info = dict(resolution=float(first.grid.resolution), length_x=extent, length_y=extent,
                    pose=self._pose(pose))  # fmt: skip
        body = dict(layers=list(layers), basic_layers=["elevation"], data=data,
                    outer_start_index=0, inner_start_index=0)  # fmt: skip
        Info = g["grid_map_msgs/msg/GridMapInfo"]
        if self.ros1:
            return g[GRID_MAP](info=Info(header=header, **info), **body)
        return g[GRID_MAP](header=header, info=Info(**info), **body)


def _translation(x: float, y: float) -> np.ndarray:
    T = np.eye(4)
    T[:2, 3] = (x, y)
    return T
