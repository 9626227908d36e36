# @package data
# A Clearpath Husky A200 instead of Spot, for any dataset size: one config choice,
#   riskcvar-generate data=small +robot=husky
#   riskcvar-train +robot=husky
# It changes what a robot is in the data: the nominal cost (conf/cost/husky.yaml),
# where the simulated LiDAR sits, how the body moves, and the per-label-draw interaction ranges.
# The dataset goes to data/<name>_husky (data/small_husky for data=small) unless data.root is given.
defaults:
  - override /cost@cost: husky
  - _self_

root: data/${.name}_husky
sim:
  lidar:
    mount_height: 0.45          # = cost.robot.sensor_height (DataConfig checks they agree)
  cameras:
    enabled: false              # Spot's five body depth cameras: a Husky has none
  trajectory:                   # skid-steer, 1 m/s like Spot (the defaults' 0.5..1 m/s cruise)
    body_length: 0.99           # the spec's footprint; its four ground contacts lie at
    body_width: 0.67            # +-0.35 L and +-0.4 W (wheels: +-0.256 m and +-0.275 m)
    sway_deg: 0.0               # no gait: attitude from the ground under the wheels only
    bob: 0.0
labels:
  interaction:                  # per label draw, uniform in [low, high] around the nominal robot
    max_step: [0.08, 0.16]      # nominal 0.12: tyre grip, approach speed, load
    max_drop: [0.10, 0.20]      # nominal 0.15
    # max_slope_deg: [24, 36] as Spot's, around the same nominal 30
    roughness_lethal: [0.04, 0.08]   # nominal 0.06
