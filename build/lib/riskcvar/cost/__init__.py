"""The handcrafted traversability cost (mu, sigma) of an elevation map and obstacles."""

from riskcvar.cost.handcrafted import COMPONENTS, CostConfig, CostMap, costmap
from riskcvar.cost.robot import RobotSpec, with_kitti_sensor

__all__ = ["COMPONENTS", "CostConfig", "CostMap", "RobotSpec", "costmap", "with_kitti_sensor"]
