"""The residual head: it starts at the handcrafted Gaussian pair, learns a correction, keeps
CVaR >= VaR, and exports to ONNX."""

import numpy as np
import pytest
import torch

from riskcvar.channels import N_FEATURES
from riskcvar.conf_schemas import compose_yaml
from riskcvar.config import CONF_DIR, to_dataclass
from riskcvar.losses import CVaRLoss
from riskcvar.models import ModelConfig, build_model
from riskcvar.models.onnx import export_onnx, onnx_parity
from riskcvar.risk import handcrafted_var_cvar
from tests.helpers.tiny_models import inputs, tiny

SUPPORT = (0.0, 1.0)


def _residual(**kw):
    return tiny(head="cvar_residual", support=SUPPORT, handcrafted_inputs=True, **kw)


def _hc_inputs(b=2, h=37, w=48, seed=0):
    """BEV features with a handcrafted mu in [0, 1] (some cells at the atoms 0 and 1) and
    sigma in [0, 0.3] (some 0) appended, 0 in the holes."""
    f, m, a, _ = inputs(b, h, w, seed=seed)
    g = torch.Generator().manual_seed(seed + 1)
    mu = torch.rand(b, 1, h, w, generator=g).mul(1.4).sub(0.2).clamp(0, 1)
    sigma = torch.rand(b, 1, h, w, generator=g).mul(0.4).sub(0.1).clamp(min=0)
    return torch.cat([f, mu * m, sigma * m], dim=1), m, a


@pytest.mark.parametrize("alpha", [None, 0.05, 0.1, 0.5, 0.9, 0.95])
def test_at_init_it_reproduces_the_handcrafted_pair(alpha):
    model = _residual().eval()
    f, m, a = _hc_inputs()
    if alpha is not None:  # None: the random per-cell alpha image of training
        a = torch.full_like(a, alpha)
    with torch.no_grad():
        var, cvar = model.var_cvar(f, m, a)
    want_var, want_cvar = handcrafted_var_cvar(f[:, N_FEATURES : N_FEATURES + 1],
                                               f[:, N_FEATURES + 1 :], a, SUPPORT)  # fmt: skip
    known = m > 0.5
    # exact up to the excess floor (1e-6) and float32 rounding of the softplus round trip
    torch.testing.assert_close(var[known], want_var[known], atol=1e-6, rtol=0)
    torch.testing.assert_close(cvar[known], want_cvar[known], atol=2e-6, rtol=0)
    assert (cvar >= var).all() and torch.isfinite(cvar).all()


def test_training_moves_it_from_the_prior_and_keeps_cvar_above_var():
    model = _residual().train()
    f, m, a = _hc_inputs(seed=3)
    r = torch.rand(2, 1, *f.shape[-2:])
    opt = torch.optim.Adam(model.parameters(), lr=0.05)
    loss_fn = CVaRLoss()
    grads = []
    for _ in range(3):
        opt.zero_grad()
        shifted = lambda d: model(f, m, (a + d).clamp(max=1.0))  # noqa: E731
        loss_fn(model(f, m, a), r, a, m, shifted)["loss"].backward()
        grads.append({n: float(p.grad.abs().sum()) for n, p in model.named_parameters()})
        opt.step()
    last = model.backbone.decoder[-1].pconv
    assert grads[0][next(n for n, p in model.named_parameters() if p is last.weight)] > 0
    # once the last layer has left 0, the gradient reaches every layer
    assert all(v > 0 for v in grads[-1].values()), [n for n, v in grads[-1].items() if v == 0]
    model.eval()
    with torch.no_grad():
        var, cvar = model.var_cvar(f, m, a)
    want_var, _ = handcrafted_var_cvar(f[:, N_FEATURES : N_FEATURES + 1],
                                       f[:, N_FEATURES + 1 :], a, SUPPORT)  # fmt: skip
    assert (var - want_var)[m > 0.5].abs().max() > 1e-3
    assert (cvar >= var).all()


def test_it_needs_the_handcrafted_inputs():
    with pytest.raises(ValueError, match="handcrafted_inputs"):
        tiny(head="cvar_residual", support=SUPPORT)


def test_onnx_parity(tmp_path):
    """Phi^-1 has no ONNX operator: the graph computes it from elementary ones."""
    model = _residual().eval()
    with torch.no_grad():  # a trained-like correction, not the zero-initialised one
        for p in model.backbone.decoder[-1].pconv.parameters():
            p.normal_(0, 0.1)
    f, m, a = _hc_inputs()
    path = export_onnx(model, tmp_path / "res.onnx", (f, m, a))
    assert onnx_parity(model, path, (f, m, a)) < 1e-4
    f2, m2, a2 = _hc_inputs(b=3, seed=5)
    assert onnx_parity(model, path, (f2, m2, torch.full_like(a2, 0.999))) < 1e-4


def test_the_config_composes():
    path = CONF_DIR / "model" / "ablation" / "pconv_unet_lite_res.yaml"
    cfg = to_dataclass(ModelConfig, compose_yaml(path))
    assert cfg.head == "cvar_residual" and cfg.handcrafted_inputs and list(cfg.support) == [0, 1]
    model = build_model(cfg).eval()
    f, m, a = _hc_inputs(1, 40, 40)
    with torch.no_grad():
        var, _ = model.var_cvar(f, m, a)
    want, _ = handcrafted_var_cvar(f[:, N_FEATURES : N_FEATURES + 1], f[:, N_FEATURES + 1 :], a,
                                   SUPPORT, cfg.atom_snap)  # fmt: skip
    assert cfg.atom_snap == 0.06
    assert np.allclose(var.numpy()[m.numpy() > 0.5], want.numpy()[m.numpy() > 0.5], atol=1e-6)


def test_the_certain_head_keeps_the_pair_where_sigma_is_zero():
    """``cvar_residual_certain``: with a trained-like (non-zero) correction, cells whose
    handcrafted sigma is 0 get the handcrafted (mu, mu) exactly; the others are corrected, and
    the plain residual head corrects both."""
    certain = tiny(head="cvar_residual_certain", support=SUPPORT, handcrafted_inputs=True)
    plain = _residual()
    with torch.no_grad():
        for p in certain.parameters():
            p.add_(0.05 * torch.randn_like(p))
    plain.load_state_dict(certain.state_dict())  # the same weights: the heads have none
    f, m, a = _hc_inputs(seed=5)
    mu, sigma = f[:, N_FEATURES : N_FEATURES + 1], f[:, N_FEATURES + 1 :]
    with torch.no_grad():
        var, cvar = certain.eval().var_cvar(f, m, a)
        pvar, _ = plain.eval().var_cvar(f, m, a)
    sure, unsure = (m > 0.5) & (sigma == 0), (m > 0.5) & (sigma > 0)
    assert sure.sum() > 20 and unsure.sum() > 20
    torch.testing.assert_close(var[sure], mu[sure], atol=1e-6, rtol=0)
    torch.testing.assert_close(cvar[sure], mu[sure], atol=2e-6, rtol=0)
    assert (pvar[sure] - mu[sure]).abs().max() > 1e-3  # the plain head moves them
    torch.testing.assert_close(var[unsure], pvar[unsure])
    want, _ = handcrafted_var_cvar(mu, sigma, a, SUPPORT)
    assert (var[unsure] - want[unsure]).abs().max() > 1e-3
