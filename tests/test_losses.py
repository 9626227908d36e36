"""Losses: hand-computed values, Huber continuity, minimisers, bad input."""

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from riskcvar.losses import (
    CVaRLoss,
    EmpiricalRiskLoss,
    GaussianNLLLoss,
    L1Loss,
    cvar_residual_loss,
    gaussian_nll_loss,
    huber_quantile_loss,
    huber_weighted_error,
    l1_loss,
    monotonicity_penalty,
    pinball_loss,
)

T = torch.tensor


def test_pinball_hand_values():
    r, v = T([1.0, 0.0]), T([0.5, 0.5])
    assert pinball_loss(r, v, 0.9).item() == pytest.approx((0.45 + 0.05) / 2)
    assert pinball_loss(r, v, T([0.9, 0.2])).item() == pytest.approx((0.45 + 0.4) / 2)


def test_mask_averages_over_known_pixels_only():
    r, v = T([1.0, 0.0, float("nan")]), T([0.5, 0.5, 0.5])
    mask = T([1.0, 1.0, 0.0])
    assert pinball_loss(r, v, 0.9, mask).item() == pytest.approx(0.25)
    v.requires_grad_(True)
    huber_quantile_loss(r, v, 0.9, mask).backward()
    assert torch.isfinite(v.grad).all() and v.grad[2] == 0
    assert pinball_loss(r, v, 0.5, torch.zeros(3)).item() == 0.0  # nothing known: 0, no NaN


@pytest.mark.parametrize("alpha", [0.05, 0.3, 0.5, 0.9, 0.99])
@pytest.mark.parametrize("h", [1e-3, 0.1, 1.0])
def test_huber_continuous_at_knots_with_value_h(alpha, h):
    knots = T([-h / (1 - alpha), h / alpha], dtype=torch.float64)
    eps = 1e-9
    a = T(alpha, dtype=torch.float64)
    at = huber_weighted_error(knots, a, h)
    left = huber_weighted_error(knots - eps, a, h)
    right = huber_weighted_error(knots + eps, a, h)
    np.testing.assert_allclose(at.numpy(), [h, h], rtol=1e-12)
    np.testing.assert_allclose(left.numpy(), at.numpy(), atol=1e-8)
    np.testing.assert_allclose(right.numpy(), at.numpy(), atol=1e-8)


def test_huber_paper_cases():
    h, a = 0.1, 0.25
    e = T([-1.0, -0.05, 0.0, 0.2, 2.0], dtype=torch.float64)
    expected = [
        (1 - a) * 1.0,  # e <= -h/(1-a)
        ((1 - a) * 0.05) ** 2 / (2 * h) + h / 2,  # -h/(1-a) < e <= 0
        h / 2,
        (a * 0.2) ** 2 / (2 * h) + h / 2,  # 0 < e <= h/a = 0.4
        a * 2.0,  # e > h/a
    ]
    np.testing.assert_allclose(huber_weighted_error(e, T(a), h).numpy(), expected, rtol=1e-12)
    with pytest.raises(ValueError, match="h must"):
        huber_quantile_loss(e, e, 0.5, h=0.0)


def _argmin_over(samples, loss_at):
    values = torch.stack([loss_at(c) for c in samples])
    return samples[int(torch.argmin(values))]


@settings(max_examples=25, deadline=None)
@given(alpha=st.floats(0.02, 0.98), k=st.integers(5, 60), seed=st.integers(0, 10_000))
def test_pinball_minimiser_is_the_empirical_quantile(alpha, k, seed):
    x = torch.from_numpy(np.random.default_rng(seed).normal(size=k))
    if abs(alpha * k - round(alpha * k)) < 1e-6:
        return  # alpha*K integral: a whole interval of minimisers
    best = _argmin_over(x, lambda c: pinball_loss(x, c.expand(k), alpha))
    assert best.item() == np.quantile(x.numpy(), alpha, method="inverted_cdf")


def test_cvar_residual_hand_values():
    r = T([1.0, 0.2, 0.6])
    v = T([0.5, 0.5, 0.5])
    c = T([0.3, 0.3, 0.3])
    # l1: tail pixels are r >= v: |0.3 - 0.5| and |0.3 - 0.1|, averaged over 3 known pixels
    assert cvar_residual_loss(r, v, c, 0.5, fit="l1").item() == pytest.approx(0.4 / 3)
    # mean: ((1-a) c - (r-v)_+)^2 / (1-a) = (0.15-0.5)^2, (0.15)^2, (0.15-0.1)^2 over 0.5
    expected = (0.35**2 + 0.15**2 + 0.05**2) / 0.5 / 3
    assert cvar_residual_loss(r, v, c, 0.5, fit="mean").item() == pytest.approx(expected)
    with pytest.raises(ValueError, match="unknown CVaR fit"):
        cvar_residual_loss(r, v, c, 0.5, fit="l2")


