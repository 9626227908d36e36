# riskcvar.cost.CostConfig for a Clearpath Husky A200 (wheeled, skid-steer): only what differs
# from the dataclass defaults (Spot's: conf/cost/spot.yaml). Units: metres, degrees.
# Spec sheet (Husky A200 User Manual, "System Specifications", docs.clearpathrobotics.com):
# 990 x 670 x 390 mm (L x W x H), ground clearance 130 mm, wheelbase 512 mm, track 550 mm,
# climb grade 45 deg, traversal grade / sideslope 30 deg, 1 m/s; wheels 330 mm (r = 0.1651 m,
# husky_description). The sensor is ours: a VLP-16 on the top plate (0.39 m) on a short riser.
robot:
  length: 0.99
  width: 0.67
  body_clearance: 0.13          # the spec's ground clearance: taller obstacles hit the chassis
  height: 0.49                  # the VLP-16's top (72 mm tall, its optical centre at 0.45 m)
  max_step: 0.12                # below the 0.13 m clearance and ~0.7 of the 0.165 m wheel radius
  max_drop: 0.15                # about the wheel radius: deeper, the bumper or belly strikes
  # max_slope_deg: 30 (the default): the spec's sideslope; a cell's cost has no heading, so the
  # lesser of climb (45) and sideslope (30)
  sensor_height: 0.45           # VLP-16 optical centre: top plate 0.39 + riser 0.02 + 0.04
step_safe: 0.04                 # a wheel feels 4 cm (Spot steps over 10 cm)
roughness_lethal: 0.06          # about half the clearance (Spot: 0.1)
negative_radius: 0.5            # about half the 0.99 m body (Spot: 0.6)
negative_safe: 0.05
