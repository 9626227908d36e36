# @package _global_
# The paper's OOD experiment: train on five environments, test on the held-out limestone cave.
defaults:
  - paper_id
  - _self_
data:
  holdout: LC
run_name: paper_ood_lc
