# The paper's combined loss: lambda_V * Huber quantile + lambda_C * CVaR residual + lambda_m *
# monotonicity; riskcvar.losses.CVaRLoss's defaults (lambda_v 10, lambda_c 1, lambda_m 1e-4,
# h 1e-3, the paper's l1 fit of the tail excess; `mean` is the unbiased fit).
defaults:
  - /loss/CVaRLoss@_here_
  - _self_
