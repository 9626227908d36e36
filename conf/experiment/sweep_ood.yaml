# @package _global_
# `make sweep`: every leave-one-environment-out holdout of make train's model and loss, two jobs
# at a time (joblib, one torch thread each).
# riskcvar-train -m experiment=sweep_ood ; riskcvar-report logs/sweeps/ood
defaults:
  - override /hydra/launcher: joblib
trainer:
  max_epochs: 20     # two jobs share the two cores: shorter runs
hydra:
  sweep:
    dir: ${paths.log_dir}/sweeps/ood
    subdir: ${hydra.job.num}_${run_name}
  sweeper:
    params:
      data.holdout: SA,SO,LM,LC,TA,TB
  launcher:
    n_jobs: 2
