# The PartialConv U-Net on the BEV features, sized to train on 2 CPU cores at 160 x 160.
# Mirrors riskcvar.models.costmap_net.ModelConfig (build: riskcvar.models.build_model).
backbone: pconv_unet
support: [0.0, 1.0]   # var_cvar projects VaR/CVaR onto the costs' range (null: unbounded; see ModelConfig)
handcrafted_inputs: false   # true: read the handcrafted mu, sigma beside the ten features
head: cvar            # cvar | point (the L1 baseline) | gaussian (the NLL baseline)
norm:                 # fixed input transform inside the model (riskcvar.models.inputs)
  elevation_scale: 1.0    # m
  distance_scale: 20.0    # m
  intensity_scale: 1.0    # voxel intensity units (LinkNet only)
pconv_unet:
  depth: 5                    # inputs padded (mask 0) to a multiple of 2^depth, cropped back
  widths: [16, 32, 64, 96, 128]   # encoder widths per level (a shorter list repeats its last)
  kernels: [7, 5, 5, 3]       # encoder kernels per level (the paper's 7, 5, 5, 3, 3, ...)
  decoder_kernel: 3
  decoder_kernels: null       # per level, half resolution first (null: decoder_kernel on all)
  final_kernel: 3
  output_stride: 1             # 2: the last layer at half resolution, upsampled (2x2 cells)
  batch_norm: true
