# @package _global_
# The L1 baseline: one prediction, VaR = CVaR = prediction for every alpha.
defaults:
  - /loss/L1Loss@loss
  - _self_
model:
  head: point
