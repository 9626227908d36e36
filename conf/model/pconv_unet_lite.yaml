# The cheapest PartialConv U-Net candidate that keeps 3x3 decoders below half resolution (see
# docs/models.md): 4 levels, widths 8-32, 3x3 encoder kernels, a 1x1 decoder at half
# resolution and a 1x1 last layer. 21k parameters, 0.21 GFLOP at 400 x 400.
defaults:
  - pconv_unet
  - _self_

pconv_unet:
  depth: 4
  widths: [8, 16, 16, 32]
  kernels: [3]
  decoder_kernels: [1, 3]
  final_kernel: 1
