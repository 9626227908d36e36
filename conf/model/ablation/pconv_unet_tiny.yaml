# A small PartialConv U-Net (depth 4, 8..64 channels) for quick CPU runs and speed studies.
defaults:
  - /model/pconv_unet@_here_
  - _self_

pconv_unet:
  depth: 4
  widths: [8, 16, 32, 64]
  kernels: [5, 3, 3, 3]
