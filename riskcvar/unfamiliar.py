"""An unfamiliar-terrain score: how far a sample lies from the training data.

A sample's vector is the masked mean and standard deviation, over its known cells, of the ten
BEV input features but the known mask (``input_features``; ``INPUTS``): what the terrain and
the sensor gave, the same for every model and free to compute beside the mapping.
``FeatureDensity`` fits a Gaussian to the training samples' vectors, standardised (so the
shrinkage below weighs every dimension alike whatever its unit) and with its correlation
shrunk towards the identity (a few hundred samples for tens of dimensions), and scores a
sample by its squared Mahalanobis distance (Lee et al. 2018 score a network's features the
same way): large where the robot sees what it was not trained on. ``auroc`` says how well the
score tells held-out-environment samples from ID test samples.

Why the inputs and not the network's features: on leave-one-environment-out holdouts the
U-Net bottleneck (``BOTTLENECK``: the last encoder block's masked mean and std, what
densities stored before read) told the held-out environment apart no better on any and worse
on five of six, worst for models that read the handcrafted cost, whose bottleneck sees familiar
costs beside unfamiliar geometry (docs/calibration-and-fallback.md). A bottleneck
density still loads and scores as before; the per-cell score (``cell_relative``, an
experiment's option) reads the bottleneck's cells.

The density travels with the model: ``riskcvar-train`` fits it on the training split's vectors after
the fit (``training_density``) with a threshold, the ``THRESHOLD_QUANTILE`` of the validation
split's scores (ID samples it was not fitted on), and stores it in the checkpoints
(``attach_density``; key ``CKPT_DENSITY`` of ``riskcvar.models.metadata``, covered by the weights
checksum) and, through ``riskcvar-export``, in the ONNX metadata (``ONNX_DENSITY``). Why not fit it
on load from the dataset: a robot has the model, not the training data. Bottleneck vectors are read
at a constant ``SCORE_ALPHA`` (alpha is an input channel: the bottleneck changes with it), so a
bottleneck score costs one more pass of the network.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Iterable
from dataclasses import asdict, dataclass, replace
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
import torch
from scipy.stats import mannwhitneyu
from torch import Tensor
from tqdm import tqdm

from riskcvar.channels import KNOWN, N_FEATURES, handcrafted_components, with_handcrafted
from riskcvar.models import CostmapNet
from riskcvar.models.bottleneck import bottleneck_stats, capture_bottleneck
from riskcvar.models.checksum import attach_to_checkpoint
from riskcvar.models.metadata import CKPT_DENSITY

log = logging.getLogger("riskcvar.unfamiliar")

#: Weight of the scaled identity in the shrunk covariance.
SHRINKAGE = 0.1
#: The quantile of ID scores (samples the density was not fitted on) above which a sample is
#: unfamiliar: 5 % of familiar scans are flagged.
THRESHOLD_QUANTILE = 0.95
#: The constant alpha the network is run at to read its bottleneck.
SCORE_ALPHA = 0.5
#: What a density's vectors summarise: the BEV input features, or the U-Net bottleneck.
INPUTS, BOTTLENECK = "inputs", "bottleneck"
FEATURE_KINDS = (INPUTS, BOTTLENECK)
#: The input features ``INPUTS`` vectors summarise: every BEV channel but the known mask
#: (1 on every known cell: nothing to tell).
INPUT_CHANNELS: tuple[int, ...] = tuple(c for c in range(N_FEATURES) if c != KNOWN)


def input_features(features: np.ndarray | Tensor, known: np.ndarray | Tensor) -> np.ndarray:
    """(B, 2 x 9): masked mean and std over known cells of the BEV ``features`` (B, 10, H, W)
    but the known mask, ``known`` (B, 1, H, W) or (B, H, W); zeros without known cells. Two
    mask-weighted sums per channel (BLAS, float32 in place: ~4 ms at 400 x 400, against ~30 ms
    for a bottleneck pass of the default network)."""
    f = np.asarray(features, np.float32)
    k = np.asarray(known) > 0.5
    k = k[:, 0] if k.ndim == 4 else k
    if f.ndim != 4 or f.shape[1] < N_FEATURES or k.shape != (f.shape[0], *f.shape[2:]):
        raise ValueError(f"input features must be (B, >= {N_FEATURES}, H, W) with a (B, H, W) "
                         f"mask, got {f.shape} and {np.shape(known)}")  # fmt: skip
    channels = list(INPUT_CHANNELS)
    out = np.zeros((f.shape[0], 2 * len(channels)))
    for b in range(f.shape[0]):
        w = k[b].reshape(-1).astype(np.float32)
        n = float(w.sum())
        if n == 0:
            continue
        flat = f[b].reshape(f.shape[1], -1)
        if not np.isfinite(flat).all():  # NaN / inf in the holes: 0 x NaN would spread
            flat = np.where(w > 0, np.nan_to_num(flat, nan=0.0, posinf=0.0, neginf=0.0), 0.0)
        mean = (flat @ w).astype(np.float64) / n
        square = np.einsum("ij,ij,j->i", flat, flat, w).astype(np.float64) / n
        std = np.sqrt(np.maximum(square - mean * mean, 0.0))
        out[b] = np.r_[mean[channels], std[channels]]
    return out


@torch.no_grad()
def bottleneck_features(
    net: CostmapNet, features: Tensor, mask: Tensor, alpha: Tensor, voxels: Tensor | None = None
) -> np.ndarray:
    """(B, 2C): masked mean and std over known cells of the U-Net bottleneck's C channels."""
    with capture_bottleneck(net) as seen:
        net(features, mask, alpha, voxels)
    return bottleneck_stats(*seen[-1]).double().numpy()


