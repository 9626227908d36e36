# pconv_unet_lite_res whose correction is zero where the handcrafted sigma is 0 (the certain,
# lethal cells): there the pair is the handcrafted one exactly (riskcvar.models.heads).
defaults:
  - /model/ablation/pconv_unet_lite_res@_here_
  - _self_

head: cvar_residual_certain
