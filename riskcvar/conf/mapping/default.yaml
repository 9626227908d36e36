# riskcvar.mapping.MappingConfig, field by field; build it with
# riskcvar.config.to_dataclass(MappingConfig, node). Units: metres, degrees, seconds.
grid:                       # robot-centred costmap grid (riskcvar.grid.GridSpec)
  size: 160                 # cells per side; the paper: 400
  resolution: 0.25          # m per cell; the paper: 0.1 (both cover 40 m)
segmentation:               # riskcvar.mapping.segmentation (grid-based, tunnel-proof)
  candidate_height: 0.5     # ground candidates lie below this + tan(candidate_slope_deg) * r
  candidate_slope_deg: 35.0
  ground_cell: 1.0          # coarse cells of the local ground surface estimate
  rise_tolerance: 0.3       # a coarse cell this far above its neighbours' slope is an object
  ceiling_height: 1.2       # above the local ground: ceiling (keep it above the robot's height)
  ground_band: 0.15         # ground = within this of the cell's lowest non-ceiling point
elevation:                  # riskcvar.mapping.elevation (per-cell Kalman / inverse variance)
  sensor_sigma: 0.03        # point height noise at zero range
  range_sigma: 0.002        # + this per metre of range (in quadrature)
  attitude_sigma_deg: 0.1   # roll/pitch error: r * tan(this), shared by the points
  drift_sigma: 0.0          # odometry drift per second of point age, shared
  gate_sigma: 3.0           # outlier gate around the first-pass cell mean
  min_points: 1             # fused points for a cell to be known
features:                   # riskcvar.mapping.features (the 10 BEV channels)
  hbin_start: -0.05         # lower edge of height bin 0, relative to the elevation
  hbin_size: 0.1            # the paper's 0.1 m bins
  obstacle_decay_s: 10.0    # obstacle weight exp(-age / this); 0: no decay
pose_sigma: 0.05            # robot position uncertainty (m) the elevation variance carries
voxels:                     # riskcvar.channels.VoxelSpec (the LinkNet input)
  voxel_size: 0.5
  z_min: -2.0
  z_max: 3.0
  occupancy: true           # per-layer point counts after the mean intensities
