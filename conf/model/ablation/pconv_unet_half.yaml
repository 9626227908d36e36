# pconv_unet_lite with its last layer at half resolution (see docs/models.md): no layer works
# on the full 400 x 400 grid but the first convolution, so costs are constant on 2x2 cells
# (0.2 m on the paper's 0.1 m grid). ~21k parameters, 0.19 GFLOP at 400 x 400.
defaults:
  - /model/pconv_unet_lite@_here_
  - _self_

pconv_unet:
  output_stride: 2
