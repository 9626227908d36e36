"""The handcrafted cost on scenes with known answers, and its sigma against sampling."""

import math
from dataclasses import replace

import numpy as np
import pytest

from riskcvar.config import to_dataclass
from riskcvar.cost import COMPONENTS, CostConfig, RobotSpec, costmap
from riskcvar.cost.scaling import combine, ramp, ramp_moments
from riskcvar.grid import GridSpec
from riskcvar.io.pointcloud import PointCloud
from riskcvar.mapping import ElevationMap, MappingConfig, ObstaclePoints, build_map
from riskcvar.risk import gaussian_cvar
from tests.helpers.mapping_scenes import box, cloud, floor, lattice, surface

GRID = GridSpec(64, 0.25)
MCFG = MappingConfig(grid=GRID, pose_sigma=0.0)  # the scenes add their own noise; no pose error
CCFG = CostConfig()
X, Y = GRID.centres()


def cost_of(*parts, noise=0.0, cfg=CCFG):
    maps = build_map(cloud(*parts, noise=noise), MCFG)
    return maps, costmap(maps.elevation, maps.obstacles, cfg)


def near(x, y, radius=0.15):
    return np.hypot(X - x, Y - y) < radius


def cell(x, y):
    """The (row, col) of the cell holding (x, y)."""
    row, col, inside = GRID.cell_of(np.array([[x, y]]))
    assert inside[0]
    return row[0], col[0]


def test_flat_floor_is_free():
    _, cost = cost_of(floor(), noise=0.01)
    inner = np.hypot(X, Y) < 4.5
    for name in ("slope", "step", "roughness", "collision"):
        assert np.nanmax(cost.components[name][inner]) < 0.05, name
    assert np.nanmax(cost.geometry["slope_deg"][inner]) < 5 and np.nanmax(cost.mu[inner]) < 0.05
    assert np.nanmax(cost.sigma[inner]) < 0.05
    assert cost.known[inner].all()


def test_box_half_a_metre_is_a_lethal_step_with_collision_around_it():
    f = floor()
    f = f[~((f[:, 0] > 2) & (f[:, 0] < 3) & (np.abs(f[:, 1]) < 0.5))]
    _, cost = cost_of(f, box(2.0, 3.0, -0.5, 0.5, 0.5), noise=0.01)
    c = cost.components
    # the box's border cells: step lethal (those holding a face have its foot for ground)
    for x, y in [(2.1, 0.1), (2.9, -0.1), (2.5, 0.4), (2.4, -0.45)]:
        assert c["step"][cell(x, y)] == 1 and cost.geometry["step"][cell(x, y)] > 0.4
    beside = near(1.875, 0.0) | near(3.125, 0.0) | near(2.5, 0.625)  # floor cells next to it
    assert (c["collision"][beside] == 1).all() and (cost.mu[beside] == 1).all()
    # collision falls off with the distance to the box: 0 beyond the circumscribed radius
    far = (np.abs(Y) < 0.2) & (X > 1.0) & (X < 1.3)  # 0.7 .. 1.0 m before the face
    assert (c["collision"][far] == 0).all() and (c["step"][far] == 0).all()
    assert np.nanmax(cost.mu[np.hypot(X + 2, Y) < 1]) < 0.05  # the floor behind the robot


@pytest.mark.parametrize("angle", [5.0, 20.0, 25.0, 40.0])
def test_ramp_gives_the_slope_cost_of_the_formula(angle):
    xyz = surface(lattice(-6, 6, -6, 6, 0.05), 0.0)
    xyz[:, 2] = math.tan(math.radians(angle)) * xyz[:, 0]
    _, cost = cost_of(xyz)
    inner = np.hypot(X, Y) < 4
    expected = float(np.clip((angle - CCFG.slope_safe_deg) / (30.0 - CCFG.slope_safe_deg), 0, 1))
    np.testing.assert_allclose(cost.geometry["slope_deg"][inner], angle, atol=0.3)
    np.testing.assert_allclose(cost.components["slope"][inner], expected, atol=0.02)


