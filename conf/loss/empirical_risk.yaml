# L1 fit of VaR and CVaR to each sample's per-cell empirical VaR / CVaR of all its K label
# draws (riskcvar.losses.EmpiricalRiskLoss's defaults: lambda_v 1, lambda_c 1, lambda_m 1e-4):
# the per-world risk the oracle error judges, where the quantile loss on single draws fits the
# risk of every world the input is consistent with.
defaults:
  - /loss/EmpiricalRiskLoss@_here_
  - _self_
