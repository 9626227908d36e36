# pconv_unet_lite with a fifth level (receptive field ~2x; 400 x 400 is padded to 416 x 416).
# 49k parameters, 0.25 GFLOP at 400 x 400.
defaults:
  - /model/pconv_unet_lite@_here_
  - _self_

pconv_unet:
  depth: 5
