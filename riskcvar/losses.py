"""Training losses of the paper (with its sign error fixed) and of its baselines.

Every loss takes per-pixel label ``r``, predictions, a per-pixel ``alpha`` and a known ``mask``
(anything that broadcasts to the label's shape) and averages over known pixels only, as the
paper does ("the loss is averaged pixel-wise across the known mask regions only"). Labels may
be NaN outside the mask; a NaN under the mask is an error, never silently averaged in.

The loss classes at the bottom share one interface, ``loss(out, r, alpha, mask, out_shift)``,
where ``out`` is the dict of named maps a model head returns (see ``riskcvar.models.heads``),
so the training loop does not need to know which loss it runs.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Literal, get_args

import torch
from torch import Tensor

from riskcvar.risk import LOG_VAR_RANGE, empirical_var_cvar, pinball

CVaRFit = Literal["l1", "mean"]
#: Smallest ``1 - alpha`` used to weight the ``mean`` CVaR fit (see ``cvar_residual_loss``).
MIN_TAIL = 0.01


def _check(
    r: Tensor, preds: tuple[Tensor, ...], alpha: Tensor | float | None, mask: Tensor | None
) -> tuple[Tensor, Tensor | None, Tensor]:
    """Validate inputs; return (label with NaN outside the mask zeroed, alpha, known as float)."""
    shapes = [tuple(r.shape)] + [tuple(p.shape) for p in preds]
    a = None
    if alpha is not None:
        a = torch.as_tensor(alpha, dtype=r.dtype, device=r.device)
        if bool(((a < 0) | (a > 1) | torch.isnan(a)).any()):
            raise ValueError("alpha must lie in [0, 1]")
        shapes.append(tuple(a.shape))
    if mask is None:
        mask = torch.ones_like(r)
    shapes.append(tuple(mask.shape))
    try:
        full = torch.broadcast_shapes(*shapes)
    except RuntimeError:
        msg = f"shapes do not broadcast: label/predictions/alpha/mask {shapes}"
        raise ValueError(msg) from None
    if full != r.shape:
        msg = f"inputs broadcast to {tuple(full)}, larger than the label {tuple(r.shape)}"
        raise ValueError(msg)
    known = (mask > 0.5) if mask.dtype != torch.bool else mask
    known = torch.broadcast_to(known, r.shape)
    n_bad = int((torch.isnan(r) & known).sum())
    if n_bad:
        raise ValueError(f"labels contain {n_bad} NaN value(s) under the known mask")
    r = torch.where(known, r, torch.zeros_like(r))
    return r, a, known.to(r.dtype)


def masked_mean(x: Tensor, known: Tensor) -> Tensor:
    """Mean of ``x`` over known pixels; 0 (with a gradient) when nothing is known."""
    x = torch.where(known > 0, x, torch.zeros_like(x))
    return x.sum() / known.sum().clamp(min=1.0)


def pinball_loss(
    r: Tensor, var: Tensor, alpha: Tensor | float, mask: Tensor | None = None
) -> Tensor:
    """Koenker-Bassett quantile loss: its minimiser over samples of R is VaR_alpha."""
    r, a, known = _check(r, (var,), alpha, mask)
    return masked_mean(pinball(r - var, a), known)


def huber_weighted_error(error: Tensor, alpha: Tensor, h: float) -> Tensor:
    """The paper's modified Huber quantile loss ``l_h(e, alpha)`` elementwise.

    With ``w = (1-a)|e|`` for ``e <= 0`` and ``w = a|e|`` for ``e > 0`` the paper's four cases are
    ``w`` where ``w > h`` and ``w^2 / (2h) + h/2`` where ``w <= h`` (its knots ``e = -h/(1-a)``
    and ``e = h/a`` are exactly ``w = h``): continuous, with value ``h`` at the knots.
    Keep ``h`` far below the label spread, else this becomes an expectile loss.
    """
    w = torch.where(error <= 0, (1.0 - alpha) * (-error), alpha * error)
    return torch.where(w > h, w, w * w / (2.0 * h) + 0.5 * h)


def huber_quantile_loss(
    r: Tensor, var: Tensor, alpha: Tensor | float, mask: Tensor | None = None, h: float = 1e-3
) -> Tensor:
    """Huber-smoothed quantile loss (the paper's eq. for ``l_h``) averaged over known pixels."""
    if h <= 0:
        raise ValueError(f"Huber parameter h must be > 0, got {h}")
    r, a, known = _check(r, (var,), alpha, mask)
    return masked_mean(huber_weighted_error(r - var, a, h), known)


def cvar_residual_loss(
    r: Tensor,
    var: Tensor,
    cvar_excess: Tensor,
    alpha: Tensor | float,
    mask: Tensor | None = None,
    fit: CVaRFit = "l1",
) -> Tensor:
    """Loss for the CVaR residual ``Chat = CVaR - VaR >= 0``, VaR held fixed (detached).

    * ``l1`` (the paper's): ``|Chat - (R - V)| * 1[R >= V]``. Its minimiser is the *median* of
      the tail excess, not its mean, so CVaR comes out biased low for skewed tails
      (Exp(1) at a = 0.9: 0.69 instead of 1).
    * ``mean`` (unbiased): ``((1 - a) Chat - (R - V)_+)^2 / (1 - a)`` over all known pixels. Its
      minimiser is ``Chat = E[(R - V)_+] / (1 - a)``, i.e. ``V + Chat`` is the
      Rockafellar-Uryasev CVaR, right even where R has atoms. Scaling the residual by
      ``(1 - a)`` keeps the target bounded as ``a -> 1``; the ``1 / (1 - a)`` weight (``1 - a``
      clamped at ``MIN_TAIL``) keeps the curvature in Chat from vanishing at the high alpha that
      matter most. Neither changes the per-pixel minimiser. On the toy problem this weight cut
      the CVaR error at a = 0.9 from 0.10 to 0.05.
    """
    r, a, known = _check(r, (var, cvar_excess), alpha, mask)
    excess = r - var.detach()
    if fit == "l1":
        per_pixel = torch.abs(cvar_excess - excess) * (excess >= 0).to(r.dtype)
    elif fit == "mean":
        tail = 1.0 - a
        per_pixel = (tail * cvar_excess - torch.relu(excess)) ** 2 / tail.clamp(min=MIN_TAIL)
    else:
        raise ValueError(f"unknown CVaR fit {fit!r}; expected 'l1' or 'mean'")
    return masked_mean(per_pixel, known)


def _known_in_any_draw(mask: Tensor | None, out: Tensor) -> Tensor | None:
    """The mask of the outputs (B, 1, H, W) from a per-draw mask (B, n, H, W): the
    monotonicity term is about the network's maps, not about any one label draw."""
    if mask is None or mask.dim() != out.dim() or mask.shape[1] == out.shape[1]:
        return mask
    known = mask if mask.dtype == torch.bool else mask > 0.5
    return known.any(dim=1, keepdim=True)


def monotonicity_penalty(
    out: Tensor, out_shift: Tensor, delta: float, mask: Tensor | None = None
) -> Tensor:
    """``s(d) = exp(d) - d - 1`` of ``d = (dOut/dalpha)_-``, the paper's monotonicity loss term.

    ``d`` is a forward difference ``(out(a + delta) - out(a)) / delta`` under a uniform shift of
    the alpha image -- a per-pixel derivative, which ``autograd.grad(out.sum(), alpha)`` is not.
    """
    _, _, known = _check(out, (out_shift,), None, mask)
    d = torch.clamp((out_shift - out) / delta, max=0.0)
    return masked_mean(torch.exp(d) - d - 1.0, known)


def l1_loss(r: Tensor, pred: Tensor, mask: Tensor | None = None) -> Tensor:
    """The L1 baseline: one prediction per pixel, no notion of alpha (its median fit)."""
    r, _, known = _check(r, (pred,), None, mask)
    return masked_mean(torch.abs(pred - r), known)


def gaussian_nll_loss(
    r: Tensor,
    mu: Tensor,
    log_var: Tensor,
    mask: Tensor | None = None,
    log_var_range: tuple[float, float] = (-12.0, 4.0),
) -> Tensor:
    """Heteroscedastic Gaussian NLL (Kendall & Gal 2017): ``0.5 e^-s (r - mu)^2 + 0.5 s``.

    ``s`` is clamped so a perfectly fitted pixel cannot drive ``e^-s`` to infinity.
    """
    r, _, known = _check(r, (mu, log_var), None, mask)
    s = torch.clamp(log_var, *log_var_range)
    return masked_mean(0.5 * torch.exp(-s) * (r - mu) ** 2 + 0.5 * s, known)


# --- losses with the common interface used by the training loop ------------------------------

Outputs = Mapping[str, Tensor]
#: Re-runs the model with the alpha image shifted by ``delta``; used for the monotonicity term.
ShiftedForward = Callable[[float], Outputs]


@dataclass
class _RiskPairLoss:
    """What the losses of the (VaR, CVaR) heads share: a head that returns ``var`` and
    ``cvar_excess``, the weights ``lambda_v l_V + lambda_C l_C + lambda_m l_m``, and the paper's
    monotonicity term ``l_m`` of both maps, a forward difference under an alpha shift of
    ``delta``. A subclass says how it fits VaR and CVaR (``fits``)."""

    lambda_v: float = 10.0
    lambda_c: float = 1.0
    lambda_m: float = 1e-4
    delta: float = 0.05

    needs_shift = True

    def __post_init__(self) -> None:  # a bad option fails at construction, not at step one
        if not self.delta > 0:
            raise ValueError(f"loss delta must be > 0, got delta={self.delta}")
        if min(self.lambda_v, self.lambda_c, self.lambda_m) < 0:
            raise ValueError("loss weights lambda_v, lambda_c, lambda_m must be >= 0")

    def fits(
        self, var: Tensor, cvar_excess: Tensor, r: Tensor, alpha: Tensor, mask: Tensor | None
    ) -> tuple[Tensor, Tensor, Tensor | None]:
        """(l_V, l_C, the mask of the maps' cells that the monotonicity term averages over)."""
        raise NotImplementedError

    def __call__(
        self,
        out: Outputs,
        r: Tensor,
        alpha: Tensor,
        mask: Tensor | None = None,
        shifted: ShiftedForward | None = None,
    ) -> dict[str, Tensor]:
        var, cvar_excess = out["var"], out["cvar_excess"]
        l_v, l_c, known = self.fits(var, cvar_excess, r, alpha, mask)
        terms = {"var": l_v, "cvar": l_c, "loss": self.lambda_v * l_v + self.lambda_c * l_c}
        if self.lambda_m <= 0 or shifted is None:
            return terms
        out2 = shifted(self.delta)
        l_m = monotonicity_penalty(var, out2["var"], self.delta, known) + monotonicity_penalty(
            var + cvar_excess, out2["var"] + out2["cvar_excess"], self.delta, known
        )
        return {**terms, "monotonic": l_m, "loss": terms["loss"] + self.lambda_m * l_m}


@dataclass
class CVaRLoss(_RiskPairLoss):
    """The paper's combined loss: the Huber quantile loss of VaR on the label draws and the CVaR
    residual fit ``fit`` (``cvar_residual_loss``) with VaR held fixed."""

    h: float = 1e-3
    fit: CVaRFit = "l1"

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.fit not in get_args(CVaRFit):
            raise ValueError(f"unknown CVaR fit {self.fit!r}; expected one of {get_args(CVaRFit)}")
        if not self.h > 0:
            raise ValueError(f"loss h must be > 0, got h={self.h}")

    def fits(
        self, var: Tensor, cvar_excess: Tensor, r: Tensor, alpha: Tensor, mask: Tensor | None
    ) -> tuple[Tensor, Tensor, Tensor | None]:
        l_v = huber_quantile_loss(r, var, alpha, mask, self.h)
        l_c = cvar_residual_loss(r, var, cvar_excess, alpha, mask, self.fit)
        return l_v, l_c, _known_in_any_draw(mask, var)


@dataclass
class EmpiricalRiskLoss(_RiskPairLoss):
    """L1 fit of VaR and CVaR to each sample's per-cell empirical VaR / CVaR of *all* its K
    label draws, at the per-pixel alpha (plus the paper's monotonicity term).

    The draws are i.i.d. of p(R | m) for the sample's world; the input is one more
    realisation, which does not pin the world down. The quantile loss on single draws is lowest
    at the alpha-quantile of the draws pooled over every world the input is consistent with --
    wider than any one world's: below the per-world VaR that the oracle error judges at low
    alpha, above it at high alpha. The L1 fit to each sample's own empirical VaR is lowest at
    the median of the per-world VaR given the input, which is what the oracle error rewards; the
    price is the pooled calibration at high alpha, where the pooled quantile hedges over the
    worlds and the median does not (docs/results.md). Needs every draw
    per step (``needs_all_draws``); cells unknown in any draw are left out, as the oracle does.
    """

    lambda_v: float = 1.0

    needs_all_draws = True

    def fits(
        self, var: Tensor, cvar_excess: Tensor, r: Tensor, alpha: Tensor, mask: Tensor | None
    ) -> tuple[Tensor, Tensor, Tensor | None]:
        if r.dim() != 4 or r.shape[1] < 2:
            raise ValueError(f"the empirical risk loss needs >= 2 label draws (B, K, H, W), got "
                             f"{tuple(r.shape)}")  # fmt: skip
        known = torch.isfinite(r).all(dim=1, keepdim=True)
        if mask is not None:
            m = mask if mask.dtype == torch.bool else mask > 0.5
            known = known & torch.broadcast_to(m, r.shape).all(dim=1, keepdim=True)
        draws = torch.where(torch.isfinite(r), r, torch.zeros_like(r))
        a = torch.broadcast_to(torch.as_tensor(alpha, dtype=r.dtype, device=r.device), var.shape)
        target_v, target_c = (t.unsqueeze(1) for t in empirical_var_cvar(draws, a[:, 0], axis=1))
        k = known.to(r.dtype)
        l_v = masked_mean(torch.abs(var - target_v), k)
        l_c = masked_mean(torch.abs(var.detach() + cvar_excess - target_c), k)
        return l_v, l_c, k


@dataclass
class L1Loss:
    """The L1 baseline loss; needs a head that returns ``pred``."""

    needs_shift = False

    def __call__(
        self,
        out: Outputs,
        r: Tensor,
        alpha: Tensor,
        mask: Tensor | None = None,
        shifted: ShiftedForward | None = None,
    ) -> dict[str, Tensor]:
        loss = l1_loss(r, out["pred"], mask)
        return {"l1": loss, "loss": loss}


@dataclass
class GaussianNLLLoss:
    """The Gaussian NLL baseline; needs a head that returns ``mu`` and ``log_var``."""

    log_var_min: float = LOG_VAR_RANGE[0]
    log_var_max: float = LOG_VAR_RANGE[1]

    needs_shift = False

    def __call__(
        self,
        out: Outputs,
        r: Tensor,
        alpha: Tensor,
        mask: Tensor | None = None,
        shifted: ShiftedForward | None = None,
    ) -> dict[str, Tensor]:
        loss = gaussian_nll_loss(
            r, out["mu"], out["log_var"], mask, (self.log_var_min, self.log_var_max)
        )
        return {"nll": loss, "loss": loss}
