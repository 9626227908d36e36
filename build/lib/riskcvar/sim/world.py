"""A simulated world: 2.5-D ground and ceiling surfaces, materials, water, and the passage graph
the robot explores; its triangle meshes; and the truth the robot never sees.

Why two height fields: tunnels, caves and lava tubes are, seen from above, a floor surface and a
roof surface that meet at the walls. Solid rock is where the ceiling is not above the ground;
walls, pillars and furniture are the ground surface raised (to the roof, or to a desk's top).
That is all the truth cost needs (ground elevation and headroom per cell, exactly, by
interpolation), and it triangulates into closed meshes for the ray caster.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from riskcvar.sim.terrain import Raster

#: Surface materials and their LiDAR reflectivity (0..1, near-infrared, Lambertian).
MATERIALS: tuple[tuple[str, float], ...] = (
    ("concrete", 0.35),
    ("tile", 0.55),
    ("paint", 0.75),
    ("wood", 0.45),
    ("metal", 0.25),
    ("cardboard", 0.60),
    ("limestone", 0.50),
    ("wet_rock", 0.12),
    ("mud", 0.20),
    ("basalt", 0.10),
    ("sand", 0.40),
    ("rubble", 0.30),
)
MATERIAL = {name: i for i, (name, _) in enumerate(MATERIALS)}
REFLECTIVITY = np.array([r for _, r in MATERIALS], dtype=np.float32)

#: Geometry ids in the ray-casting scene.
GROUND, CEILING, WATER = 0, 1, 2
#: Headroom below which a cell counts as solid rock (m).
SOLID_HEADROOM = 0.05


@dataclass
class World:
    """One world of an environment family, fully determined by ``(env, seed)``.

    ``ground``/``ceiling``: (H, W) surface heights (m) on ``raster``; ``material`` and
    ``ceiling_material``: (H, W) indices into ``MATERIALS``; ``water``: (H, W) water surface
    height, NaN where dry (water gives no LiDAR return, the ground below it is the channel
    bed); ``nodes`` (N, 2) and ``edges`` (E, 2): the passage graph the robot walks, clear of
    obstacles it cannot cross; ``start``: the node it starts from.
    """

    env: str
    seed: int
    raster: Raster
    ground: np.ndarray
    ceiling: np.ndarray
    material: np.ndarray
    ceiling_material: np.ndarray
    water: np.ndarray
    nodes: np.ndarray
    edges: np.ndarray
    start: int = 0

    def __post_init__(self) -> None:
        shape = self.raster.shape
        for name in ("ground", "ceiling", "material", "ceiling_material", "water"):
            if getattr(self, name).shape != shape:
                raise ValueError(f"world {self.env}/{self.seed}: {name} is not {shape}")
        if len(self.nodes) < 2 or len(self.edges) < 1:
            raise ValueError(f"world {self.env}/{self.seed}: passage graph is empty")
        # the border is rock, whatever the generator did: no ray leaves the world
        border = np.ones(shape, bool)
        border[1:-1, 1:-1] = False
        top = float(max(np.max(self.ground), np.max(self.ceiling))) + 0.5
        self.ground = np.where(border, top, self.ground).astype(np.float32)
        self.ceiling = np.where(border, np.minimum(self.ceiling, top), self.ceiling).astype(
            np.float32
        )

    @property
    def free(self) -> np.ndarray:
        """Cells with headroom: not solid rock or wall."""
        return (self.ceiling - self.ground) > SOLID_HEADROOM

    @property
    def solid_height(self) -> float:
        """Height reported for points outside the world (solid rock above everything)."""
        return float(np.max(self.ground)) + 1.0

    def elevation(self, xy: np.ndarray) -> np.ndarray:
        """Truth ground height at points ``xy`` (..., 2) (bilinear; solid outside the world)."""
        return self.raster.sample(self.ground, xy, cval=self.solid_height)

    def headroom(self, xy: np.ndarray) -> np.ndarray:
        """Truth free height between ground and ceiling at ``xy`` (0 in rock, outside)."""
        gap = np.maximum(self.ceiling - self.ground, 0.0)
        return self.raster.sample(gap, xy, cval=0.0)


@dataclass
class Mesh:
    """A triangle mesh with one material per triangle (water's is -1)."""

    vertices: np.ndarray  # (V, 3) float32
    triangles: np.ndarray  # (T, 3) uint32
    material: np.ndarray  # (T,) int16


def heightfield_mesh(
    raster: Raster, z: np.ndarray, quads: np.ndarray, material: np.ndarray
) -> Mesh:
    """Triangulate the height field ``z`` over the quads (between 2 x 2 cell centres) selected
    by ``quads`` (H-1, W-1); each quad takes the material of its lower-left cell."""
    w = raster.shape[1]
    x, y = raster.centres()
    verts = np.stack([x, y, z], axis=-1).reshape(-1, 3).astype(np.float32)
    qi, qj = np.nonzero(quads)
    a = qi * w + qj
    b, c, d = a + 1, a + w, a + w + 1
    tris = np.concatenate([np.stack([a, b, d], 1), np.stack([a, d, c], 1)]).astype(np.uint32)
    mat = np.tile(material[qi, qj].astype(np.int16), 2)
    return Mesh(verts, tris, mat)


def _quad_any(mask: np.ndarray) -> np.ndarray:
    """(H-1, W-1): whether any of a quad's four corner cells is in ``mask``."""
    return mask[:-1, :-1] | mask[1:, :-1] | mask[:-1, 1:] | mask[1:, 1:]


def world_meshes(world: World) -> dict[int, Mesh]:
    """Ground, ceiling and water meshes, keyed by geometry id.

    Rock deeper than two cells from any free cell is left out (no ray reaches it). The ceiling
    is clamped to at most the ground in rock, so the two surfaces cross at every wall and the
    passages are closed (no ray escapes between floor and roof)."""
    free = world.free
    near = ndimage.binary_dilation(free, iterations=2)
    ceiling = np.where(free, world.ceiling, np.minimum(world.ceiling, world.ground))
    meshes = {
        GROUND: heightfield_mesh(world.raster, world.ground, _quad_any(near), world.material),
        CEILING: heightfield_mesh(
            world.raster, ceiling, _quad_any(ndimage.binary_dilation(free)), world.ceiling_material
        ),
    }
    wet = np.isfinite(world.water)
    if wet.any():
        level = ndimage.maximum_filter(np.where(wet, world.water, -np.inf), size=3)
        level = np.where(np.isfinite(level), level, 0.0)
        m = heightfield_mesh(world.raster, level, _quad_any(wet), np.zeros(world.raster.shape))
        m.material[:] = -1
        meshes[WATER] = m
    return meshes
