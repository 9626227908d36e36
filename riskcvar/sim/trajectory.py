"""The robot's traverse: an exploration route along a world's passage graph, timed at <= 1 m/s
with slow-downs in turns, turns on the spot and pauses, and a Spot-sized body that stands on
the terrain (height and attitude from its four feet) with a little gait sway.

Poses are 4 x 4 world-from-body matrices; the body frame's origin is the ground under the
robot (x forward, z up), as in ``riskcvar.grid``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from riskcvar.frames import pose_matrix
from riskcvar.sim.terrain import densify
from riskcvar.sim.world import World


@dataclass
class TrajectoryConfig:
    """Cruise speed is drawn per world in [speed_min, speed_max] (m/s); speed drops with
    curvature as ``1 / (1 + turn_slowdown * |kappa|)``; turns on the spot run at
    ``yaw_rate_max`` (rad/s); ``pause_per_m`` pauses of ``pause_s`` per metre travelled."""

    speed_min: float = 0.5
    speed_max: float = 1.0
    turn_slowdown: float = 2.0
    yaw_rate_max: float = 0.8
    pause_per_m: float = 0.01
    pause_s: float = 3.0
    smoothing: int = 3
    body_length: float = 1.1
    body_width: float = 0.5
    sway_deg: float = 0.8
    sway_hz: float = 1.6
    bob: float = 0.01
    step: float = 0.05


def explore_route(world: World, length: float, rng: np.random.Generator) -> np.ndarray:
    """Waypoints (N, 2) of a walk on the passage graph at least ``length`` m long that prefers
    edges it has used least (exploration) and turns back only at dead ends."""
    n = len(world.nodes)
    nbrs: list[list[int]] = [[] for _ in range(n)]
    for a, b in world.edges:
        nbrs[a].append(b)
        nbrs[b].append(a)
    used: dict[tuple[int, int], int] = {}
    route, prev, cur, total = [world.start], -1, world.start, 0.0
    while total < length:
        options = [m for m in nbrs[cur] if m != prev] or nbrs[cur]
        if not options:
            raise ValueError(f"world {world.env}/{world.seed}: start node has no edge")
        count = np.array([used.get((min(cur, m), max(cur, m)), 0) for m in options], float)
        w = np.exp(-2.0 * count)
        nxt = options[rng.choice(len(options), p=w / w.sum())]
        used[(min(cur, nxt), max(cur, nxt))] = used.get((min(cur, nxt), max(cur, nxt)), 0) + 1
        total += float(np.linalg.norm(world.nodes[nxt] - world.nodes[cur]))
        route.append(nxt)
        prev, cur = cur, nxt
    return world.nodes[np.array(route)]


def chaikin(points: np.ndarray, iterations: int) -> np.ndarray:
    """Corner cutting: a smooth curve through a polyline's corners (end points kept)."""
    p = points
    for _ in range(iterations):
        q = 0.75 * p[:-1] + 0.25 * p[1:]
        r = 0.25 * p[:-1] + 0.75 * p[1:]
        p = np.concatenate([p[:1], np.stack([q, r], 1).reshape(-1, 2), p[-1:]])
    return p


class Trajectory:
    """The timed traverse of one world: ``t`` (T,), ``xy`` (T, 2), ``yaw`` (T,) on a fine
    arc-length grid; ``body_poses(times)`` interpolates and stands the body on the terrain."""

    def __init__(self, world: World, duration: float, cfg: TrajectoryConfig, seed: int) -> None:
        rng = np.random.default_rng(seed)
        self.world, self.cfg = world, cfg
        cruise = rng.uniform(cfg.speed_min, cfg.speed_max)
        route = explore_route(world, cruise * duration + 10.0, rng)
        # corners are rounded over ~0.3 m only (cutting them wider would cut through walls)
        path = densify(chaikin(densify(route, 0.5), cfg.smoothing), cfg.step)
        seg = np.diff(path, axis=0)
        ds = np.linalg.norm(seg, axis=1)
        keep = np.concatenate([[True], ds > 1e-6])
        path = path[keep]
        seg = np.diff(path, axis=0)
        ds = np.linalg.norm(seg, axis=1)
        heading = np.unwrap(np.arctan2(seg[:, 1], seg[:, 0]))
        yaw = np.concatenate([heading[:1], heading])
        dyaw = np.abs(np.diff(yaw))
        kappa = dyaw / ds
        speed = cruise / (1.0 + cfg.turn_slowdown * kappa)
        dt = np.maximum(ds / speed, dyaw / cfg.yaw_rate_max)
        pauses = rng.random(len(dt)) < cfg.pause_per_m * ds
        dt = dt + pauses * cfg.pause_s
        self.t = np.concatenate([[0.0], np.cumsum(dt)])
        self.xy, self.yaw = path, yaw
        self.distance = np.concatenate([[0.0], np.cumsum(ds)])
        self.phase = rng.uniform(0, 2 * np.pi, 3)
        if self.t[-1] < duration:
            raise ValueError(f"traverse of {world.env}/{world.seed} too short for {duration} s")

    @property
    def duration(self) -> float:
        return float(self.t[-1])

    def distance_at(self, times: np.ndarray) -> np.ndarray:
        """Metres travelled by ``times``."""
        return np.interp(times, self.t, self.distance)

    def body_poses(self, times: np.ndarray) -> np.ndarray:
        """World-from-body (S, 4, 4) at ``times``: position and heading from the route, height,
        roll and pitch from the ground under the four feet, plus gait sway and bob."""
        times = np.asarray(times, dtype=np.float64)
        x = np.interp(times, self.t, self.xy[:, 0])
        y = np.interp(times, self.t, self.xy[:, 1])
        yaw = np.interp(times, self.t, self.yaw)
        c, s = np.cos(yaw), np.sin(yaw)
        hl, hw = 0.35 * self.cfg.body_length, 0.4 * self.cfg.body_width
        fx = np.array([hl, hl, -hl, -hl])
        fy = np.array([hw, -hw, hw, -hw])
        feet = np.stack(
            [x[:, None] + c[:, None] * fx - s[:, None] * fy,
             y[:, None] + s[:, None] * fx + c[:, None] * fy], -1
        )  # fmt: skip
        zf = self.world.elevation(feet)  # (S, 4): front-left, front-right, hind-left, hind-right
        z = zf.mean(axis=1)
        pitch = -np.arctan2(zf[:, :2].mean(1) - zf[:, 2:].mean(1), 2 * hl)
        roll = np.arctan2(zf[:, [0, 2]].mean(1) - zf[:, [1, 3]].mean(1), 2 * hw)
        w = 2 * np.pi * self.cfg.sway_hz * times
        sway = np.deg2rad(self.cfg.sway_deg)
        roll = roll + sway * np.sin(w + self.phase[0])
        pitch = pitch + 0.5 * sway * np.sin(2 * w + self.phase[1])
        z = z + self.cfg.bob * np.sin(2 * w + self.phase[2])
        return pose_matrix(x, y, z, roll, pitch, yaw)
