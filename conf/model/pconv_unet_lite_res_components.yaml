# make train's model (the default; docs/results.md): pconv_unet_lite reading the handcrafted
# costmap of the same cloud -- mu, sigma and its five component costs (slope, step, roughness,
# negative, collision: riskcvar.channels.HANDCRAFTED_COMPONENTS) -- beside the ten BEV channels,
# with the residual head that starts at the handcrafted Gaussian (VaR, CVaR) and learns only the
# correction, none where the handcrafted sigma is 0 (the certain, lethal cells). mu does not say
# which limit a cell is near, and the labels redraw those limits. The ablation rows that led here
# are under model/ablation/.
defaults:
  - pconv_unet_lite
  - _self_

handcrafted_inputs: true
handcrafted_components: true
head: cvar_residual_certain
