# The paper's dataset sizes (Table datasets) and grid: 400 x 400 cells of 0.1 m, K = 8.
defaults:
  - small
  - _self_

root: data/paper
grid:
  size: 400
  resolution: 0.1
environments: {SA: 1585, SO: 2883, LM: 942, LC: 331, TA: 852, TB: 1148}
samples_per_world: 200
