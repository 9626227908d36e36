"""Range sensors: the VLP-16 on top of the robot and Spot's ground-facing depth cameras, cast
against a world's meshes with open3d's RaycastingScene, and their noise.

Casting and noise are separate on purpose: the physical rays of a traverse are cast once, from
the true poses; every noise realisation (range noise, dropouts, intensity noise) is then drawn
from the same hits, which is what makes K label realisations cheap.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from riskcvar.sim.world import MATERIALS, REFLECTIVITY, World, world_meshes

_INVALID = np.iinfo(np.uint32).max


@dataclass
class LidarConfig:
    """Velodyne VLP-16: 16 beams from -15 to +15 deg, 1800 columns (0.2 deg) at 10 Hz, +-3 cm.

    Dropout probability of a return: ``dropout`` + ``dropout_grazing`` (1 - cos)^4 at grazing
    incidence + ``dropout_dark`` for surfaces darker than 0.3 reflectivity (wet rock, basalt)."""

    n_beams: int = 16
    elevation_min_deg: float = -15.0
    elevation_max_deg: float = 15.0
    n_columns: int = 1800
    rate_hz: float = 10.0
    min_range: float = 0.5
    max_range: float = 100.0
    mount_height: float = 0.6
    mount_x: float = 0.0
    range_noise: float = 0.015  # std (m); the datasheet's +-3 cm is about 2 sigma
    range_noise_quadratic: float = 0.0  # extra std per m^2 of range
    dropout: float = 0.03
    dropout_grazing: float = 0.4
    dropout_dark: float = 0.25
    intensity_noise: float = 0.03


@dataclass
class DepthCameraConfig:
    """Spot's five ground-facing depth cameras (RealSense-like), subsampled to ``width`` x
    ``height`` rays each. Range noise std grows with range squared (stereo)."""

    enabled: bool = True
    width: int = 24
    height: int = 16
    hfov_deg: float = 87.0
    vfov_deg: float = 58.0
    yaws_deg: list[float] = field(default_factory=lambda: [25.0, -25.0, 90.0, -90.0, 180.0])
    pitch_deg: float = 45.0  # down from horizontal
    mount_height: float = 0.4
    mount_radius: float = 0.45  # distance of each camera from the body centre
    rate_hz: float = 2.0
    min_range: float = 0.3
    max_range: float = 4.0
    range_noise: float = 0.005
    range_noise_quadratic: float = 0.004
    dropout: float = 0.05
    dropout_grazing: float = 0.3
    dropout_dark: float = 0.0
    intensity_noise: float = 0.05


@dataclass
class RayGroup:
    """A sensor's rays in the body frame (origins, unit directions) and its noise model."""

    name: str
    origins: np.ndarray  # (R, 3)
    directions: np.ndarray  # (R, 3)
    rate_hz: float
    config: LidarConfig | DepthCameraConfig

    @property
    def common_origin(self) -> np.ndarray | None:
        """The one origin all rays share (a spinning LiDAR), else None."""
        o = self.origins
        return o[0] if len(o) and np.array_equal(o.min(0), o.max(0)) else None


def lidar_rays(cfg: LidarConfig) -> RayGroup:
    """The VLP-16's 16 x 1800 rays, mounted ``mount_height`` above the feet."""
    el = np.deg2rad(np.linspace(cfg.elevation_min_deg, cfg.elevation_max_deg, cfg.n_beams))
    az = np.arange(cfg.n_columns) * (2 * np.pi / cfg.n_columns)
    e, a = np.meshgrid(el, az, indexing="ij")
    d = np.stack([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)], -1).reshape(-1, 3)
    o = np.broadcast_to(np.array([cfg.mount_x, 0.0, cfg.mount_height]), d.shape)
    return RayGroup("lidar", o.astype(np.float32), d.astype(np.float32), cfg.rate_hz, cfg)


