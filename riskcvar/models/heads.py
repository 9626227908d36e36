"""Heads: from a backbone's raw channels to the named maps the losses read, and to VaR / CVaR.

Every head has the same interface, so training, evaluation and export need not know which
one they hold:

* ``n_outputs`` -- how many raw channels the backbone must produce;
* ``head(raw) -> dict`` of named (B, 1, H, W) maps, exactly the keys of the matching loss in
  ``riskcvar.losses``;
* ``head.var_cvar(out, alpha) -> (var, cvar)`` for an alpha image that broadcasts to the maps.
  For the ``cvar`` head the maps must come from a forward pass at that same alpha (the network
  is conditioned on it); the baselines read alpha only here.

Heads:

* ``cvar`` -- the paper's: ``var`` and ``cvar_excess = softplus(raw) >= 0``; CVaR is
  ``var + cvar_excess`` (``CVaRLoss``).
* ``cvar_residual`` -- the ``cvar`` head's maps, started at the handcrafted Gaussian pair at
  the asked alpha (``riskcvar.risk.handcrafted_var_cvar`` of the handcrafted mu and sigma the
  model reads, projected onto the support) plus a learned correction; the backbone's last
  layer starts at zero, so training starts from the baseline's errors (``ResidualCVaRHead``).
* ``cvar_residual_certain`` -- ``cvar_residual`` that keeps the handcrafted pair exactly where
  the handcrafted sigma is 0 (``CertainResidualCVaRHead``).
* ``point`` -- the L1 baseline: one prediction, VaR = CVaR = ``pred`` for every alpha
  (``L1Loss``).
* ``gaussian`` -- the Gaussian NLL baseline: ``mu`` and ``log_var``; VaR and CVaR by the
  Gaussian forms of ``riskcvar.risk`` with ``sigma = exp(log_var / 2)``, ``log_var`` clamped to
  ``riskcvar.risk.LOG_VAR_RANGE``, the loss's range too.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from riskcvar.risk import LOG_VAR_RANGE, gaussian_cvar, gaussian_var, handcrafted_var_cvar


class Head(nn.Module):
    """Base class; subclasses set ``n_outputs``, ``keys`` and implement ``forward``/``var_cvar``."""

    n_outputs: int = 0
    keys: tuple[str, ...] = ()
    #: the head adds the backbone's output to a prior: ``forward(raw, prior)`` with the
    #: handcrafted (mu, sigma, alpha), and the backbone's last layer starts at zero
    residual: bool = False

    def forward(self, raw: Tensor) -> dict[str, Tensor]:
        raise NotImplementedError

    def var_cvar(self, out: dict[str, Tensor], alpha: Tensor) -> tuple[Tensor, Tensor]:
        raise NotImplementedError

    def _check(self, raw: Tensor) -> None:
        if raw.dim() != 4 or raw.shape[1] != self.n_outputs:
            raise ValueError(
                f"{type(self).__name__} needs (B, {self.n_outputs}, H, W) raw maps, "
                f"got {tuple(raw.shape)}"
            )


def softplus(x: Tensor) -> Tensor:
    """``log(1 + exp(x))``; in ONNX as ``relu(x) + log1p(exp(-|x|))`` (the same function, the
    stable form): onnxruntime's Softplus kernel takes ~5x as long (~1.8 ms at 400 x 400)."""
    if torch.onnx.is_in_onnx_export():
        return torch.relu(x) + torch.log1p(torch.exp(-x.abs()))
    return F.softplus(x)


class CVaRHead(Head):
    """VaR and the CVaR excess ``softplus(raw) >= 0`` (CVaR >= VaR by construction)."""

    n_outputs = 2
    keys = ("var", "cvar_excess")

    def forward(self, raw: Tensor) -> dict[str, Tensor]:
        self._check(raw)
        return {"var": raw[:, :1], "cvar_excess": softplus(raw[:, 1:])}

    def var_cvar(self, out: dict[str, Tensor], alpha: Tensor) -> tuple[Tensor, Tensor]:
        return out["var"], out["var"] + out["cvar_excess"]


