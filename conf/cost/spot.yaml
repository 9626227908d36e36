# The handcrafted cost of a Spot-sized legged robot: riskcvar.cost.CostConfig's defaults
# (riskcvar.cost.RobotSpec: 1.1 x 0.5 m, 0.3 m steps and drops, 30 deg slopes, a VLP-16 0.6 m up).
# Another robot's file holds only what differs (units: metres, degrees), e.g.
#   robot: {max_step: 0.2, sensor_height: 1.73}
# Build one with riskcvar.config.to_dataclass(CostConfig, node); riskcvar-import-bag reads such
# a file with --cost.
