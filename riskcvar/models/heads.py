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

from riskcvar.risk import LOG_VAR_RANGE, gaussian_cvar, gaussian_var


class Head(nn.Module):
    """Base class; subclasses set ``n_outputs``, ``keys`` and implement ``forward``/``var_cvar``."""

    n_outputs: int = 0
    keys: tuple[str, ...] = ()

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


def project(
    var: Tensor, cvar: Tensor, support: tuple[float, float] | None
) -> tuple[Tensor, Tensor]:
    """VaR and CVaR clamped onto the cost support ``(low, high)`` (``None``: unchanged).
    Costs lie in it, so the projection can only bring a prediction closer to any of them."""
    if support is None:
        return var, cvar
    return var.clamp(*support), cvar.clamp(*support)


HEADS: dict[str, type[Head]] = {"cvar": CVaRHead, "point": PointHead, "gaussian": GaussianHead}


def build_head(name: str) -> Head:
    """The head registered under ``name`` (``cvar`` | ``point`` | ``gaussian``)."""
    if name not in HEADS:
        raise ValueError(f"unknown head {name!r}; expected one of {sorted(HEADS)}")
    return HEADS[name]()
