# pconv_unet_lite_hc with a residual head: its output starts at the handcrafted Gaussian VaR /
# CVaR pair at the asked alpha (the last layer starts at zero) and learns only the correction.
defaults:
  - /model/ablation/pconv_unet_lite_hc@_here_
  - _self_

head: cvar_residual
