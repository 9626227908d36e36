"""Alpha images: the risk level as a spatially varying input channel (paper, section IV-C).

* training: smoothed random patterns whose values are uniform on [0, 1] -- low-resolution
  Gaussian noise upsampled (smooth at a random scale), then mapped through its own empirical
  CDF (a per-image rank transform), so every alpha is trained equally often;
* evaluation: constant images on a grid of alphas, and the radial pattern (1 at the robot,
  0 at the edge) of the paper's last output column.

The image makers return (B, 1, H, W) float32 tensors; ``parse_alpha`` and ``alpha_image`` are
what a command-line risk level (a number or ``radial``) becomes.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from riskcvar.grid import GridSpec

#: The constant alphas the evaluation reports (the paper's box plots).
EVAL_ALPHAS: tuple[float, ...] = (0.05, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 0.95)
#: The risk levels validation reports every epoch (as the evaluation alphas nearest them).
VALIDATION_LEVELS: tuple[float, ...] = (0.1, 0.5, 0.9)


def validation_alphas(
    eval_alphas: tuple[float, ...], levels: tuple[float, ...] = VALIDATION_LEVELS
) -> tuple[float, ...]:
    """The evaluation alphas nearest ``levels``, sorted, each once: validation scores against
    the risk reference made for the evaluation alphas, so its alphas are taken from them."""
    if not eval_alphas:
        raise ValueError("need at least one evaluation alpha")
    return tuple(sorted({min(eval_alphas, key=lambda a: abs(a - x)) for x in levels}))


def random_alpha(
    batch: int,
    height: int,
    width: int,
    scale_px: tuple[float, float] = (4.0, 32.0),
    generator: torch.Generator | None = None,
    device: torch.device | str | None = None,
) -> torch.Tensor:
    """Smooth random alpha images, each uniform on (0, 1) (values ``(rank + 0.5) / (H W)``).

    ``scale_px`` bounds the correlation length in pixels, drawn log-uniformly per image.
    """
    lo, hi = scale_px
    if not 1.0 <= lo <= hi:
        raise ValueError(f"scale_px must satisfy 1 <= low <= high, got {scale_px}")
    out = torch.empty(batch, 1, height, width, device=device)
    u = torch.rand(batch, generator=generator)
    scales = torch.exp(torch.log(torch.tensor(lo)) + u * torch.log(torch.tensor(hi / lo)))
    for i, s in enumerate(scales.tolist()):  # per image (B is small): its own smoothness
        h, w = max(2, round(height / s) + 1), max(2, round(width / s) + 1)
        noise = torch.randn(1, 1, h, w, generator=generator)
        smooth = F.interpolate(noise, size=(height, width), mode="bicubic", align_corners=False)
        out[i] = _uniform_ranks(smooth.flatten()).view(1, height, width).to(out.device)
    return out


def _uniform_ranks(x: torch.Tensor) -> torch.Tensor:
    """Map values to ``(rank + 0.5) / n``: the empirical CDF, uniform on (0, 1)."""
    ranks = torch.empty_like(x)
    ranks[torch.argsort(x)] = torch.arange(x.numel(), dtype=x.dtype)
    return (ranks + 0.5) / x.numel()


def constant_alpha(
    batch: int, height: int, width: int, value: float, device: torch.device | str | None = None
) -> torch.Tensor:
    """A constant alpha image (evaluation on a grid of alphas)."""
    if not 0.0 <= value <= 1.0:
        raise ValueError(f"alpha must lie in [0, 1], got {value}")
    return torch.full((batch, 1, height, width), float(value), device=device)


def radial_alpha(
    batch: int, height: int, width: int, device: torch.device | str | None = None
) -> torch.Tensor:
    """1 at the robot (the grid centre), falling linearly to 0 at the edge midpoints (and 0
    beyond, in the corners): more conservative near the robot, relaxed far away."""
    ys = (torch.arange(height, device=device) + 0.5) / height * 2 - 1
    xs = (torch.arange(width, device=device) + 0.5) / width * 2 - 1
    r = torch.sqrt(ys[:, None] ** 2 + xs[None, :] ** 2)
    return torch.clamp(1.0 - r, 0.0, 1.0).expand(batch, 1, height, width).contiguous()


def parse_alpha(text: str | float) -> float | str:
    """A risk level: a number in [0, 1], or ``radial``."""
    if isinstance(text, str) and text.strip().lower() == "radial":
        return "radial"
    try:
        value = float(text)
    except (TypeError, ValueError):
        raise ValueError(f"alpha must be a number in [0, 1] or 'radial', got {text!r}") from None
    if not 0.0 <= value <= 1.0:
        raise ValueError(f"alpha must lie in [0, 1] (or be 'radial'), got {value:g}")
    return value


def alpha_image(alpha: float | str, grid: GridSpec) -> np.ndarray:
    """The (H, W) alpha image of ``riskcvar.alpha`` for a constant or ``radial``."""
    alpha = parse_alpha(alpha)
    h, w = grid.shape
    img = radial_alpha(1, h, w) if alpha == "radial" else constant_alpha(1, h, w, float(alpha))
    return img[0, 0].numpy()
