# The paper's combined loss: lambda_V * Huber quantile + lambda_C * CVaR residual + lambda_m * monotonicity.
_target_: riskcvar.losses.CVaRLoss
lambda_v: 10.0
lambda_c: 1.0
lambda_m: 1.0e-4
h: 1.0e-3
fit: l1        # the paper's (median of the tail excess); `mean` is the unbiased fit
delta: 0.05    # alpha shift of the monotonicity forward difference
