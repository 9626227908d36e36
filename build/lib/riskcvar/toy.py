"""The paper's toy 1-D problem (Figure toy_cvar): learn VaR and CVaR of y | x with an MLP.

``y | x`` is a two-component Gaussian mixture whose means, spreads and weights move with ``x``
(multimodal and heteroskedastic), so its VaR and CVaR are known exactly for every ``x``:
VaR by bisection on the mixture CDF, CVaR from the closed-form partial expectation
``E[Y 1(Y > v)] = sum_k w_k (m_k (1 - Phi(z_k)) + s_k phi(z_k))``, ``z_k = (v - m_k) / s_k``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from scipy.special import ndtr
from torch import nn
from tqdm import tqdm

from riskcvar.losses import CVaRFit, CVaRLoss
from riskcvar.metrics import implied_alpha

X_RANGE = (-3.0, 3.0)


def mixture(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Weights, means and std devs, each (len(x), 2), of the two components at ``x``."""
    x = np.asarray(x, dtype=np.float64)[:, None]
    w_hi = 0.2 + 0.3 / (1.0 + np.exp(-2.0 * x))  # the upper mode grows from 0.2 to 0.5
    w = np.concatenate([1.0 - w_hi, w_hi], axis=1)
    m = np.concatenate([np.sin(x), 1.8 + 0.25 * x], axis=1)
    s = np.concatenate([0.12 + 0.05 * (x + 3.0), 0.25 + 0.15 * np.cos(x) ** 2], axis=1)
    return w, m, s


def sample(x: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """One draw of y for each x."""
    w, m, s = mixture(x)
    k = (rng.uniform(size=len(x)) < w[:, 1]).astype(int)
    rows = np.arange(len(x))
    return m[rows, k] + s[rows, k] * rng.standard_normal(len(x))


def pdf(x: float, y: np.ndarray) -> np.ndarray:
    w, m, s = mixture(np.array([x]))
    z = (y[:, None] - m) / s
    return (w * np.exp(-0.5 * z**2) / (s * np.sqrt(2 * np.pi))).sum(axis=1)


def exact_var(x: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    """Exact VaR_alpha(y | x), elementwise over broadcast (x, alpha), by bisection."""
    x, alpha = np.broadcast_arrays(np.asarray(x, float), np.asarray(alpha, float))
    w, m, s = mixture(x.ravel())
    a = alpha.ravel()
    lo, hi = (m - 8 * s).min(axis=1), (m + 8 * s).max(axis=1)
    for _ in range(80):  # 2^-80 of a ~20-wide bracket: exact to float precision
        mid = 0.5 * (lo + hi)
        below = (w * ndtr((mid[:, None] - m) / s)).sum(axis=1) < a
        lo, hi = np.where(below, mid, lo), np.where(below, hi, mid)
    return (0.5 * (lo + hi)).reshape(x.shape)


def exact_cvar(x: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    """Exact CVaR_alpha(y | x) = E[y | y >= VaR_alpha] (continuous y)."""
    x, alpha = np.broadcast_arrays(np.asarray(x, float), np.asarray(alpha, float))
    v = exact_var(x, alpha).ravel()
    w, m, s = mixture(x.ravel())
    z = (v[:, None] - m) / s
    partial = (w * (m * (1.0 - ndtr(z)) + s * np.exp(-0.5 * z**2) / np.sqrt(2 * np.pi))).sum(1)
    return (partial / (1.0 - alpha.ravel())).reshape(x.shape)


class RiskMLP(nn.Module):
    """3-layer MLP: (x, alpha) -> (VaR, CVaR - VaR >= 0), the paper's residual parametrisation.

    ReLU, not a smooth activation: VaR jumps in alpha where the CDF is flat between the modes,
    and SiLU's smoothing there cost 0.01-0.02 of implied alpha everywhere in our runs.
    """

    def __init__(self, hidden: int = 128) -> None:
        super().__init__()
        self.net = nn.Sequential(
            nn.Linear(2, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(),
            nn.Linear(hidden, 2),
        )  # fmt: skip

    def forward(self, x: torch.Tensor, alpha: torch.Tensor) -> dict[str, torch.Tensor]:
        xn = (x - sum(X_RANGE) / 2) / ((X_RANGE[1] - X_RANGE[0]) / 2)
        raw = self.net(torch.stack([xn, 2 * alpha - 1], dim=-1))
        return {"var": raw[..., 0], "cvar_excess": nn.functional.softplus(raw[..., 1])}


@dataclass
class ToyConfig:
    fit: CVaRFit = "l1"
    steps: int = 3000
    batch: int = 1024
    lr: float = 3e-3
    hidden: int = 128
    seed: int = 0


def train(cfg: ToyConfig, progress: bool = True) -> RiskMLP:
    """Fit with the paper's combined loss on fresh samples each step, alpha ~ U[0, 1]."""
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    model = RiskMLP(cfg.hidden)
    loss_fn = CVaRLoss(fit=cfg.fit)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, cfg.steps)
    for _ in tqdm(range(cfg.steps), desc=f"toy fit={cfg.fit}", disable=not progress):
        x_np = rng.uniform(*X_RANGE, size=cfg.batch)
        x = torch.from_numpy(x_np).float()
        y = torch.from_numpy(sample(x_np, rng)).float()
        alpha = torch.rand(cfg.batch)
        out = model(x, alpha)
        terms = loss_fn(out, y, alpha, None, _shifted(model, x, alpha))
        opt.zero_grad()
        terms["loss"].backward()
        opt.step()
        sched.step()
    return model


def _shifted(model: RiskMLP, x: torch.Tensor, alpha: torch.Tensor):
    """The model re-run at alpha + delta (clamped to 1), for the monotonicity term."""
    return lambda delta: model(x, torch.clamp(alpha + delta, max=1.0))


@torch.no_grad()
def predict(model: RiskMLP, x: np.ndarray, alpha: float) -> tuple[np.ndarray, np.ndarray]:
    out = model(torch.from_numpy(x).float(), torch.full((len(x),), float(alpha)))
    var = out["var"].numpy().astype(float)
    return var, var + out["cvar_excess"].numpy().astype(float)


def evaluate(
    model: RiskMLP, alphas: np.ndarray, n: int = 200_000, seed: int = 1
) -> list[dict[str, float]]:
    """Per alpha: implied alpha on fresh samples, mean |VaR| and |CVaR| errors vs exact."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(*X_RANGE, size=n)
    y = sample(x, rng)
    grid = np.linspace(*X_RANGE, 301)
    rows = []
    for a in alphas:
        var, _ = predict(model, x, a)
        var_g, cvar_g = predict(model, grid, a)
        rows.append({
            "alpha": float(a),
            "implied_alpha": float(implied_alpha(y, var)),
            "var_abs_err": float(np.abs(var_g - exact_var(grid, a)).mean()),
            "cvar_abs_err": float(np.abs(cvar_g - exact_cvar(grid, a)).mean()),
        })  # fmt: skip
    return rows
