"""Simulated robot logs as ROS bags (written with ``rosbags``): what a robot records, for
trying the deployment tools (``riskcvar-costmap``, ``riskcvar-stream``, ``riskcvar-import-bag``)
without one, and for their tests and the stream's soak (``python -m benchmarks.soak``).

``simulated_log`` casts a short traverse of a simulated world (data=tiny's VLP-16: 16 beams,
900 columns, 10 Hz) and draws one noise realisation of it, odometry drift included: a robot
log. ``write_bag`` writes it as a ROS2 (sqlite3 or mcap) or ROS1 bag: PointCloud2 on
/velodyne_points in the sensor frame ``velodyne`` (the body-frame scans moved by the mount),
nav_msgs/Odometry on /odom (``odom`` -> ``base_link``, the believed body pose at every scan),
and the mount on /tf_static. Stamps start at ``T0``.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from rosbags.typesys import Stores, get_typestore
from scipy.spatial.transform import Rotation

from riskcvar.io.files import Pending, atomic_dir
from riskcvar.sim.environments import make_world
from riskcvar.sim.recording import Scan, SimConfig, realisation, record, sensor_groups
from riskcvar.sim.sensors import LidarConfig, Scene
from riskcvar.sim.trajectory import Trajectory

T0 = 1_700_000_000.0
CLOUD, ODOM, TF = "/velodyne_points", "/odom", "/tf_static"
SIM = SimConfig(lidar=LidarConfig(n_columns=900), scan_stride=1)
SIM = replace(SIM, cameras=replace(SIM.cameras, enabled=False))


@dataclass
class SimLog:
    """Scans (body frame, newest first) with believed poses, the mount, and the sim config."""

    scans: list[Scan]
    mount: np.ndarray  # body_T_sensor translation
    now: float


def simulated_log(env: str = "SA", seed: int = 0, start: float = 1.0, end: float = 5.0) -> SimLog:
    """Every 10 Hz scan from ``start`` to ``end`` s of a traverse, one noise realisation."""
    world = make_world(env, seed)
    traj = Trajectory(world, end + 5.0, SIM.trajectory, seed=seed)
    sim = replace(SIM, history_s=end - start)
    rec = record(Scene(world, 1), traj, end, sim, sensor_groups(sim))
    real = realisation(rec, traj, sim, np.random.default_rng(seed))
    mount = np.array([sim.lidar.mount_x, 0.0, sim.lidar.mount_height])
    return SimLog(real.scans, mount, end)


def _typestore(ros1: bool):
    """ROS2 Humble's types, or ROS1 Noetic's with tf2_msgs/TFMessage added (Noetic's store
    lacks it)."""
    if not ros1:
        return get_typestore(Stores.ROS2_HUMBLE)
    from rosbags.typesys import get_types_from_msg

    store = get_typestore(Stores.ROS1_NOETIC)
    msg = "geometry_msgs/TransformStamped[] transforms"
    store.register(get_types_from_msg(msg, "tf2_msgs/msg/TFMessage"))
    return store


def _header(types, t: float, frame: str):
    sec = int(np.floor(t))
    stamp = types["builtin_interfaces/msg/Time"](sec=sec, nanosec=round((t - sec) * 1e9))
    Header = types["std_msgs/msg/Header"]
    extra = {"seq": 0} if "seq" in Header.__dataclass_fields__ else {}
    return Header(stamp=stamp, frame_id=frame, **extra)


def _cloud_msg(types, xyz: np.ndarray, intensity: np.ndarray, t: float, frame: str):
    PF = types["sensor_msgs/msg/PointField"]
    data = np.column_stack([xyz, intensity]).astype("<f4")
    fields = [PF(name=n, offset=4 * i, datatype=PF.FLOAT32, count=1)
              for i, n in enumerate(("x", "y", "z", "intensity"))]  # fmt: skip
    header = _header(types, t, frame)
    return types["sensor_msgs/msg/PointCloud2"](
        header=header, height=1, width=len(data), fields=fields, is_bigendian=False,
        point_step=16, row_step=16 * len(data), data=data.view(np.uint8).reshape(-1),
        is_dense=not np.isnan(data).any(),
    )  # fmt: skip


def _odom_msg(types, pose: np.ndarray, t: float):
    g = types
    q = Rotation.from_matrix(pose[:3, :3]).as_quat()
    p = g["geometry_msgs/msg/Pose"](
        position=g["geometry_msgs/msg/Point"](x=pose[0, 3], y=pose[1, 3], z=pose[2, 3]),
        orientation=g["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]),
    )
    zero = g["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)
    return g["nav_msgs/msg/Odometry"](
        header=_header(g, t, "odom"),
        child_frame_id="base_link",
        pose=g["geometry_msgs/msg/PoseWithCovariance"](pose=p, covariance=np.zeros(36)),
        twist=g["geometry_msgs/msg/TwistWithCovariance"](
            twist=g["geometry_msgs/msg/Twist"](linear=zero, angular=zero), covariance=np.zeros(36)
        ),
    )


def _tf_msg(types, mount: np.ndarray, t: float):
    g = types
    tf = g["geometry_msgs/msg/TransformStamped"](
        header=_header(g, t, "base_link"),
        child_frame_id="velodyne",
        transform=g["geometry_msgs/msg/Transform"](
            translation=g["geometry_msgs/msg/Vector3"](x=mount[0], y=mount[1], z=mount[2]),
            rotation=g["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
        ),
    )
    return g["tf2_msgs/msg/TFMessage"](transforms=[tf])


def write_bag(
    path: Path,
    log: SimLog,
    *,
    fmt: str = "sqlite3",
    nan_points: int = 0,
    tf_static: bool = True,
    odometry: bool = True,
) -> Path:
    """Write ``log`` as a bag: ``fmt`` ``sqlite3`` / ``mcap`` (ROS2) or ``ros1`` (``path``
    gets ``.bag``). ``nan_points`` NaN points go into every scan (a driver's invalid returns)."""
    store = _typestore(fmt == "ros1")
    path = path.with_suffix(".bag") if fmt == "ros1" else path
    pending = Pending(path, directory=fmt != "ros1")  # whole, or not at all
    if fmt == "ros1":
        from rosbags.rosbag1 import Writer

        writer, serialize = Writer(pending.tmp), store.serialize_ros1
    else:
        from rosbags.rosbag2 import StoragePlugin, Writer

        plugin = StoragePlugin.MCAP if fmt == "mcap" else StoragePlugin.SQLITE3
        writer = Writer(pending.tmp, version=9, storage_plugin=plugin)
        serialize = store.serialize_cdr
    try:
        _write(writer, serialize, store, log, nan_points, tf_static, odometry)
    except BaseException:
        pending.discard()
        raise
    return pending.commit()


def _write(writer, serialize, store, log: SimLog, nan_points: int, tf_static: bool,
           odometry: bool) -> None:  # fmt: skip
    types = store.types
    pc2, odom, tfm = (t.__msgtype__ for t in (types["sensor_msgs/msg/PointCloud2"],
                      types["nav_msgs/msg/Odometry"], types["tf2_msgs/msg/TFMessage"]))  # fmt: skip
    with writer:
        c_cloud = writer.add_connection(CLOUD, pc2, typestore=store)
        c_odom = writer.add_connection(ODOM, odom, typestore=store) if odometry else None
        if tf_static:
            c_tf = writer.add_connection(TF, tfm, typestore=store)
            t = T0 + log.scans[-1].time
            writer.write(c_tf, int(t * 1e9), serialize(_tf_msg(types, log.mount, t), tfm))
        for scan in sorted(log.scans, key=lambda s: s.time):
            t = T0 + scan.time
            xyz = scan.xyz - log.mount  # the sensor frame: the mount has no rotation
            inten = scan.intensity
            if nan_points:
                xyz = np.concatenate([xyz, np.full((nan_points, 3), np.nan, np.float32)])
                inten = np.concatenate([inten, np.zeros(nan_points, np.float32)])
            ns = int(t * 1e9)
            if c_odom is not None:
                writer.write(c_odom, ns, serialize(_odom_msg(types, scan.pose, t), odom))
            msg = _cloud_msg(types, xyz, inten, t, "velodyne")
            writer.write(c_cloud, ns + 1000, serialize(msg, pc2))


def empty_bag(path: Path) -> Path:
    """A ROS2 bag with a PointCloud2 topic and no messages."""
    from rosbags.rosbag2 import Writer

    store = get_typestore(Stores.ROS2_HUMBLE)
    with atomic_dir(path) as tmp, Writer(tmp, version=9) as writer:
        writer.add_connection(CLOUD, "sensor_msgs/msg/PointCloud2", typestore=store)
    return path
