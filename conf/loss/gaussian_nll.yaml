# @package _global_
# The Gaussian NLL baseline (Kendall & Gal 2017): mu and log-variance, Gaussian VaR/CVaR
# (riskcvar.losses.GaussianNLLLoss's defaults: log-variance clamped to [-12, 4]).
defaults:
  - /loss/GaussianNLLLoss@loss
  - _self_
model:
  head: gaussian
