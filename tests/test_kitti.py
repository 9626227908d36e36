"""The pipeline on real scans: KITTI Velodyne (tests/fixtures/kitti, see SOURCE.md for the licence).

The regions were read off outputs/kitti/*.png (``python experiments/figure_kitti.py``): the road
ahead and to the left of the car, the parked car whose corner is at (7, -2.2) m, the one whose
corner is at (5, 5.5) m, and the building wall along y = 11.5 .. 12 m. The sensor is 1.73 m
above the road, so the robot frame lifts z by 1.73 (z = 0 on the road under the car).
"""

from pathlib import Path

import numpy as np
import pytest

from riskcvar.cost import CostConfig, costmap, with_kitti_sensor
from riskcvar.grid import GridSpec
from riskcvar.io.pointcloud import to_robot_frame
from riskcvar.io.readers import KITTI_SENSOR_HEIGHT, read_points
from riskcvar.mapping import GROUND, OBSTACLE, MappingConfig, build_map

DATA = Path(__file__).parent / "fixtures" / "kitti"
GRID = GridSpec(400, 0.1)
ROBOT = with_kitti_sensor()
ROAD = {"ahead": (4.0, 6.5, -1.5, 1.5), "left": (-2.0, 2.0, 4.0, 8.0)}
CARS = {"car at (7, -2.2)": (7.0, 10.5, -3.8, -1.8), "car at (5, 5.5)": (3.5, 6.5, 5.0, 9.0)}
WALL = (0.0, 10.0, 11.0, 12.5)


@pytest.fixture(scope="module", params=["000000.bin", "000001.bin"])
def scan(request):
    cloud = to_robot_frame(read_points(DATA / request.param), base_height=KITTI_SENSOR_HEIGHT)
    maps = build_map(cloud, MappingConfig(grid=GRID))
    return maps, costmap(maps.elevation, maps.obstacles, CostConfig(robot=ROBOT))


def _points(maps, box, z0=-np.inf, z1=np.inf):
    x0, x1, y0, y1 = box
    xyz = maps.cloud.xyz
    sel = (xyz[:, 0] > x0) & (xyz[:, 0] < x1) & (xyz[:, 1] > y0) & (xyz[:, 1] < y1)
    return maps.labels[sel & (xyz[:, 2] > z0) & (xyz[:, 2] < z1)]


def _mu(cost, box):
    x0, x1, y0, y1 = box
    x, y = GRID.centres()
    sel = (x > x0) & (x < x1) & (y > y0) & (y < y1) & cost.known
    assert sel.sum() > 100
    return cost.mu[sel]


def test_the_scan_is_in_the_robot_frame(scan):
    maps, _ = scan
    road = maps.elevation.mean[np.hypot(*GRID.centres()) < 8]
    assert abs(np.nanmedian(road)) < 0.05  # the road under the car is z = 0


@pytest.mark.parametrize("side", ROAD)
def test_the_road_around_the_car_is_ground_and_cheap(scan, side):
    maps, cost = scan
    labels = _points(maps, ROAD[side])
    assert len(labels) > 1000 and (labels == GROUND).mean() > 0.99
    mu = _mu(cost, ROAD[side])
    assert np.median(mu) < 0.02 and mu.mean() < 0.05


@pytest.mark.parametrize("car", CARS)
def test_parked_cars_are_obstacles_and_expensive(scan, car):
    maps, cost = scan
    body = _points(maps, CARS[car], 0.3, 1.2)  # the body, between the bumper and the roof
    assert len(body) > 300 and (body == OBSTACLE).mean() > 0.6
    assert (_mu(cost, CARS[car]) > 0.9).mean() > 0.75


def test_the_wall_is_an_obstacle_and_expensive(scan):
    maps, cost = scan
    wall = _points(maps, WALL, 0.3, 1.2)
    assert len(wall) > 1000 and (wall == OBSTACLE).mean() > 0.75
    assert (_mu(cost, WALL) > 0.9).mean() > 0.95
