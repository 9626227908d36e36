"""Segmentation, elevation fusion, features and voxels on scenes with known answers."""

import math

import numpy as np
import pytest

from riskcvar.channels import FEATURE_CHANNELS, N_FEATURES, VoxelSpec
from riskcvar.config import to_dataclass
from riskcvar.grid import GridSpec
from riskcvar.io.pointcloud import PointCloud
from riskcvar.mapping import (
    CEILING,
    GROUND,
    OBSTACLE,
    ElevationConfig,
    ElevationMap,
    MappingConfig,
    build_map,
)
from riskcvar.mapping.elevation import fuse_ground
from tests.helpers.mapping_scenes import box, cloud, floor, lattice, surface

GRID = GridSpec(64, 0.25)
CFG = MappingConfig(grid=GRID, voxels=VoxelSpec(voxel_size=0.5))


def tunnel(slope: float = 0.0, blind: float = 1.5, height: float = 2.0):
    """Floor z = slope * x with a LiDAR blind zone around the robot, walls at y = +-1.5 and a
    ceiling ``height`` above the floor, right over the robot too."""
    xy = lattice(-6, 6, -1.45, 1.45, 0.05)
    ground = surface(xy[np.hypot(*xy.T) > blind], 0.0)
    ground[:, 2] = slope * ground[:, 0]
    ceiling = surface(xy, 0.0)
    ceiling[:, 2] = slope * ceiling[:, 0] + height
    walls = []
    for y in (-1.5, 1.5):
        t, h = np.meshgrid(np.arange(-6, 6, 0.05), np.arange(0.025, height, 0.05))
        walls.append(
            np.column_stack([t.ravel(), np.full(t.size, y), slope * t.ravel() + h.ravel()])
        )
    return ground, ceiling, np.concatenate(walls)


@pytest.mark.parametrize("slope", [0.0, 0.2])
def test_tunnel_ceiling_is_never_ground(slope):
    ground, ceiling, walls = tunnel(slope)
    maps = build_map(cloud(ground, ceiling, walls, noise=0.01), CFG)
    labels = maps.labels
    n_g, n_c = len(ground), len(ceiling)
    assert (labels[:n_g] == GROUND).mean() > 0.99
    over_floor = np.abs(ceiling[:, 1]) < 1.2  # over the walls' cells the ceiling is obstacle
    assert (labels[n_g : n_g + n_c][over_floor] == CEILING).all()
    wall_labels = labels[n_g + n_c :]  # all but the foot (the lowest 0.15 m of its cells)
    above_foot = walls[:, 2] - slope * walls[:, 0] > 0.2
    assert (wall_labels[above_foot] != GROUND).mean() > 0.995
    assert (wall_labels[above_foot] == OBSTACLE).mean() > 0.995  # columns: obstacle to the top
    # where the floor is unseen (blind zone) nothing is known: the ceiling never became ground
    x, y = GRID.centres()
    ev = maps.elevation
    assert not ev.known[np.hypot(x, y) < 1.2].any()
    floor_cells = ev.known & (np.abs(y) < 1.2)
    np.testing.assert_allclose(ev.mean[floor_cells], slope * x[floor_cells], atol=0.05)


def test_table_top_is_obstacle_floor_under_it_is_ground():
    top = surface(lattice(2, 3, -0.5, 0.5, 0.05), 0.7)
    maps = build_map(cloud(floor(), top), CFG)
    n = len(floor())
    assert (maps.labels[:n] == GROUND).all() and (maps.labels[n:] == OBSTACLE).all()
    np.testing.assert_allclose(maps.obstacles.height, 0.7, atol=1e-5)
    assert np.nanmax(np.abs(maps.elevation.mean)) < 1e-5


