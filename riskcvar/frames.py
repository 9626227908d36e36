"""Rotations, poses and the robot frame: one implementation for the simulator, the data
pipeline and deployment.

Poses are 4 x 4 homogeneous matrices ``world_T_frame`` (they map frame coordinates to world
coordinates), float64, batched over leading axes where a function says so. Angles are radians;
roll-pitch-yaw is the ROS convention ``R = Rz(yaw) Ry(pitch) Rx(roll)``; quaternions are
``(x, y, z, w)`` (ROS, scipy).

Everything downstream of the readers (``riskcvar.mapping``, ``riskcvar.cost``) works in the
robot-centred, gravity-aligned frame of ``riskcvar.grid`` (x along the robot's heading, z up,
z = 0 at the ground under the robot): ``robot_frame`` gives it, and
``riskcvar.io.pointcloud.aggregate`` brings scans there.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.spatial.transform import Rotation

ArrayLike = np.ndarray | float


def rotation(roll: ArrayLike, pitch: ArrayLike, yaw: ArrayLike) -> np.ndarray:
    """Rotation matrices ``Rz(yaw) Ry(pitch) Rx(roll)`` (..., 3, 3) of angle arrays of one
    shape."""
    roll, pitch, yaw = (np.asarray(a, dtype=np.float64) for a in (roll, pitch, yaw))
    cr, sr = np.cos(roll), np.sin(roll)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cy, sy = np.cos(yaw), np.sin(yaw)
    r = np.empty((*np.shape(roll), 3, 3))
    r[..., 0, 0] = cy * cp
    r[..., 0, 1] = cy * sp * sr - sy * cr
    r[..., 0, 2] = cy * sp * cr + sy * sr
    r[..., 1, 0] = sy * cp
    r[..., 1, 1] = sy * sp * sr + cy * cr
    r[..., 1, 2] = sy * sp * cr - cy * sr
    r[..., 2, 0] = -sp
    r[..., 2, 1] = cp * sr
    r[..., 2, 2] = cp * cr
    return r


def pose_matrix(
    x: ArrayLike, y: ArrayLike, z: ArrayLike, roll: ArrayLike, pitch: ArrayLike, yaw: ArrayLike
) -> np.ndarray:
    """4 x 4 poses from positions and roll, pitch, yaw (arrays of one shape), batched."""
    roll = np.asarray(roll, dtype=np.float64)
    t = np.zeros((*roll.shape, 4, 4))
    t[..., :3, :3] = rotation(roll, np.asarray(pitch, float), np.asarray(yaw, float))
    t[..., 0, 3], t[..., 1, 3], t[..., 2, 3] = x, y, z
    t[..., 3, 3] = 1.0
    return t


def euler(poses: np.ndarray) -> np.ndarray:
    """(x, y, z, roll, pitch, yaw) of 4 x 4 poses (..., 4, 4) -> (..., 6)."""
    poses = np.asarray(poses, dtype=np.float64)
    r = poses[..., :3, :3]
    yaw = np.arctan2(r[..., 1, 0], r[..., 0, 0])
    pitch = np.arcsin(np.clip(-r[..., 2, 0], -1, 1))
    roll = np.arctan2(r[..., 2, 1], r[..., 2, 2])
    return np.stack([poses[..., 0, 3], poses[..., 1, 3], poses[..., 2, 3], roll, pitch, yaw], -1)


def pose_from_rpy(xyz: Sequence[float], rpy: Sequence[float]) -> np.ndarray:
    """One 4 x 4 pose from a translation and roll, pitch, yaw (radians, R = Rz Ry Rx)."""
    return pose_matrix(*np.asarray(xyz, dtype=np.float64), *np.asarray(rpy, dtype=np.float64))


def pose_from_quaternion(xyz: Sequence[float], quat_xyzw: Sequence[float]) -> np.ndarray:
    """4 x 4 pose from a translation and a unit quaternion (x, y, z, w); it is normalised."""
    q = np.asarray(quat_xyzw, dtype=np.float64)
    if q.shape != (4,) or not np.isfinite(q).all() or np.linalg.norm(q) < 1e-9:
        raise ValueError(f"quaternion must be 4 finite numbers (x, y, z, w), not all 0: {q}")
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat(q).as_matrix()
    T[:3, 3] = np.asarray(xyz, dtype=np.float64)
    return T


def rpy_of(T: np.ndarray) -> np.ndarray:
    """(roll, pitch, yaw) of a pose, radians."""
    return euler(T)[..., 3:]


def invert(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid 4 x 4 pose (R^T, -R^T t)."""
    T = np.asarray(T, dtype=np.float64)
    out = np.eye(4)
    out[:3, :3] = T[:3, :3].T
    out[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return out


def robot_frame(robot_pose: np.ndarray, base_height: float = 0.0) -> np.ndarray:
    """``world_T_robot`` of the robot-centred gravity-aligned frame (batched over leading
    axes): the robot's heading (the yaw of its x axis projected on the horizontal) with roll
    and pitch removed, its origin ``base_height`` below the pose's origin (z = 0 at the ground
    under the robot; the simulator's body frame is already there)."""
    P = np.asarray(robot_pose, dtype=np.float64)
    if P.ndim == 2:
        P = check_pose(P, "robot_pose")
    e = euler(P)
    z0 = np.zeros_like(e[..., 0])
    return pose_matrix(e[..., 0], e[..., 1], e[..., 2] - base_height, z0, z0, e[..., 5])


def check_pose(T: np.ndarray, name: str) -> np.ndarray:
    """``T`` as a float64 4 x 4 rigid transform; a ValueError naming it otherwise."""
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4) or not np.isfinite(T).all():
        raise ValueError(f"{name} must be a finite 4 x 4 pose matrix, got shape {T.shape}")
    R = T[:3, :3]
    if not np.allclose(R @ R.T, np.eye(3), atol=1e-4) or not np.allclose(T[3], (0, 0, 0, 1)):
        raise ValueError(f"{name} is not a rigid transform (rotation not orthonormal)")
    return T