class ResidualCVaRHead(Head):
    """The handcrafted Gaussian pair at the asked alpha plus a learned correction.

    With ``(V0, C0)`` the handcrafted baseline's VaR and CVaR of (mu, sigma) at alpha, projected
    onto the support as the baseline is scored, and ``E0 = C0 - V0 >= 0``::

        var = V0 + raw_0
        cvar_excess = s * softplus((isp_s(max(E0, EXCESS_FLOOR)) + raw_1) / s)

    where ``isp_s`` inverts ``s * softplus(x / s)``: at ``raw = 0`` (the zero-initialised last
    layer) the model *is* the baseline (within EXCESS_FLOOR, where the baseline's excess is
    0), so the loss can only move it from the baseline's errors, and CVaR = var + excess >= VaR
    by construction. The scale ``s = EXCESS_SCALE`` keeps the excess as responsive to raw_1
    where the baseline's is ~0 (flat floor, walls clamped at 1) as where it is large: plain
    softplus (s = 1) would need raw_1 ~ 9 to lift an excess of 1e-4 to a cost of 0.01.
    """

    n_outputs = 2
    keys = ("var", "cvar_excess")
    residual = True
    #: the scale of the excess's softplus, about the costs' tail excesses (0.01 .. 0.3)
    EXCESS_SCALE = 0.05
    #: the smallest excess the inverse softplus starts from (its inverse at 0 is -inf)
    EXCESS_FLOOR = 1e-6

    def __init__(self, support: tuple[float, float] | None = None) -> None:
        super().__init__()
        self.support = None if support is None else (float(support[0]), float(support[1]))

    def prior(self, mu: Tensor, sigma: Tensor, alpha: Tensor) -> tuple[Tensor, Tensor]:
        """The handcrafted (VaR, CVaR) the correction starts from."""
        return handcrafted_var_cvar(mu.float(), sigma.float(), alpha.float(), self.support)

    def forward(  # type: ignore[override]
        self, raw: Tensor, prior: tuple[Tensor, Tensor, Tensor]
    ) -> dict[str, Tensor]:
        self._check(raw)
        var0, cvar0 = self.prior(*prior)
        s = self.EXCESS_SCALE
        excess0 = torch.clamp(cvar0 - var0, min=self.EXCESS_FLOOR)
        start = s * torch.log(torch.exp(excess0 / s) - 1.0)  # isp_s(E0); expm1 has no ONNX op
        excess = s * softplus((start + raw[:, 1:]) / s)
        return {"var": var0 + raw[:, :1], "cvar_excess": excess}

    def var_cvar(self, out: dict[str, Tensor], alpha: Tensor) -> tuple[Tensor, Tensor]:
        return out["var"], out["var"] + out["cvar_excess"]


class CertainResidualCVaRHead(ResidualCVaRHead):
    """``ResidualCVaRHead`` with no correction where the handcrafted cost is certain
    (sigma <= ``CERTAIN_SIGMA``): there the pair is the handcrafted (mu, mu).

    Why: those cells are almost all the handcrafted costmap's lethal ones, where every label
    draw is 1 too, so the baseline is exact there; a convolutional correction bleeds across
    the boundary from the uncertain cells next to them, and at low alpha the quantile loss
    barely pushes back (a VaR below a sure label costs alpha per unit); docs/results.md has
    the measurement (``python -m experiments.error_buckets``)."""

    #: the handcrafted sigma at or below which a cell counts as certain
    CERTAIN_SIGMA = 1e-6

    def forward(  # type: ignore[override]
        self, raw: Tensor, prior: tuple[Tensor, Tensor, Tensor]
    ) -> dict[str, Tensor]:
        sigma = prior[1]
        raw = torch.where(sigma <= self.CERTAIN_SIGMA, torch.zeros_like(raw), raw)
        return super().forward(raw, prior)


class PointHead(Head):
    """The L1 baseline's single prediction; it knows nothing of alpha."""

    n_outputs = 1
    keys = ("pred",)

    def forward(self, raw: Tensor) -> dict[str, Tensor]:
        self._check(raw)
        return {"pred": raw}

    def var_cvar(self, out: dict[str, Tensor], alpha: Tensor) -> tuple[Tensor, Tensor]:
        pred = out["pred"]
        return pred, pred


class GaussianHead(Head):
    """Mean and log-variance; VaR / CVaR of N(mu, sigma^2) at any alpha."""

    n_outputs = 2
    keys = ("mu", "log_var")

    def __init__(
        self,
        log_var_min: float = LOG_VAR_RANGE[0],
        log_var_max: float = LOG_VAR_RANGE[1],
    ) -> None:
        super().__init__()
        if log_var_min >= log_var_max:
            raise ValueError(f"gaussian head: log_var_min {log_var_min} >= max {log_var_max}")
        self.log_var_min, self.log_var_max = log_var_min, log_var_max

    def forward(self, raw: Tensor) -> dict[str, Tensor]:
        self._check(raw)
        return {"mu": raw[:, :1], "log_var": raw[:, 1:]}

    def sigma(self, out: dict[str, Tensor]) -> Tensor:
        log_var = torch.clamp(out["log_var"], self.log_var_min, self.log_var_max)
        return torch.exp(0.5 * log_var)

    def var_cvar(self, out: dict[str, Tensor], alpha: Tensor) -> tuple[Tensor, Tensor]:
        mu, sigma = out["mu"].float(), self.sigma(out).float()  # Phi^-1 wants fp32
        alpha = alpha.to(mu.dtype)
        return gaussian_var(mu, sigma, alpha), gaussian_cvar(mu, sigma, alpha)


HEADS: dict[str, type[Head]] = {
    "cvar": CVaRHead,
    "cvar_residual": ResidualCVaRHead,
    "cvar_residual_certain": CertainResidualCVaRHead,
    "point": PointHead,
    "gaussian": GaussianHead,
}


def build_head(name: str, support: tuple[float, float] | None = None) -> Head:
    """The head registered under ``name`` (``cvar`` | ``cvar_residual`` | ``point`` |
    ``gaussian``); ``support``: the model's cost support, which a residual head's prior is
    projected onto."""
    if name not in HEADS:
        raise ValueError(f"unknown head {name!r}; expected one of {sorted(HEADS)}")
    if HEADS[name].residual:
        return HEADS[name](support)
    return HEADS[name]()