@dataclass(frozen=True)
class FeatureDensity:
    """A Gaussian of training feature vectors; ``score`` is the squared Mahalanobis distance,
    ``threshold`` (NaN until ``with_threshold``) the score above which a sample is unfamiliar;
    ``features`` what the vectors summarise (``FEATURE_KINDS``)."""

    mean: np.ndarray
    precision: np.ndarray
    threshold: float = float("nan")
    quantile: float = THRESHOLD_QUANTILE
    n_fit: int = 0
    n_threshold: int = 0
    alpha: float = SCORE_ALPHA
    features: str = INPUTS

    def __post_init__(self) -> None:
        if self.features not in FEATURE_KINDS:
            raise ValueError(f"features must be one of {FEATURE_KINDS}, got {self.features!r}")

    @classmethod
    def fit(
        cls, x: np.ndarray, shrinkage: float = SHRINKAGE, features: str = INPUTS
    ) -> FeatureDensity:
        """The Gaussian of ``x`` (N, D): standardised, its correlation shrunk towards the
        identity, the precision stated in ``x``'s own units (a dimension constant in ``x``
        keeps unit scale)."""
        x = np.asarray(x, np.float64)
        if x.ndim != 2 or len(x) < 2:
            raise ValueError(f"need (N >= 2, D) training vectors, got {x.shape}")
        sd = x.std(0)
        scale = np.where(sd > 0, sd, 1.0)
        cov = np.atleast_2d(np.cov(x / scale, rowvar=False))
        target = np.trace(cov) / cov.shape[0] * np.eye(cov.shape[0])
        cov = (1 - shrinkage) * cov + shrinkage * target
        precision = np.linalg.pinv(cov) / scale[:, None] / scale[None, :]
        return cls(x.mean(0), precision, n_fit=len(x), features=features)

    def score(self, x: np.ndarray) -> np.ndarray:
        d = np.asarray(x, np.float64) - self.mean
        return np.einsum("ni,ij,nj->n", d, self.precision, d)

    def with_threshold(
        self, id_scores: np.ndarray, quantile: float = THRESHOLD_QUANTILE
    ) -> FeatureDensity:
        """The density with its threshold at ``quantile`` of ``id_scores`` (ID samples it
        was not fitted on: training samples score low, the fit has seen them)."""
        id_scores = np.asarray(id_scores, np.float64)
        if not id_scores.size or not np.isfinite(id_scores).all():
            raise ValueError(f"need finite ID scores for the threshold, got {id_scores.size}")
        if not 0.0 < quantile < 1.0:
            raise ValueError(f"quantile must be in (0, 1), got {quantile}")
        return replace(self, threshold=float(np.quantile(id_scores, quantile)),
                       quantile=float(quantile), n_threshold=int(id_scores.size))  # fmt: skip

    def relative(self, x: np.ndarray) -> np.ndarray:
        """score / threshold: above 1 is unfamiliar; comparable across models (the fallback's
        rule is fitted on several)."""
        if not np.isfinite(self.threshold) or self.threshold <= 0:
            raise ValueError(f"the density has no positive threshold ({self.threshold})")
        return self.score(x) / self.threshold

    def to_dict(self) -> dict[str, Any]:
        """Plain lists and numbers (checkpoints load with ``weights_only=True``; JSON)."""
        d = asdict(self)
        return {**d, "mean": self.mean.tolist(), "precision": self.precision.tolist()}

    @classmethod
    def from_dict(cls, d: Any, where: str = "feature density") -> FeatureDensity:
        """A checked density from ``to_dict``'s form; ``ValueError`` naming ``where``."""
        if not isinstance(d, dict) or not {"mean", "precision"} <= set(d):
            raise ValueError(f"{where}: not a feature density (no mean and precision)")
        unknown = set(d) - set(cls.__dataclass_fields__)
        if unknown:
            raise ValueError(f"{where}: unknown feature-density fields {sorted(unknown)}")
        try:
            mean = np.asarray(d["mean"], np.float64)
            precision = np.asarray(d["precision"], np.float64)
            rest = {k: type(getattr(cls, k))(v) for k, v in d.items()
                    if k not in ("mean", "precision")}  # fmt: skip
            rest.setdefault("features", BOTTLENECK)  # stored before the inputs' density
            density = cls(mean, precision, **rest)
        except (TypeError, ValueError) as err:
            raise ValueError(f"{where}: bad feature density ({err})") from None
        if mean.ndim != 1 or precision.shape != (mean.size, mean.size):
            raise ValueError(f"{where}: mean {mean.shape} and precision {precision.shape} "
                             "do not fit")  # fmt: skip
        if not (np.isfinite(mean).all() and np.isfinite(precision).all()):
            raise ValueError(f"{where}: non-finite feature density")
        return density

    def to_json(self) -> str:
        return json.dumps(self.to_dict())