def test_box_top_is_ground_sides_are_obstacles():
    f = floor()
    f = f[~((f[:, 0] > 2) & (f[:, 0] < 3) & (np.abs(f[:, 1]) < 0.5))]
    b = box(2.05, 2.95, -0.45, 0.45, 0.5)
    maps = build_map(cloud(f, b), CFG)
    xyz = maps.cloud.xyz  # the cells of x in [2.25, 2.75), |y| < 0.25 hold only the box top
    top = np.isclose(xyz[:, 2], 0.5) & (np.abs(xyz[:, 0] - 2.5) < 0.25) & (np.abs(xyz[:, 1]) < 0.25)
    assert top.sum() == 100
    assert (maps.labels[top] == GROUND).all()
    sides = (maps.cloud.xyz[:, 2] > 0.2) & (maps.cloud.xyz[:, 2] < 0.45)
    assert (maps.labels[sides] == OBSTACLE).all()
    row, col, _ = GRID.cell_of(np.array([[2.5, 0.1]]))
    assert maps.elevation.mean[row[0], col[0]] == pytest.approx(0.5, abs=1e-5)


def test_elevation_fusion_known_answers():
    grid = GridSpec(2, 1.0)
    cfg = ElevationConfig(sensor_sigma=0.1, range_sigma=0.0, attitude_sigma_deg=0.0)
    cells = np.array([0, 0, 1, 1])
    z = np.array([0.0, 0.1, 1.0, 1.0])
    ev = fuse_ground(cells, z, np.zeros(4), None, grid, cfg)
    assert ev.mean[0, 0] == pytest.approx(0.05) and ev.var[0, 0] == pytest.approx(0.005)
    assert ev.known.tolist() == [[True, True], [False, False]] and ev.count[0, 0] == 2
    # inverse-variance weights: range noise 0.1 m/m, ranges 0 and 1 -> variances 0.01 and 0.02
    cfg_r = ElevationConfig(sensor_sigma=0.1, range_sigma=0.1, attitude_sigma_deg=0.0)
    ev = fuse_ground(
        np.array([0, 0]), np.array([0.0, 0.03]), np.array([0.0, 1.0]), None, grid, cfg_r
    )
    assert ev.mean[0, 0] == pytest.approx(0.01) and ev.var[0, 0] == pytest.approx(1 / 150)
    # a shared pose error does not average out
    n = 100
    ev = fuse_ground(np.zeros(n, int), np.zeros(n), np.zeros(n), None, grid, cfg, pose_sigma=0.2)
    assert ev.var[0, 0] == pytest.approx(0.01 / n + 0.04, rel=1e-6)
    # age-driven drift is shared too: sigma = drift * age
    cfg_d = ElevationConfig(
        sensor_sigma=0.1, range_sigma=0.0, attitude_sigma_deg=0.0, drift_sigma=0.1
    )
    ev = fuse_ground(np.zeros(n, int), np.zeros(n), np.zeros(n), np.full(n, 2.0), grid, cfg_d)
    assert ev.var[0, 0] == pytest.approx(0.01 / n + 0.04, rel=1e-6)


def test_elevation_gates_outliers():
    grid = GridSpec(2, 1.0)
    cfg = ElevationConfig(sensor_sigma=0.01, range_sigma=0.0, attitude_sigma_deg=0.0)
    z = np.concatenate([np.random.default_rng(0).normal(0.0, 0.01, 30), [0.14]])
    ev = fuse_ground(np.zeros(31, int), z, np.zeros(31), None, grid, cfg)
    assert abs(ev.mean[0, 0] - z[:30].mean()) < 1e-9 and ev.count[0, 0] == 30
    # two points that disagree beyond the gate keep the first-pass belief, never vanish
    ev = fuse_ground(np.zeros(2, int), np.array([0.0, 0.14]), np.zeros(2), None, grid, cfg)
    assert ev.known[0, 0] and ev.mean[0, 0] == pytest.approx(0.07)


def test_point_variance_grows_with_range_and_attitude_error():
    f = floor(half=7.9, step=0.25)  # one point per cell, at its centre
    r = np.hypot(f[:, 0], f[:, 1])
    maps = build_map(PointCloud(f, ranges=r), CFG)
    e = CFG.elevation
    expected = e.sensor_sigma**2 + (e.range_sigma * r) ** 2 + CFG.pose_sigma**2
    expected += (r * math.tan(math.radians(e.attitude_sigma_deg))) ** 2
    row, col, _ = GRID.cell_of(f)
    np.testing.assert_allclose(maps.elevation.var[row, col], expected, rtol=1e-4)


