# riskcvar.data.bag_import.BagImportConfig, field by field: how riskcvar-import-bag turns a
# ROS bag into dataset samples (build: riskcvar.config.to_dataclass(BagImportConfig, node);
# riskcvar-import-bag --config this.yaml, its options override). Units: m, s, rad, degrees.
bag:                    # riskcvar.io.rosbag.BagConfig
  cloud_topic: null     # PointCloud2 topic; null: the bag's only one
  odom_topic: null      # Odometry / PoseStamped / PoseWithCovarianceStamped; null: the only one
  history_s: 2.0        # seconds of scans aggregated per sample (the simulator's)
  scan_stride: 2        # every 2nd scan of them (10 Hz -> 5 Hz, the simulator's)
  base_height: 0.0      # the odometry child frame's height above the ground (0: a footprint)
  extrinsic: null       # [x, y, z, roll, pitch, yaw] of the sensor in that frame; null: /tf_static
  max_odom_gap_s: 0.25  # a scan this far from every odometry message is an error
environment: bag        # the samples' environment name (the DataModule's holdout id)
period_s: 2.0           # one sample every 2 s of the bag (the simulator's)
start_s: null           # the first window's end after the first scan; null: history_s
label_draws: 1          # K; 1 = the paper's label (the handcrafted mean cost mu of the map)
seed: 0
odometry:               # riskcvar.sim.odometry.OdometryConfig: drift of draws 1 .. K-1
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
  scale: 1.0            # 0: draws keep the recorded odometry
labels:                 # riskcvar.data.sample.LabelConfig
  interaction:          # robot-ground interaction of draws 1 .. K-1, uniform in [low, high]
    max_step: [0.2, 0.4]
    max_drop: [0.2, 0.4]
    max_slope_deg: [24.0, 36.0]
    roughness_lethal: [0.07, 0.14]
  truth_subsamples: 3   # unused for bags (no truth)
