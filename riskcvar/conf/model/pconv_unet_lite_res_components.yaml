# pconv_unet_lite_res_certain reading the handcrafted cost's five component costs too (slope,
# step, roughness, negative, collision: riskcvar.channels.HANDCRAFTED_COMPONENTS): mu does not
# say which limit a cell is near, and the labels redraw those limits.
defaults:
  - pconv_unet_lite_res_certain
  - _self_

handcrafted_components: true
