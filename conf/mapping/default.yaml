# riskcvar.mapping.MappingConfig's defaults: a 160 x 160 grid of 0.25 m (the paper: 400 x 400 of
# 0.1 m, both 40 m), the segmentation, elevation, BEV feature and voxel settings. A mapping file
# holds only what differs from the dataclass (units: metres, degrees, seconds), e.g.
#   grid: {size: 400, resolution: 0.1}
# Build one with riskcvar.config.to_dataclass(MappingConfig, node); riskcvar-import-bag and
# riskcvar-costmap read such a file with --mapping.
