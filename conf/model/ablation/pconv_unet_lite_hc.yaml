# The default U-Net reading the handcrafted costmap's mu and sigma beside the ten BEV features:
# it learns the label distribution around the physics-based cost (the handcrafted costmap must
# run first, so its latency adds to the network's).
defaults:
  - /model/pconv_unet_lite@_here_
  - _self_

handcrafted_inputs: true
