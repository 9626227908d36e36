# A small PartialConv U-Net (depth 4, 8..64 channels) for quick CPU runs and speed studies.
defaults:
  - pconv_unet
  - _self_

pconv_unet:
  depth: 4
  widths: [8, 16, 32, 64]
  kernels: [5, 3, 3, 3]
