"""The alpha recalibration a run fits on its own validation split after training.

The network is fitted to the label draws at every alpha, but its randomized implied alpha can
still drift from the asked one. The validation split is labelled, unseen by the optimiser and
drawn from the training distribution, so an isotonic recalibration fitted there
(``riskcvar.calibrate``) is the in-distribution correction; the checkpoint carries it and
deployment applies it by default. A place's own calibration (``calibration=FILE``,
``--calibration FILE``) replaces it. It moves alpha for every cell alike, so where the
miscalibration sits in a few cells (VaR just off an atom) it costs accuracy elsewhere: the
ablation in docs/results.md measures both.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

from riskcvar.calibrate import Calibration, calibrate_samples
from riskcvar.evaluate import TIE_TOLERANCE
from riskcvar.models import CostmapNet
from riskcvar.unfamiliar import sample_batch

#: Alphas per forward pass (memory: a batch of this many copies of one sample).
CHUNK = 33


@torch.no_grad()
def sample_var_cvar(
    net: CostmapNet, sample: dict[str, Any], alphas: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The network's VaR and CVaR maps (A, H, W) of one ``riskcvar.data.datamodule.SampleSet``
    item at constant ``alphas`` (the handcrafted mu and sigma appended for models that read
    them)."""
    features, mask, _, vox = sample_batch(sample, net, 0.0)
    out_v, out_c = [], []
    for i in range(0, len(alphas), CHUNK):
        a = torch.as_tensor(np.asarray(alphas[i : i + CHUNK]), dtype=torch.float32)
        n = len(a)
        alpha = a.view(n, 1, 1, 1).expand(n, 1, *features.shape[2:])
        batch_vox = None if vox is None else vox.expand(n, -1, -1, -1)
        var, cvar = net.var_cvar(features.expand(n, -1, -1, -1), mask.expand(n, -1, -1, -1),
                                 alpha, batch_vox)  # fmt: skip
        out_v.append(var[:, 0].numpy())
        out_c.append(cvar[:, 0].numpy())
    return np.concatenate(out_v), np.concatenate(out_c)


def sample_var(net: CostmapNet, sample: dict[str, Any], alphas: np.ndarray) -> np.ndarray:
    """The VaR maps of ``sample_var_cvar``."""
    return sample_var_cvar(net, sample, alphas)[0]


def validation_calibration(
    net: CostmapNet, samples: Sequence[dict[str, Any]], source: str = "validation split"
) -> Calibration:
    """The isotonic recalibration of ``net`` on labelled ``SampleSet`` items (refined, as
    ``riskcvar.calibrate.calibrate_samples``); a ValueError when they have no labelled cell."""
    if not len(samples):
        raise ValueError("no validation samples to calibrate on")
    was = net.training
    net.eval()
    try:
        items = [samples[i] for i in range(len(samples))]
        labelled = [(s["labels"].numpy(), s["mask"][0].numpy()) for s in items]
        return calibrate_samples(lambda j, a: sample_var(net, items[j], a), labelled,
                                 TIE_TOLERANCE, source=source)  # fmt: skip
    finally:
        net.train(was)
