"""What the robot believes about its motion: the true poses plus drift and registration error.

Only *relative* error matters for a robot-centred map: scans taken earlier are registered into
the current frame with the believed motion since then. So drift is a random walk anchored at
the present and growing backwards with the distance (and time) between each scan and now;
each scan also gets an independent registration jitter (ICP), the whole map a small gravity
(attitude) error, and, with a small probability, one scan in the window slips badly (an ICP
failure: the heavy tail of localisation error).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from riskcvar.frames import pose_matrix, rotation


@dataclass
class OdometryConfig:
    """Random-walk drift per sqrt(metre) travelled and per sqrt(second) elapsed; per-scan
    jitter; attitude error of the gravity estimate; slips. Lengths in m, angles in degrees.
    ``scale`` multiplies every magnitude (0 gives perfect odometry)."""

    drift_xy: float = 0.04
    drift_z: float = 0.03
    drift_yaw_deg: float = 0.5
    drift_tilt_deg: float = 0.15
    drift_xy_time: float = 0.005
    jitter_xy: float = 0.02
    jitter_z: float = 0.015
    jitter_yaw_deg: float = 0.2
    jitter_tilt_deg: float = 0.1
    attitude_deg: float = 0.3
    slip_probability: float = 0.15
    slip_xy: float = 0.15
    slip_z: float = 0.06
    slip_yaw_deg: float = 1.5
    scale: float = 1.0


def registration_errors(
    distance_back: np.ndarray,
    time_back: np.ndarray,
    centres: np.ndarray,
    cfg: OdometryConfig,
    rng: np.random.Generator,
) -> np.ndarray:
    """Error transforms E (S, 4, 4), in the current map frame, for S scans ordered newest
    first, taken ``distance_back`` m and ``time_back`` s before now from sensor positions
    ``centres`` (S, 3) in that frame. A scan's believed map-from-body pose is ``E @ true``.

    Rotation errors turn a scan about its own sensor position (a heading error at the scan's
    pose, not at the present one)."""
    s = len(distance_back)
    k = cfg.scale
    dd = np.diff(np.concatenate([[0.0], distance_back]))
    dtime = np.diff(np.concatenate([[0.0], time_back]))
    sd_xy = np.sqrt(cfg.drift_xy**2 * dd + cfg.drift_xy_time**2 * dtime)
    tilt, yaw = np.deg2rad(cfg.drift_tilt_deg), np.deg2rad(cfg.drift_yaw_deg)
    sd = np.stack(
        [sd_xy, sd_xy, cfg.drift_z * np.sqrt(dd),
         tilt * np.sqrt(dd), tilt * np.sqrt(dd), yaw * np.sqrt(dd)], -1
    )  # fmt: skip
    walk = np.cumsum(sd * rng.standard_normal((s, 6)), axis=0)
    jt, jy = np.deg2rad(cfg.jitter_tilt_deg), np.deg2rad(cfg.jitter_yaw_deg)
    jitter = np.array([cfg.jitter_xy, cfg.jitter_xy, cfg.jitter_z, jt, jt, jy])
    err = walk + jitter * rng.standard_normal((s, 6))
    if s > 1 and rng.random() < cfg.slip_probability:
        # an ICP failure at one scan corrupts that scan and every older one
        at = rng.integers(1, s)
        slip = np.array([cfg.slip_xy, cfg.slip_xy, cfg.slip_z, 0, 0, np.deg2rad(cfg.slip_yaw_deg)])
        err[at:] += slip * rng.standard_normal(6)
    err *= k
    # E = Trans(c + t_err) R_err Trans(-c): turn about the scan's sensor, then shift
    e = np.zeros((s, 4, 4))
    e[:, :3, :3] = rotation(err[:, 3], err[:, 4], err[:, 5])
    e[:, :3, 3] = centres + err[:, :3] - np.einsum("sij,sj->si", e[:, :3, :3], centres)
    e[:, 3, 3] = 1.0
    att = np.deg2rad(cfg.attitude_deg) * k * rng.standard_normal(2)
    return pose_matrix(0.0, 0.0, 0.0, att[0], att[1], 0.0)[None] @ e
