# @package _global_
# The L1 baseline: one prediction, VaR = CVaR = prediction for every alpha.
loss:
  _target_: riskcvar.losses.L1Loss
model:
  head: point