def camera_rays(cfg: DepthCameraConfig) -> RayGroup:
    """Pinhole rays of every depth camera, pitched down, looking out at ``yaws_deg``."""
    u = np.linspace(-1, 1, cfg.width) * np.tan(np.deg2rad(cfg.hfov_deg) / 2)
    v = np.linspace(-1, 1, cfg.height) * np.tan(np.deg2rad(cfg.vfov_deg) / 2)
    uu, vv = np.meshgrid(u, v)
    d = np.stack([np.ones_like(uu), -uu, -vv], -1).reshape(-1, 3)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    p = np.deg2rad(cfg.pitch_deg)
    pitch = np.array([[np.cos(p), 0, np.sin(p)], [0, 1, 0], [-np.sin(p), 0, np.cos(p)]])
    origins, dirs = [], []
    for yaw in np.deg2rad(np.asarray(cfg.yaws_deg, dtype=float)):
        c, s = np.cos(yaw), np.sin(yaw)
        rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
        dirs.append(d @ (rz @ pitch).T)
        o = np.array([cfg.mount_radius * c, cfg.mount_radius * s, cfg.mount_height])
        origins.append(np.broadcast_to(o, d.shape))
    return RayGroup(
        "cameras",
        np.concatenate(origins).astype(np.float32),
        np.concatenate(dirs).astype(np.float32),
        cfg.rate_hz,
        cfg,
    )


@dataclass
class Hits:
    """First hits of rays: ``range`` (inf where nothing returns: a miss, water, out of range),
    the hit surface's ``reflectivity`` and ``cos_incidence``."""

    range: np.ndarray
    reflectivity: np.ndarray
    cos_incidence: np.ndarray
    _p_drop: np.ndarray | None = None

    def p_drop(self, cfg: LidarConfig | DepthCameraConfig) -> np.ndarray:
        """Probability that each hit's return is lost, flat (S * R,): a base rate, more at
        grazing incidence and on dark surfaces. The same for every realisation, so cached."""
        if self._p_drop is None:
            p = (
                cfg.dropout
                + cfg.dropout_grazing * (1.0 - self.cos_incidence) ** 4
                + cfg.dropout_dark * np.clip(1.0 - self.reflectivity / 0.3, 0.0, 1.0)
            )
            self._p_drop = np.where(np.isfinite(self.range), p, 2.0).astype(np.float32).ravel()
        return self._p_drop


class Scene:
    """A world's meshes in an open3d RaycastingScene, with a material per triangle."""

    def __init__(self, world: World, nthreads: int = 0) -> None:
        import open3d as o3d  # here, not at import: the config classes above load without it

        self.world = world
        self.nthreads = nthreads
        self._scene = o3d.t.geometry.RaycastingScene()
        meshes = world_meshes(world)
        self._material: dict[int, np.ndarray] = {}
        mats, offsets = [], np.zeros(max(meshes) + 2, dtype=np.int64)
        for gid in sorted(meshes):
            m = meshes[gid]
            got = self._scene.add_triangles(
                o3d.core.Tensor(m.vertices), o3d.core.Tensor(m.triangles)
            )
            if got != len(mats):
                raise RuntimeError(f"open3d gave geometry id {got}, expected {len(mats)}")
            offsets[len(mats) + 1] = offsets[len(mats)] + len(m.triangles)
            mats.append(m.material)
        self._offsets = offsets
        self._mat = np.concatenate(mats)

    def cast(self, origins: np.ndarray, directions: np.ndarray) -> dict[str, np.ndarray]:
        """Raw first hits: ``t`` (inf on a miss), ``material`` (-1: none or water), ``cos``."""
        import open3d as o3d

        rays = np.concatenate([origins, directions], axis=-1).reshape(-1, 6)
        ans = self._scene.cast_rays(
            o3d.core.Tensor(np.ascontiguousarray(rays, dtype=np.float32)), nthreads=self.nthreads
        )
        t = ans["t_hit"].numpy()
        gid = ans["geometry_ids"].numpy().astype(np.int64)
        hit = (gid != _INVALID) & np.isfinite(t)
        pid = ans["primitive_ids"].numpy().astype(np.int64)
        mat = np.full(t.shape, -1, dtype=np.int16)
        mat[hit] = self._mat[self._offsets[gid[hit]] + pid[hit]]
        cos = np.abs(np.einsum("ij,ij->i", ans["primitive_normals"].numpy(), rays[:, 3:]))
        shape = origins.shape[:-1]
        return {"t": t.reshape(shape), "material": mat.reshape(shape), "cos": cos.reshape(shape)}