def test_cvar_fits_minimisers_on_exponential_tail():
    # Exp(1) at a = 0.9: true CVaR - VaR = 1 (memoryless); the L1 fit gives the median ln 2.
    x = torch.from_numpy(np.random.default_rng(0).exponential(size=200_000))
    var = torch.full_like(x, float(np.log(10)))
    grid = torch.linspace(0.3, 1.5, 121, dtype=torch.float64)
    for fit, expected in (("l1", np.log(2)), ("mean", 1.0)):

        def loss_at(c, fit=fit):
            return cvar_residual_loss(x, var, c.expand_as(x), 0.9, None, fit)

        best = _argmin_over(grid, loss_at)
        assert best.item() == pytest.approx(expected, abs=0.03)


def test_cvar_residual_does_not_train_var():
    r, v = T([1.0, 0.9]), T([0.5, 0.5], requires_grad=True)
    c = T([0.1, 0.1], requires_grad=True)
    cvar_residual_loss(r, v, c, 0.5).backward()
    assert v.grad is None and (c.grad != 0).all()


def test_monotonicity_penalty():
    out = torch.zeros(4)
    assert monotonicity_penalty(out, out + 0.1, 0.1).item() == 0.0  # increasing: free
    got = monotonicity_penalty(out, out - 0.1, 0.1).item()  # d = -1
    assert got == pytest.approx(np.exp(-1.0) + 1.0 - 1.0)


def test_combined_loss_weights():
    torch.manual_seed(0)
    r, var, exc = torch.rand(2, 1, 5, 5), torch.rand(2, 1, 5, 5), torch.rand(2, 1, 5, 5)
    alpha = torch.rand(2, 1, 5, 5)
    mask = (torch.rand(2, 1, 5, 5) > 0.3).float()
    loss = CVaRLoss()
    shifted = {"var": var - 0.01, "cvar_excess": exc}
    out = loss({"var": var, "cvar_excess": exc}, r, alpha, mask, lambda d: shifted)
    expected = (
        10 * huber_quantile_loss(r, var, alpha, mask, 1e-3)
        + cvar_residual_loss(r, var, exc, alpha, mask, "l1")
        + 1e-4 * out["monotonic"]
    )
    assert out["loss"].item() == pytest.approx(expected.item(), rel=1e-6)
    assert out["monotonic"].item() > 0
    assert "monotonic" not in loss({"var": var, "cvar_excess": exc}, r, alpha, mask)


def test_baseline_losses():
    r = T([1.0, 0.0])
    assert l1_loss(r, T([0.5, 0.5])).item() == pytest.approx(0.5)
    assert L1Loss()({"pred": T([1.0, 0.0])}, r, T(0.5))["loss"].item() == 0.0
    # r=1, mu=0, s=0: 0.5; r=0, mu=0, s=log 4: 0.5 log 4
    got = gaussian_nll_loss(r, T([0.0, 0.0]), T([0.0, float(np.log(4))])).item()
    assert got == pytest.approx((0.5 + 0.5 * np.log(4)) / 2)
    # clamping keeps a collapsed variance finite
    s = T([-100.0, -100.0], requires_grad=True)
    out = GaussianNLLLoss()({"mu": T([0.9, 0.1]), "log_var": s}, r, T(0.5))["loss"]
    assert torch.isfinite(out)


def test_bad_input_messages():
    r = torch.zeros(2, 3)
    with pytest.raises(ValueError, match=r"alpha must lie in \[0, 1\]"):
        pinball_loss(r, r, 1.2)
    with pytest.raises(ValueError, match="do not broadcast"):
        pinball_loss(r, torch.zeros(4), 0.5)
    with pytest.raises(ValueError, match="larger than the label"):
        pinball_loss(torch.zeros(3), torch.zeros(2, 3), 0.5)
    bad = T([[0.0, float("nan"), 0.0], [0.0, 0.0, 0.0]])
    with pytest.raises(ValueError, match="1 NaN"):
        huber_quantile_loss(bad, r, 0.5, torch.ones(2, 3))
    assert torch.isfinite(huber_quantile_loss(bad, r, 0.5, (~torch.isnan(bad)).float()))


