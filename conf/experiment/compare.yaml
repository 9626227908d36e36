# @package _global_
# `make compare`: the CVaR model against the L1 and Gaussian NLL baselines on one split
# (the handcrafted baseline is in every run). Two jobs at a time (joblib).
# riskcvar-train -m experiment=compare ; riskcvar-report logs/sweeps/compare
defaults:
  - override /hydra/launcher: joblib
threads: 1
trainer:
  max_epochs: 20     # two jobs share the two cores: shorter runs
hydra:
  sweep:
    dir: ${paths.log_dir}/sweeps/compare
    subdir: ${hydra.job.num}_${run_name}
  sweeper:
    params:
      loss: cvar,l1,gaussian_nll
  launcher:
    n_jobs: 2
