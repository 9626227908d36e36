"""Odometry poses over time: interpolated (linear position, slerp rotation), with the path
length travelled; a time too far from every message is an error."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from riskcvar.io.ros_messages import BagError

_EPS = 1e-6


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
