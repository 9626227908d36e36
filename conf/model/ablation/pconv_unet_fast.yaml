# A fast PartialConv U-Net candidate (see docs/models.md): 4 levels (400 x 400 needs no
# padding), narrow widths, the paper's 5 then 3 encoder kernels, a 1x1 last layer at the full
# grid. 63k parameters, 0.52 GFLOP at 400 x 400.
defaults:
  - /model/pconv_unet@_here_
  - _self_

pconv_unet:
  depth: 4
  widths: [8, 16, 32, 64]
  kernels: [5, 3]
  final_kernel: 1
