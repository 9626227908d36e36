# @package _global_
# The paper's ID experiment: all six environments, random 90:5:5 split, the CVaR model.
# riskcvar-train experiment=paper_id   (longer than the default `make train`)
defaults:
  - override /model: pconv_unet_lite   # the paper's inputs: the ten BEV channels alone
  - override /loss: cvar
data:
  holdout: null
trainer:
  max_epochs: 60
run_name: paper_id
