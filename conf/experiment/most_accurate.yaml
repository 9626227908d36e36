# @package _global_
# The most accurate recipe of the README's ablation (not the fast one: it reads the handcrafted
# costmap, so it pays its time): data=medium, the residual head that keeps the certain cells and
# reads the five component costs, the unbiased CVaR fit, one torch thread (faster than two on a
# 2-core machine, measured).
# riskcvar-train experiment=most_accurate   (`make train-full`)
defaults:
  - override /data: medium
  - override /model: pconv_unet_lite_res_components
  - override /loss: cvar_mean
threads: 1
run_name: most_accurate
