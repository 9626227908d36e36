# The paper-sized PartialConv U-Net (Liu et al. 2018's widths and kernels, 8 levels) for GPUs.
defaults:
  - pconv_unet
  - _self_

pconv_unet:
  depth: 8                        # 400 x 400 is padded to 512 x 512
  widths: [64, 128, 256, 512]     # then 512 on every deeper level
