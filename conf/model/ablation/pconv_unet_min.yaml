# The smallest PartialConv U-Net candidate (see docs/models.md): pconv_unet_lite with 1x1
# decoders on every level -- all spatial context comes from the stride-2 3x3 encoder.
# 11k parameters, 0.13 GFLOP at 400 x 400.
defaults:
  - /model/pconv_unet_lite@_here_
  - _self_

pconv_unet:
  decoder_kernel: 1
  decoder_kernels: null