def test_drop_gives_a_negative_obstacle_cost():
    f = floor()  # ends at x = 5: beyond it, no returns
    cliff = f[f[:, 0] < 3.0]  # the floor ends 3 m ahead
    _, cost = cost_of(cliff)
    robot = CCFG.robot
    edge = cell(2.9, 0.1)  # the last known cell ahead, centre (2.875, 0.125)
    d = math.hypot(2.875, 0.125)
    theta = math.atan(robot.sensor_height / d) - math.radians(robot.sensor_beam_spacing_deg)
    bound = (d + CCFG.negative_lookahead) * math.tan(theta) - robot.sensor_height
    assert cost.geometry["drop"][edge] == pytest.approx(bound, abs=0.02)
    assert bound > robot.max_drop and (cost.components["negative"][edge] == 1).all()
    before = cell(2.4, 0.1)  # 0.5 m before the edge: within the body's half-length
    assert cost.components["negative"][before] == 1
    assert np.nanmax(cost.components["negative"][np.hypot(X, Y) < 1.5]) == 0
    # a visible drop: a pit 0.25 m deep
    pit = floor()
    inside = (np.abs(pit[:, 0] - 2.0) < 0.5) & (np.abs(pit[:, 1]) < 0.5)
    pit[inside, 2] = -0.25
    _, cost = cost_of(pit)
    rim = cell(1.4, 0.1)
    assert cost.geometry["drop"][rim] == pytest.approx(0.25, abs=1e-3)
    assert cost.components["negative"][rim] == pytest.approx((0.25 - 0.1) / (0.3 - 0.1), abs=1e-3)


def test_empty_cloud_is_all_unknown_without_crashing():
    _, cost = cost_of()
    assert not cost.known.any()
    for a in (cost.mu, cost.sigma, *cost.components.values()):
        assert np.isnan(a).all()
    assert np.isnan(cost.cvar(0.9)).all()


def test_robot_interaction_parameters_change_the_cost():
    step = floor()
    step[step[:, 0] > 2.0, 2] = 0.2  # a 0.2 m step up at x = 2
    maps = build_map(cloud(step), MCFG)
    low = costmap(
        maps.elevation, maps.obstacles, replace(CCFG, robot=replace(RobotSpec(), max_step=0.2))
    )
    high = costmap(maps.elevation, maps.obstacles, CCFG)
    edge = cell(2.1, 0.1)
    assert low.components["step"][edge] == 1.0
    assert high.components["step"][edge] == pytest.approx((0.2 - 0.1) / (0.3 - 0.1), abs=1e-3)
    with pytest.raises(ValueError, match="step"):
        replace(CCFG, robot=replace(RobotSpec(), max_step=0.05))  # below step_safe


def test_label_path_skips_sigma_with_the_same_mu():
    f = floor()
    maps = build_map(cloud(f, box(2, 3, -0.5, 0.5, 0.4), noise=0.01), MCFG)
    full = costmap(maps.elevation, maps.obstacles, CCFG)
    label = costmap(maps.elevation, maps.obstacles, CCFG, with_sigma=False)
    assert label.sigma is None
    np.testing.assert_array_equal(full.mu, label.mu)
    with pytest.raises(ValueError, match="with_sigma"):
        label.var(0.9)


def test_cost_of_a_heightmap_and_obstacle_grid_built_directly():
    height = np.zeros(GRID.shape)
    height[:, X[0] > 2.0] = 0.5  # a 0.5 m terrace
    blocked = np.zeros(GRID.shape, dtype=bool)
    blocked[32, 20] = True
    cost = costmap(ElevationMap.from_heightmap(GRID, height), blocked, CCFG)
    assert cost.components["step"][cell(2.1, 0.1)] == 1
    assert (cost.components["collision"][near(X[32, 20], Y[32, 20], 0.3)] == 1).all()
    assert np.nanmax(cost.sigma) < 1e-6  # a certain map has a certain cost
    pts = ObstaclePoints.from_xyz(np.array([[X[32, 20], Y[32, 20], 0.5]]), 0.0, GRID)
    via_points = costmap(ElevationMap.from_heightmap(GRID, height), pts, CCFG)
    np.testing.assert_array_equal(via_points.mu, cost.mu)
    with pytest.raises(ValueError, match="bool"):
        costmap(ElevationMap.from_heightmap(GRID, height), blocked.astype(int), CCFG)


