# LinkNet with a VGG19 encoder on the 0.5 m voxel grid, sized to train on 2 CPU cores.
# Mirrors riskcvar.models.costmap_net.ModelConfig (build: riskcvar.models.build_model, which
# takes the data's VoxelSpec for the input channels).
backbone: linknet_voxel
support: [0.0, 1.0]   # var_cvar projects VaR/CVaR onto the costs' range (null: unbounded; see ModelConfig)
handcrafted_inputs: false   # true: read the handcrafted mu, sigma beside the ten features
head: cvar            # cvar | point | gaussian
norm:
  elevation_scale: 1.0
  distance_scale: 20.0
  intensity_scale: 1.0    # 1 for reflectance in [0, 1] (KITTI); 255 for raw VLP-16 intensity
linknet_voxel:
  width_mult: 0.25        # VGG19 widths x 0.25 (16 .. 128 channels)
  batch_norm: true
  refine_channels: 16     # the full-resolution layer after upsampling to the costmap grid
  refine_kernel: 1        # its kernel (1: per pixel, on the upsampled map and alpha)
  pretrained: null        # path of a torchvision VGG19 state dict (needs width_mult: 1)
