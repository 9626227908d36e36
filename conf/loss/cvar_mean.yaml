# The combined loss with the unbiased (Rockafellar-Uryasev) CVaR residual fit.
defaults:
  - cvar
  - _self_
fit: mean