def test_features_channels_known_answers():
    f = floor(half=4.0)  # 0.05 m lattice: 25 points per 0.25 m cell
    top = surface(lattice(2, 2.5, 0, 0.5, 0.05), 0.7)  # obstacle points 0.7 m up, 10 s old
    xyz = np.concatenate([f, top])
    age = np.concatenate([np.zeros(len(f)), np.full(len(top), 10.0)])
    maps = build_map(PointCloud(xyz, intensity=np.full(len(xyz), 0.5), age=age), CFG)
    feats = maps.features
    assert feats.shape == (N_FEATURES, 64, 64) and feats.dtype == np.float32
    ch = {name: feats[i] for i, name in enumerate(FEATURE_CHANNELS)}
    r, c, _ = GRID.cell_of(np.array([[1.1, -0.6], [2.1, 0.1]]))
    (r0, r1), (c0, c1) = r, c
    assert ch["n_points"][r0, c0] == 25 and ch["hbin_0"][r0, c0] == 25
    assert ch["n_points"][r1, c1] == 50 and ch["obstacle"][r1, c1] == pytest.approx(25 * math.e**-1)
    assert sum(ch[f"hbin_{k}"][r1, c1] for k in range(1, 5)) == 0  # 0.7 m is above the bins
    assert ch["distance"][r0, c0] == pytest.approx(math.hypot(1.125, -0.625))
    unknown = ~maps.elevation.known
    assert unknown.any() and (feats[:, unknown] == 0).all()
    assert (ch["known"] == maps.elevation.known).all()


def test_voxel_grid_counts_and_intensity():
    xyz = np.array([[0.1, 0.1, 0.0], [0.2, 0.3, 0.1], [0.1, 0.1, 1.2], [-7.9, 7.9, -1.9]])
    maps = build_map(PointCloud(xyz, intensity=[0.2, 0.4, 0.9, 1.0]), CFG)
    vox, spec = maps.voxels, CFG.voxels
    assert vox.shape == (spec.n_channels, 32, 32)
    layers = spec.n_layers
    row, col = 16, 16  # the voxel holding (0.1, 0.1)
    assert vox[4, row, col] == pytest.approx(0.3) and vox[layers + 4, row, col] == 2
    assert vox[6, row, col] == pytest.approx(0.9) and vox[layers + 6, row, col] == 1
    assert vox[layers + 0, 31, 0] == 1 and vox[layers:].sum() == 4
    with pytest.raises(ValueError, match="whole number"):
        MappingConfig(grid=GridSpec(10, 0.33))


def test_empty_cloud_gives_an_all_unknown_map():
    maps = build_map(PointCloud(np.zeros((0, 3))), CFG)
    assert not maps.elevation.known.any() and np.isnan(maps.elevation.mean).all()
    assert (maps.features == 0).all() and (maps.voxels == 0).all()


def test_nan_points_are_dropped_with_a_warning():
    xyz = floor(half=1.0)
    xyz[0, 0] = np.nan
    with pytest.warns(UserWarning, match="dropped 1 of"):
        maps = build_map(PointCloud(xyz), CFG)
    assert len(maps.cloud) == len(xyz) - 1


def test_heightmap_built_directly():
    height = np.full(GRID.shape, np.nan)
    height[10:20, 10:20] = 0.3
    ev = ElevationMap.from_heightmap(GRID, height, var=0.01)
    assert ev.known.sum() == 100 and np.nanmax(ev.var) == pytest.approx(0.01)
    with pytest.raises(ValueError, match="shape"):
        ElevationMap.from_heightmap(GRID, height[:5])


def test_a_partial_node_builds_the_dataclass():
    cfg = to_dataclass(MappingConfig, {"grid": {"size": 400, "resolution": 0.1}})
    assert cfg.grid == GridSpec(400, 0.1) and cfg.voxels == VoxelSpec()
