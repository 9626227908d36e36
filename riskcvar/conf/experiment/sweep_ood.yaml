# @package _global_
# `make sweep`: every leave-one-environment-out holdout, two jobs at a time (joblib).
# python -m riskcvar.train -m experiment=sweep_ood ; python -m riskcvar.report logs/sweeps/ood
defaults:
  - override /hydra/launcher: joblib
threads: 1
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
