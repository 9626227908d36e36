# @package _global_
# `make sweep`: every leave-one-environment-out holdout, two jobs at a time (joblib), of the
# residual head (the handcrafted Gaussian corrected, kept where it is certain) with the unbiased
# CVaR fit: the model family that stays calibrated where it has never been (README "Calibrated
# where it has never been"; `make train`'s ten-channel model misses there: SO, TB).
# riskcvar-train -m experiment=sweep_ood ; riskcvar-report logs/sweeps/ood
defaults:
  - override /hydra/launcher: joblib
  - override /model: ablation/pconv_unet_lite_res_certain
  - override /loss: cvar_mean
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
