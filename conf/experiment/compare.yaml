# @package _global_
# `make compare`: make train's network and inputs trained with the CVaR loss, the L1 loss and the
# Gaussian NLL (each loss sets its head), as the paper compares them, on the random split (the
# handcrafted baseline is in every run). Two jobs at a time (joblib).
# riskcvar-train -m experiment=compare ; riskcvar-report logs/sweeps/compare
defaults:
  - override /hydra/launcher: joblib
trainer:
  max_epochs: 20     # two jobs share the two cores: shorter runs
hydra:
  sweep:
    dir: ${paths.log_dir}/sweeps/compare
    subdir: ${hydra.job.num}_${run_name}
  sweeper:
    params:
      loss: cvar_mean,l1,gaussian_nll
  launcher:
    n_jobs: 2
