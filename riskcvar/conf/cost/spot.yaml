# riskcvar.cost.CostConfig for a Spot-sized legged robot, field by field; build it with
# riskcvar.config.to_dataclass(CostConfig, node). Units: metres, degrees.
# Each component ramps linearly from 0 at "safe" to 1 (lethal) at the robot's limit.
robot:                          # riskcvar.cost.RobotSpec: size and lethal limits
  length: 1.1
  width: 0.5
  body_clearance: 0.3           # obstacles between this and height hit the body
  height: 0.8                   # top of the robot with its sensor head
  max_step: 0.3                 # step: lethal
  max_drop: 0.3                 # negative obstacle: lethal
  max_slope_deg: 30.0           # slope: lethal
  sensor_height: 0.6            # LiDAR above the ground (KITTI: 1.73)
  sensor_beam_spacing_deg: 2.0  # VLP-16 (KITTI HDL-64E: 0.4)
slope_radius: 0.3               # plane-fit window half-width
slope_safe_deg: 10.0
step_radius: 0.2                # max - min window half-width
step_safe: 0.1
roughness_safe: 0.02            # residual std of the plane fit
roughness_lethal: 0.1
negative_radius: 0.6            # drop window half-width (about half the body)
negative_lookahead: 3.0         # how far beyond a cell gaps of unknown cells are traced
negative_safe: 0.1
collision_min_points: 1         # obstacle points in a cell's collision band to block it
combine: noisy_or               # noisy_or: 1 - prod(1 - c_k) | max
