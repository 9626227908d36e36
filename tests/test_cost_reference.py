"""``riskcvar.cost.costmap`` against the code it replaced (tests/helpers/cost_reference.py).

The costmap rounds to float32 only where nothing cancels afterwards: the depth bound and its
variance (float64 values) before their window maxima; the window extremes of the float32
heights and variances only select, the mask's window sums are exact integers, and the sums
of z, z^2 and of the variances (which the plane's residual and the slope's variance cancel)
and all the algebra after the filters stay float64, in a different order of summation. So mu,
sigma and every component stay within ``ATOL`` of the reference: they live in [0, 1] and are
stored as float32 (a spacing of 6e-8 near 1); the differences seen are one or two of those
spacings (float32 variance sums, tried, gave 1.4e-6 on sparse wide windows); 1e-5 leaves a
wide margin and lies far below anything a planner, a label (stored as float16) or a model
could tell apart. The known mask and where the outputs are NaN must be the same exactly.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from omegaconf import OmegaConf

from riskcvar.config import CONF_DIR, to_dataclass
from riskcvar.cost import COMPONENTS, CostConfig, RobotSpec, costmap, with_kitti_sensor
from riskcvar.grid import GridSpec
from riskcvar.io.pointcloud import to_robot_frame
from riskcvar.io.readers import KITTI_SENSOR_HEIGHT, read_points
from riskcvar.lidar import VLP32C
from riskcvar.mapping import ElevationMap, MappingConfig, build_map
from tests.helpers import cost_reference as reference

ATOL = 1e-5
KITTI = Path(__file__).parent / "fixtures" / "kitti"
KITTI_COST = CostConfig(robot=with_kitti_sensor(CostConfig().robot))
HUSKY = to_dataclass(CostConfig, OmegaConf.load(CONF_DIR / "cost" / "husky.yaml"))


def assert_matches(elevation, obstacles, cfg, *, with_sigma=True):
    """The new costmap equals the reference within ATOL, NaN and known exactly."""
    new = costmap(elevation, obstacles, cfg, with_sigma=with_sigma)
    old = reference.costmap(elevation, obstacles, cfg, with_sigma=with_sigma)
    np.testing.assert_array_equal(new.known, old.known)
    outputs = {"mu": (new.mu, old.mu)}
    outputs.update({name: (new.components[name], old.components[name]) for name in COMPONENTS})
    if with_sigma:
        outputs["sigma"] = (new.sigma, old.sigma)
    else:
        assert new.sigma is None and old.sigma is None
    for name, (a, b) in outputs.items():
        assert a.dtype == np.float32 and a.shape == b.shape, name
        np.testing.assert_array_equal(np.isnan(a), np.isnan(b), err_msg=name)
        np.testing.assert_allclose(a, b, rtol=0, atol=ATOL, equal_nan=True, err_msg=name)
    assert set(new.geometry) == set(old.geometry)
    for name, b in old.geometry.items():
        a = new.geometry[name]
        assert a.dtype == b.dtype and a.shape == b.shape, name
        if b.dtype == bool:
            np.testing.assert_array_equal(a, b, err_msg=name)
        else:  # metres and degrees: float32 rounding of values up to a few tens
            np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-6, equal_nan=True, err_msg=name)
    return new


@pytest.fixture(scope="module")
def kitti_maps():
    """The two KITTI scans mapped on the paper's grid (one scan) and on the default one."""
    clouds = {
        name: to_robot_frame(read_points(KITTI / name), base_height=KITTI_SENSOR_HEIGHT)
        for name in ("000000.bin", "000001.bin")
    }
    maps = {}
    for grid, names in ((GridSpec(400, 0.1), ["000000.bin"]), (GridSpec(160, 0.25), clouds)):
        for name in names:
            cfg = MappingConfig(grid=grid)
            maps[name, grid.size] = build_map(clouds[name], cfg, features=False, voxels=False)
    return maps


