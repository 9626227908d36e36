# @package _global_
# The Gaussian NLL baseline (Kendall & Gal 2017): mu and log-variance, Gaussian VaR/CVaR.
loss:
  _target_: riskcvar.losses.GaussianNLLLoss
  log_var_min: -12.0
  log_var_max: 4.0
model:
  head: gaussian