@torch.no_grad()
def bottleneck_cells(
    net: CostmapNet, features: Tensor, mask: Tensor, alpha: Tensor, voxels: Tensor | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """One sample's bottleneck (C, h, w) and its known cells (h, w): the per-cell score's
    vectors (each cell of the bottleneck sees a 2^depth-cell square of the grid and more)."""
    with capture_bottleneck(net) as seen:
        net(features, mask, alpha, voxels)
    h, m = seen[-1]
    return h[0].double().numpy(), (m[0, 0] > 0.5).numpy()


def sample_batch(sample: dict[str, Any], net: CostmapNet, alpha: float) -> tuple[Tensor, ...]:
    """(features, mask, alpha, voxels or None) of one unbatched ``SampleSet`` item as a batch
    of one: the handcrafted mu and sigma appended for models that read them."""
    features, mask = sample["features"][None], sample["mask"][None]
    if net.handcrafted_inputs:
        components = handcrafted_components(sample, net.handcrafted_components)
        features = with_handcrafted(features, sample["mu"][None], sample["sigma"][None],
                                    None if components is None else components[None])  # fmt: skip
    vox = sample["voxels"][None] if net.needs_voxels else None
    return features, mask, torch.full_like(mask, alpha), vox


def sample_vector(
    net: CostmapNet | None, sample: dict[str, Any], features: str = INPUTS,
    alpha: float = SCORE_ALPHA,
) -> np.ndarray:  # fmt: skip
    """(D,) vector of one ``riskcvar.data.datamodule.SampleSet`` item: of its input features
    (``INPUTS``: no network), or of ``net``'s bottleneck (in eval mode) at a constant
    ``alpha``."""
    if features == INPUTS:
        return input_features(sample["features"][None], sample["mask"][None])[0]
    if net is None:
        raise ValueError("bottleneck vectors need the network")
    return bottleneck_features(net, *sample_batch(sample, net, alpha))[0]


def sample_vectors(
    net: CostmapNet | None, samples: Iterable[dict[str, Any]], alpha: float = SCORE_ALPHA,
    desc: str | None = None, features: str = INPUTS,
) -> np.ndarray:  # fmt: skip
    """(N, D) ``sample_vector``s of ``SampleSet`` items."""
    was = net is not None and net.training
    if net is not None:
        net.eval()
    try:
        out = [sample_vector(net, s, features, alpha)
               for s in tqdm(samples, desc=desc, leave=False, disable=desc is None)]  # fmt: skip
    finally:
        if net is not None:
            net.train(was)
    return np.stack(out) if out else np.zeros((0, 0))


def cell_vectors(
    net: CostmapNet, samples: Iterable[dict[str, Any]], alpha: float = SCORE_ALPHA,
    desc: str | None = None,
) -> np.ndarray:  # fmt: skip
    """(M, C): the known bottleneck cells of every ``SampleSet`` item, at a constant alpha."""
    out = []
    for s in tqdm(samples, desc=desc, leave=False, disable=desc is None):
        h, m = bottleneck_cells(net.eval(), *sample_batch(s, net, alpha))
        out.append(h[:, m].T)
    return np.concatenate(out) if out else np.zeros((0, 0))


def cell_relative(
    net: CostmapNet, density: FeatureDensity, sample: dict[str, Any]
) -> np.ndarray:  # fmt: skip
    """(H, W): each grid cell's relative score, that of the bottleneck cell above it (nearest;
    NaN under unknown bottleneck cells), under a per-cell ``density`` (``training_density``
    with ``per_cell``: of bottleneck cells)."""
    h, m = bottleneck_cells(net.eval(), *sample_batch(sample, net, density.alpha))
    r = np.full(m.shape, np.nan)
    r[m] = density.relative(h[:, m].T)
    height, width = sample["mask"].shape[-2:]
    stride = -(-height // m.shape[0])
    return np.repeat(np.repeat(r, stride, 0), stride, 1)[:height, :width]


def training_density(
    net: CostmapNet | None, train: Iterable[dict[str, Any]], held: Iterable[dict[str, Any]],
    quantile: float = THRESHOLD_QUANTILE, per_cell: bool = False, features: str = INPUTS,
) -> FeatureDensity:  # fmt: skip
    """The density of ``train``'s vectors (``features``: of the inputs, or of ``net``'s
    bottleneck) with its threshold from ``held`` (ID samples not in ``train``: the validation
    split); ``per_cell``: of their bottleneck cells' C channels instead (an experiment's
    option, not stored in models)."""
    if per_cell:
        vectors, features = partial(cell_vectors, net), BOTTLENECK
    else:
        vectors = partial(sample_vectors, net, features=features)
    density = FeatureDensity.fit(vectors(train, desc="feature density: train"), features=features)
    held_x = vectors(held, desc="feature density: threshold")
    if not len(held_x):
        raise ValueError("no ID samples outside the training split for the threshold")
    return density.with_threshold(density.score(held_x), quantile)


def attach_density(
    path: str | Path, density: FeatureDensity, out: str | Path | None = None
) -> Path:
    """Store ``density`` in the checkpoint at ``path`` (or a copy at ``out``), the weights
    checksum recomputed over it (``riskcvar.models.checksum``)."""
    return attach_to_checkpoint(path, {CKPT_DENSITY: density.to_dict()}, out)


def checkpoint_density(ckpt: dict[str, Any], where: str) -> FeatureDensity | None:
    """The density a loaded checkpoint dict carries, None when it has none."""
    d = ckpt.get(CKPT_DENSITY)
    return None if d is None else FeatureDensity.from_dict(d, where)


def auroc(positive: np.ndarray, negative: np.ndarray) -> float:
    """P(score of a positive > score of a negative), ties half (Mann-Whitney U / n1 n2)."""
    positive, negative = np.asarray(positive), np.asarray(negative)
    if not positive.size or not negative.size:
        return float("nan")
    u = mannwhitneyu(positive, negative, alternative="two-sided").statistic
    return float(u / (positive.size * negative.size))
