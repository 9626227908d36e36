"""ROS messages -> arrays: sensor_msgs/PointCloud2 decoding, header stamps, odometry poses.

Messages are the deserialised objects of ``rosbags`` (no ROS install); ``source`` strings name
the bag and topic in errors.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from riskcvar.frames import pose_from_quaternion
from riskcvar.io.pointcloud import PointCloud
from riskcvar.io.readers import INTENSITY_NAMES

#: sensor_msgs/PointField datatypes -> numpy
POINTFIELD_DTYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}


class BagError(ValueError):
    """A bag that cannot give what was asked for; the message names the bag and the topic."""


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