def test_ramp_moments_match_sampling():
    rng = np.random.default_rng(0)
    x = np.array([-0.5, 0.05, 0.15, 0.2, 0.29, 0.5, 0.2])
    sd = np.array([0.2, 0.05, 0.1, 0.0, 0.02, 0.3, 1e-12])
    m1, m2 = ramp_moments(x, sd, 0.1, 0.3)
    draws = ramp(x + sd * rng.standard_normal((400_000, len(x))), 0.1, 0.3)
    np.testing.assert_allclose(m1, draws.mean(0), atol=3e-3)
    np.testing.assert_allclose(m2, (draws**2).mean(0), atol=3e-3)
    # noisy-or of independent components: exact variance
    c = [draws[:, 1], draws[:, 2]]
    _, sigma = combine([x[1:2], x[2:3]], [(m1[1:2], m2[1:2]), (m1[2:3], m2[2:3])], "noisy_or")
    assert sigma[0] == pytest.approx((1 - (1 - c[0]) * (1 - c[1])).std(), abs=3e-3)


def test_sigma_matches_sampled_elevation_maps():
    """sigma against the std of the cost over elevation maps drawn from N(mean, var)."""
    grid = GridSpec(32, 0.25)
    x, y = grid.centres()
    rng = np.random.default_rng(1)
    height = 0.12 * np.sin(1.3 * x) * np.cos(0.9 * y) + 0.25 * (x > 1.5)  # bumps and a step
    known = rng.random(grid.shape) > 0.05
    sd = 0.04
    ev = ElevationMap.from_heightmap(grid, np.where(known, height, np.nan), var=sd**2)
    cost = costmap(ev, None, CCFG)
    samples = np.stack(
        [
            costmap(
                ElevationMap.from_heightmap(grid, ev.mean + sd * rng.standard_normal(grid.shape)),
                None,
                CCFG,
                with_sigma=False,
            ).mu
            for _ in range(300)
        ]
    )
    empirical = samples[:, known].std(axis=0)
    analytic = cost.sigma[known]
    assert np.corrcoef(analytic, empirical)[0, 1] > 0.9
    assert 0.6 < np.median(analytic) / np.median(empirical) < 1.2


def test_gaussian_baseline_is_riskcvar_risk():
    _, cost = cost_of(floor(), box(2, 3, -0.5, 0.5, 0.2), noise=0.02)
    np.testing.assert_array_equal(cost.cvar(0.9), gaussian_cvar(cost.mu, cost.sigma, 0.9))
    assert set(cost.components) == set(COMPONENTS)


def test_a_partial_cost_node_builds_the_config():
    cfg = to_dataclass(CostConfig, {"robot": {"max_step": 0.25}, "combine": "max"})
    assert cfg.robot.max_step == 0.25 and cfg.robot.length == 1.1
    with pytest.raises(ValueError, match="combine"):
        CostConfig(combine="mean")


def test_ramps_reject_inverted_thresholds():
    with pytest.raises(ValueError, match="lethal > safe"):
        ramp(np.zeros(2), 0.3, 0.1)
    with pytest.raises(ValueError, match="body_clearance"):
        RobotSpec(body_clearance=1.0, height=0.8)


def test_points_with_only_intensity_work():
    xyz = floor(half=2.0)
    maps = build_map(PointCloud(xyz, intensity=np.ones(len(xyz))), MCFG)
    assert costmap(maps.elevation, maps.obstacles, CCFG).known.any()
