"""An unfamiliar-terrain score: how far a sample's bottleneck features lie from the training data's.

The U-Net's bottleneck (the last encoder block's output) summarises a 40 m window; its masked
mean and standard deviation over known cells give one vector per sample. ``FeatureDensity``
fits a Gaussian to the training samples' vectors (covariance shrunk towards its diagonal's mean:
a few hundred samples for tens of dimensions) and scores a sample by its squared Mahalanobis
distance (Lee et al. 2018 use class-conditional Gaussians of a classifier's features the same
way): large where the network sees what it was not trained on. ``auroc`` says how well the
score tells held-out-environment samples from ID test samples.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from scipy.stats import mannwhitneyu
from torch import Tensor

from riskcvar.models import CostmapNet

#: Weight of the scaled identity in the shrunk covariance.
SHRINKAGE = 0.1


@torch.no_grad()
def bottleneck_features(
    net: CostmapNet, features: Tensor, mask: Tensor, alpha: Tensor, voxels: Tensor | None = None
) -> np.ndarray:
    """(B, 2C): masked mean and std over known cells of the U-Net bottleneck's C channels."""
    encoder = getattr(net.backbone, "encoder", None)
    if encoder is None:
        raise ValueError(f"{type(net.backbone).__name__} has no encoder: no bottleneck to read")
    seen: list[tuple[Tensor, Tensor]] = []
    hook = encoder[-1].register_forward_hook(lambda _m, _i, out: seen.append(out))
    try:
        net(features, mask, alpha, voxels)
    finally:
        hook.remove()
    h, m = seen[-1]
    w = (m > 0.5).float()
    n = w.sum(dim=(2, 3)).clamp_min(1.0)
    mean = (h * w).sum(dim=(2, 3)) / n
    var = ((h - mean[..., None, None]) ** 2 * w).sum(dim=(2, 3)) / n
    return torch.cat([mean, var.sqrt()], dim=1).double().numpy()


@dataclass(frozen=True)
class FeatureDensity:
    """A Gaussian of training feature vectors; ``score`` is the squared Mahalanobis distance."""

    mean: np.ndarray
    precision: np.ndarray

    @classmethod
    def fit(cls, x: np.ndarray, shrinkage: float = SHRINKAGE) -> FeatureDensity:
        x = np.asarray(x, np.float64)
        if x.ndim != 2 or len(x) < 2:
            raise ValueError(f"need (N >= 2, D) training vectors, got {x.shape}")
        cov = np.cov(x, rowvar=False)
        target = np.trace(cov) / cov.shape[0] * np.eye(cov.shape[0])
        cov = (1 - shrinkage) * cov + shrinkage * target
        return cls(x.mean(0), np.linalg.pinv(cov))

    def score(self, x: np.ndarray) -> np.ndarray:
        d = np.asarray(x, np.float64) - self.mean
        return np.einsum("ni,ij,nj->n", d, self.precision, d)


def auroc(positive: np.ndarray, negative: np.ndarray) -> float:
    """P(score of a positive > score of a negative), ties half (Mann-Whitney U / n1 n2)."""
    positive, negative = np.asarray(positive), np.asarray(negative)
    if not positive.size or not negative.size:
        return float("nan")
    u = mannwhitneyu(positive, negative, alternative="two-sided").statistic
    return float(u / (positive.size * negative.size))
