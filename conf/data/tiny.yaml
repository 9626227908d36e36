# For tests: a handful of samples per environment on a 32 x 32 grid of 0.25 m, K = 4.
defaults:
  - small
  - _self_

root: data/tiny
name: tiny
grid:
  size: 32
environments: {SA: 2, SO: 2, LM: 2, LC: 2, TA: 2, TB: 2}
samples_per_world: 2
label_draws: 4
heldout_worlds:
  worlds: 1
  samples_per_world: 1
  label_draws: 6
workers: 1
sim:
  history_s: 1.0   # seconds of scans per sample
  lidar:
    n_columns: 900  # half the VLP-16's columns: faster, still 16 beams
  cameras:
    enabled: false
labels:
  truth_subsamples: 2
