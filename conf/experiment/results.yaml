# @package _global_
# `make results`: three seeds of make train's recipe and of the same network and inputs trained
# with the L1 loss and with the Gaussian NLL, two jobs at a time (joblib, one torch thread each);
# `riskcvar-report logs/results` then writes the headline table (mean and spread over seeds).
# riskcvar-train -m experiment=results
defaults:
  - override /hydra/launcher: joblib
hydra:
  sweep:
    dir: ${paths.log_dir}/results/small
    subdir: ${hydra.job.num}_${run_name}_s${seed}
  sweeper:
    params:
      seed: 0,1,2
      loss: cvar_mean,l1,gaussian_nll
  launcher:
    n_jobs: 2
