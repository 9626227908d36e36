# The default dataset: 1/20 of the paper's samples per environment, 160 x 160 cells of 0.25 m
# (40 m, the paper's extent), K = 8 label draws; plus two held-out worlds of every family (the
# honest ID test) with K = 32 draws, so that the per-cell oracle there is sharp. Mirrors riskcvar.data.generate.DataConfig;
# paper.yaml and tiny.yaml start from this file. The mapping and the nominal robot's cost come
# from riskcvar/conf/mapping/default.yaml and riskcvar/conf/cost/spot.yaml (one grid: mapping.grid is `grid`).
defaults:
  - /mapping@mapping: default
  - /cost@cost: spot
  - _self_

root: data/small
grid:
  size: 160
  resolution: 0.25
environments: {SA: 79, SO: 144, LM: 47, LC: 17, TA: 43, TB: 57}
samples_per_world: 40
label_draws: 8
seed: 0
workers: 2
overwrite: false

sim:  # riskcvar.sim.recording.SimConfig
  history_s: 2.0  # seconds of scans aggregated per sample
  scan_stride: 2  # every 2nd VLP-16 scan of them (5 Hz)
  sample_period_s: 2.0
  lidar:  # VLP-16
    n_beams: 16
    elevation_min_deg: -15.0
    elevation_max_deg: 15.0
    n_columns: 1800
    rate_hz: 10.0
    min_range: 0.5
    max_range: 100.0
    mount_height: 0.6
    mount_x: 0.0
    range_noise: 0.015
    range_noise_quadratic: 0.0
    dropout: 0.03
    dropout_grazing: 0.4
    dropout_dark: 0.25
    intensity_noise: 0.03
  cameras:  # Spot's five ground-facing depth cameras, subsampled
    enabled: true
    width: 24
    height: 16
    hfov_deg: 87.0
    vfov_deg: 58.0
    yaws_deg: [25.0, -25.0, 90.0, -90.0, 180.0]
    pitch_deg: 45.0
    mount_height: 0.4
    mount_radius: 0.45
    rate_hz: 2.0
    min_range: 0.3
    max_range: 4.0
    range_noise: 0.005
    range_noise_quadratic: 0.004
    dropout: 0.05
    dropout_grazing: 0.3
    dropout_dark: 0.0
    intensity_noise: 0.05
  odometry:  # drift per sqrt(m) / sqrt(s), per-scan jitter, gravity error, ICP slips
    drift_xy: 0.04
    drift_z: 0.03
    drift_yaw_deg: 0.5
    drift_tilt_deg: 0.15
    drift_xy_time: 0.005
    jitter_xy: 0.02
    jitter_z: 0.015
    jitter_yaw_deg: 0.2
    jitter_tilt_deg: 0.1
    attitude_deg: 0.3
    slip_probability: 0.15
    slip_xy: 0.15
    slip_z: 0.06
    slip_yaw_deg: 1.5
    scale: 1.0
  trajectory:  # a Spot-sized body at <= 1 m/s
    speed_min: 0.5
    speed_max: 1.0
    turn_slowdown: 2.0
    yaw_rate_max: 0.8
    pause_per_m: 0.01
    pause_s: 3.0
    smoothing: 3
    body_length: 1.1
    body_width: 0.5
    sway_deg: 0.8
    sway_hz: 1.6
    bob: 0.01
    step: 0.05

mapping:  # riskcvar.mapping.MappingConfig, from riskcvar/conf/mapping/default.yaml
  grid: ${..grid}

# cost: riskcvar.cost.CostConfig, from riskcvar/conf/cost/spot.yaml: the nominal robot (input, truth)

heldout_worlds:  # riskcvar.data.generate.HeldoutWorlds: new world seeds, test only
  worlds: 2
  samples_per_world: 6
  label_draws: 32

labels:  # riskcvar.data.sample.LabelConfig
  interaction:  # per label draw, uniform in [low, high]
    max_step: [0.2, 0.4]
    max_drop: [0.2, 0.4]
    max_slope_deg: [24.0, 36.0]
    roughness_lethal: [0.07, 0.14]
  truth_subsamples: 3

# --- loading (riskcvar.data.datamodule.CostmapDataModule); generation ignores these keys ---
name: small
holdout: null          # an environment id (SA SO LM LC TA TB): leave-one-out OOD test
batch_size: 4
num_workers: 0
fractions: [0.9, 0.05, 0.05]   # train / val / test
generate_if_missing: true
