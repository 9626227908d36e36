# @package _global_
# `make train-full`: make train's recipe (the component-cost residual head, loss=cvar_mean, one
# torch thread) on data=medium, 4x the samples of 96 worlds: the most accurate recipe.
# riskcvar-train experiment=most_accurate
defaults:
  - override /data: medium
run_name: most_accurate