def test_several_label_draws_per_step_average_the_per_draw_losses():
    """The module's ``draws_per_step``: labels (B, n, H, W) against maps (B, 1, H, W); the loss
    is the mean of the n one-draw losses, and the monotonicity term reads the maps' mask."""
    from types import SimpleNamespace

    from riskcvar.training.module import CostmapModule

    g = torch.Generator().manual_seed(0)
    labels = torch.rand(2, 5, 6, 6, generator=g)
    labels[0, 3, 0, 0] = float("nan")  # one draw saw nothing in one cell
    picker = SimpleNamespace(draws_per_step=3, loss_fn=CVaRLoss())
    picked = CostmapModule._pick_draw(picker, {"labels": labels}, g)["label"]
    assert picked.shape == (2, 3, 6, 6)
    for b in range(2):  # distinct draws of that sample
        rows = {tuple(labels[b, k].nan_to_num(-1).flatten().tolist()) for k in range(5)}
        got = {tuple(picked[b, j].nan_to_num(-1).flatten().tolist()) for j in range(3)}
        assert len(got) == 3 and got <= rows
    nine = SimpleNamespace(draws_per_step=9, loss_fn=CVaRLoss())
    every = CostmapModule._pick_draw(nine, {"labels": labels}, g)
    assert every["label"].shape == (2, 5, 6, 6)
    out = {"var": torch.rand(2, 1, 6, 6, generator=g), "cvar_excess": torch.rand(2, 1, 6, 6)}
    alpha = torch.rand(2, 1, 6, 6, generator=g)
    r = torch.rand(2, 3, 6, 6, generator=g)
    mask = torch.ones(2, 3, 6, 6)
    loss = CVaRLoss(fit="mean")
    joint = loss(out, r, alpha, mask, lambda d: out)
    single = [loss(out, r[:, j : j + 1], alpha, mask[:, :1], lambda d: out) for j in range(3)]
    for key in ("var", "cvar", "loss"):
        torch.testing.assert_close(joint[key], sum(s[key] for s in single) / 3)


def test_empirical_risk_loss_fits_the_median_of_the_per_world_risk():
    """Three worlds the input cannot tell apart, 32 draws each: the L1 fit to each sample's own
    empirical VaR is lowest at the median of the three per-world VaRs, while the quantile loss on
    the pooled draws is lowest at the pooled quantile, far below it at alpha 0.1."""
    from riskcvar.risk import empirical_cvar, empirical_var

    g = torch.Generator().manual_seed(0)
    centres = torch.tensor([-1.0, 0.0, 1.0])
    draws = centres[:, None] + 0.1 * torch.randn(3, 32, generator=g)  # (worlds, K)
    r = draws[:, :, None, None]  # (B = 3, K, 1, 1)
    alpha = torch.full((3, 1, 1, 1), 0.1)
    per_world = empirical_var(draws, 0.1, axis=1)
    grid = torch.linspace(-1.5, 1.0, 501)
    loss = EmpiricalRiskLoss(lambda_c=0.0, lambda_m=0.0)
    fit = [loss({"var": v.expand(3, 1, 1, 1), "cvar_excess": torch.zeros(3, 1, 1, 1)}, r, alpha)
           for v in grid]  # fmt: skip
    best = grid[int(torch.stack([f["loss"] for f in fit]).argmin())]
    assert abs(best - per_world.median()) < 0.01
    pooled = [pinball_loss(draws.flatten(), v, 0.1) for v in grid]
    assert grid[int(torch.stack(pooled).argmin())] < per_world.median() - 0.5
    # the CVaR term: L1 to the per-world empirical CVaR with VaR held where it is
    var = torch.zeros(3, 1, 1, 1, requires_grad=True)
    excess = torch.zeros(3, 1, 1, 1, requires_grad=True)
    terms = EmpiricalRiskLoss(lambda_m=0.0)({"var": var, "cvar_excess": excess}, r, alpha)
    target = empirical_cvar(draws, 0.1, axis=1)
    assert terms["cvar"].item() == pytest.approx(target.abs().mean().item(), rel=1e-6)
    terms["cvar"].backward()
    assert var.grad is None or float(var.grad.abs().sum()) == 0.0


def test_empirical_risk_loss_leaves_out_cells_unknown_in_any_draw_and_needs_draws():
    g = torch.Generator().manual_seed(1)
    r = torch.rand(1, 4, 2, 2, generator=g)
    out = {"var": torch.zeros(1, 1, 2, 2), "cvar_excess": torch.zeros(1, 1, 2, 2)}
    alpha = torch.full((1, 1, 2, 2), 0.5)
    loss = EmpiricalRiskLoss(lambda_c=0.0, lambda_m=0.0)
    whole = loss(out, r, alpha)["var"]
    r2 = r.clone()
    r2[0, 2, 1, 1] = float("nan")  # one draw did not see one cell
    mask = torch.isfinite(r2).float()
    got = loss(out, r2, alpha, mask)["var"]
    from riskcvar.risk import empirical_var

    target = empirical_var(r[0], 0.5, axis=0)  # (2, 2)
    keep = torch.tensor([[True, True], [True, False]])
    assert got.item() == pytest.approx(target[keep].abs().mean().item(), rel=1e-6)
    assert got.item() != pytest.approx(whole.item())
    with pytest.raises(ValueError, match=">= 2 label draws"):
        loss(out, r[:, :1], alpha)
    with pytest.raises(ValueError, match="delta"):
        EmpiricalRiskLoss(delta=0.0)


def test_the_module_hands_the_empirical_risk_loss_every_draw():
    from types import SimpleNamespace

    from riskcvar.training.module import CostmapModule

    labels = torch.rand(2, 5, 3, 3)
    picker = SimpleNamespace(draws_per_step=1, loss_fn=EmpiricalRiskLoss())
    picked = CostmapModule._pick_draw(picker, {"labels": labels}, torch.Generator())["label"]
    assert torch.equal(picked, labels)