def cast_group(scene: Scene, group: RayGroup, body_poses: np.ndarray) -> Hits:
    """Cast a sensor's rays from each of ``body_poses`` (S, 4, 4): one scan per pose."""
    rot, trans = body_poses[:, None, :3, :3], body_poses[:, None, :3, 3]
    o = np.einsum("sxij,rj->sri", rot, group.origins) + trans
    d = np.einsum("sxij,rj->sri", rot, group.directions)
    raw = scene.cast(o.astype(np.float32), d.astype(np.float32))
    cfg = group.config
    ok = (raw["material"] >= 0) & (raw["t"] >= cfg.min_range) & (raw["t"] <= cfg.max_range)
    refl = np.where(ok, REFLECTIVITY[np.maximum(raw["material"], 0)], 0.0).astype(np.float32)
    rng_ = np.where(ok, raw["t"], np.inf).astype(np.float32)
    return Hits(rng_, refl, raw["cos"].astype(np.float32))


@dataclass
class Returns:
    """One noise realisation of a sensor's S scans, in the body frame at each scan's time, as
    flat arrays of the returns that survived: ``points`` (N, 3), ``ranges`` (N,),
    ``intensity`` (N,) or None, ``rays`` (N,) which ray of the scan each came from, and
    ``splits`` (S + 1,) offsets of each scan's returns."""

    points: np.ndarray
    ranges: np.ndarray
    intensity: np.ndarray | None
    rays: np.ndarray
    splits: np.ndarray

    def scan(self, k: int) -> slice:
        return slice(int(self.splits[k]), int(self.splits[k + 1]))


def realise(
    hits: Hits, group: RayGroup, rng: np.random.Generator, intensity: bool = True
) -> Returns:
    """Draw range noise, dropouts (and intensity noise) for one realisation of the same hits.

    Intensity is calibrated reflectivity times the cosine of incidence (Lambertian), in 0..1
    (KITTI's convention), plus noise; ``intensity=False`` skips it (label draws need none)."""
    cfg = group.config
    n_scans, n_rays = hits.range.shape
    p_drop = hits.p_drop(cfg)
    idx = np.flatnonzero(rng.random(p_drop.shape, dtype=np.float32) >= p_drop)
    rr = hits.range.reshape(-1)[idx]
    std = cfg.range_noise + cfg.range_noise_quadratic * rr**2
    noisy = rr + std * rng.standard_normal(len(rr), dtype=np.float32)
    ok = noisy > 0
    idx, noisy = idx[ok], noisy[ok]
    ray_idx = idx % n_rays
    pts = np.take(group.directions, ray_idx, axis=0)
    pts *= noisy[:, None]
    if group.common_origin is not None:
        pts += group.common_origin
    else:
        pts += np.take(group.origins, ray_idx, axis=0)
    inten = None
    if intensity:
        refl = hits.reflectivity.reshape(-1)[idx] * hits.cos_incidence.reshape(-1)[idx]
        noise = cfg.intensity_noise * rng.standard_normal(len(noisy), dtype=np.float32)
        inten = np.clip(refl + noise, 0.0, 1.0).astype(np.float32)
    splits = np.searchsorted(idx, np.arange(n_scans + 1) * n_rays)
    return Returns(pts, noisy, inten, ray_idx, splits)


__all__ = [
    "MATERIALS",
    "DepthCameraConfig",
    "Hits",
    "LidarConfig",
    "RayGroup",
    "Returns",
    "Scene",
    "camera_rays",
    "cast_group",
    "lidar_rays",
    "realise",
]
