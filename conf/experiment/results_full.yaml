# @package _global_
# `make results`, second part: three seeds of make train-full's recipe (experiment=most_accurate:
# data=medium), two jobs at a time. riskcvar-train -m experiment=results_full
defaults:
  - most_accurate
  - override /hydra/launcher: joblib
  - _self_
hydra:
  sweep:
    dir: ${paths.log_dir}/results/medium
    subdir: ${hydra.job.num}_${run_name}_s${seed}
  sweeper:
    params:
      seed: 0,1,2
  launcher:
    n_jobs: 2