@pytest.mark.parametrize(
    "scan", [("000000.bin", 400), ("000000.bin", 160), ("000001.bin", 160)], ids=str
)
def test_kitti_scans_match_the_reference(kitti_maps, scan):
    maps = kitti_maps[scan]
    cost = assert_matches(maps.elevation, maps.obstacles, KITTI_COST)
    assert cost.known.mean() > 0.1 and np.nanmax(cost.components["negative"]) > 0.5


def test_kitti_label_path_and_husky_match_the_reference(kitti_maps):
    maps = kitti_maps["000001.bin", 160]
    assert_matches(maps.elevation, maps.obstacles, KITTI_COST, with_sigma=False)
    husky = replace(HUSKY, robot=with_kitti_sensor(HUSKY.robot))
    assert_matches(maps.elevation, maps.obstacles, husky)


def synthetic(grid: GridSpec, seed: int, *, offset: float = 0.0, known_share: float = 0.7):
    """An elevation map with a slope, a step, a trench, a hole, scattered unknown cells and a
    variance that varies from cell to cell (some exactly 0); and an obstacle grid."""
    rng = np.random.default_rng(seed)
    x, y = grid.centres()
    height = offset + np.tan(np.radians(20.0)) * np.clip(x, 0.0, None)  # a 20 deg slope
    height += np.where((np.abs(x + 2.0) < 0.6) & (np.abs(y) < 1.5), 0.25, 0.0)  # a step
    height -= np.where(np.abs(y - 2.5) < 0.4, 0.4, 0.0)  # a trench
    height += rng.normal(0.0, 0.01, grid.shape)
    height[np.hypot(x + 1.0, y + 2.5) < 0.8] = np.nan  # a hole
    height[rng.random(grid.shape) > known_share] = np.nan
    var = rng.uniform(0.0, 0.05, grid.shape) ** 2
    var[rng.random(grid.shape) < 0.1] = 0.0
    blocked = np.zeros(grid.shape, dtype=bool)
    blocked[(np.abs(x - 1.0) < 0.3) & (np.abs(y + 1.0) < 0.3)] = True
    blocked[rng.random(grid.shape) < 0.002] = True
    return ElevationMap.from_heightmap(grid, height, var), blocked


CONFIGS = {
    "spot": CostConfig(),
    "husky": HUSKY,
    "max": CostConfig(combine="max"),
    "vlp32c table, wide windows": CostConfig(
        robot=RobotSpec(sensor_beam_elevations_deg=VLP32C),
        slope_radius=0.5,
        negative_radius=1.2,
        negative_lookahead=1.0,
    ),
}


@pytest.mark.parametrize("config", CONFIGS)
@pytest.mark.parametrize(
    "case",
    [
        (GridSpec(120, 0.1), {}),
        (GridSpec(64, 0.25), {"known_share": 0.25}),
        (GridSpec(80, 0.1), {"offset": 60.0, "known_share": 1.0}),  # far from z = 0, all known
    ],
    ids=["0.1 m", "sparse 0.25 m", "high and dense"],
)
def test_synthetic_maps_match_the_reference(config, case):
    grid, kwargs = case
    elevation, blocked = synthetic(grid, seed=len(config), **kwargs)
    cfg = CONFIGS[config]
    assert_matches(elevation, blocked, cfg)
    assert_matches(elevation, None, cfg, with_sigma=False)


def test_degenerate_maps_match_the_reference():
    grid = GridSpec(48, 0.25)
    nothing = ElevationMap.from_heightmap(grid, np.full(grid.shape, np.nan))
    cost = assert_matches(nothing, None, CostConfig())
    assert not cost.known.any() and np.isnan(cost.mu).all()
    flat = ElevationMap.from_heightmap(grid, np.zeros(grid.shape), 1e-4)
    assert_matches(flat, np.ones(grid.shape, dtype=bool), CostConfig())
    line = np.full(grid.shape, np.nan)
    line[20, :] = 0.1 * np.arange(grid.size)  # collinear known cells: no plane anywhere
    cost = assert_matches(ElevationMap.from_heightmap(grid, line, 1e-3), None, CostConfig())
    assert not cost.geometry["plane_valid"].any()
