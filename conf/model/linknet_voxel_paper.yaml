# The full VGG19 LinkNet, as in the paper (ImageNet-pretrained there) -- for GPUs.
# ImageNet weights: set linknet_voxel.pretrained to a local torchvision state dict:
# vgg19_bn-c79401a0.pth with batch_norm: true (the default; it also trains from scratch), or
# vgg19-dcbb9e9d.pth with batch_norm: false. Nothing is downloaded.
defaults:
  - linknet_voxel
  - _self_

linknet_voxel:
  width_mult: 1.0
  refine_channels: 64
  refine_kernel: 3
