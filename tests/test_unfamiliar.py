"""The unfamiliar-terrain score: input-feature and bottleneck vectors, a Mahalanobis density
that ranks shifted vectors above familiar ones whatever the units, and the AUROC."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from riskcvar.unfamiliar import (
    BOTTLENECK,
    INPUT_CHANNELS,
    INPUTS,
    FeatureDensity,
    auroc,
    bottleneck_features,
    input_features,
)
from tests.helpers.tiny_models import inputs, tiny


def test_bottleneck_features_shape_and_mask():
    net = tiny().eval()
    f, m, a, _ = inputs(2, 32, 32)
    x = bottleneck_features(net, f, m, a)
    c = net.backbone.encoder[-1].pconv.out_channels
    assert x.shape == (2, 2 * c) and np.isfinite(x).all() and (x[:, c:] >= 0).all()
    with pytest.raises(ValueError, match="no encoder"):
        bottleneck_features(tiny("linknet_voxel"), f, m, a, torch.zeros(2, 8, 16, 16))


def test_input_features_read_the_known_cells_only():
    f, m, _, _ = inputs(2, 32, 32)
    x = input_features(f, m)
    assert x.shape == (2, 2 * len(INPUT_CHANNELS)) and np.isfinite(x).all()
    holes = f.clone()
    holes[m.expand_as(f) < 0.5] = 123.0  # what lies in unknown cells does not count
    np.testing.assert_allclose(input_features(holes, m[:, 0].numpy()), x, rtol=1e-5)
    holes[m.expand_as(f) < 0.5] = float("nan")  # NaN in them neither
    np.testing.assert_allclose(input_features(holes, m), x, rtol=1e-5)
    one = torch.zeros_like(m)
    one[:, :, 3, 4] = 1.0  # one known cell: its values, no spread
    y = input_features(f, one)
    values = f[:, list(INPUT_CHANNELS), 3, 4].numpy()
    np.testing.assert_allclose(y[:, : len(INPUT_CHANNELS)], values, rtol=1e-5)
    np.testing.assert_allclose(y[:, len(INPUT_CHANNELS) :], 0, atol=1e-3 * np.abs(values).max())
    assert (input_features(f, torch.zeros_like(m)) == 0).all()  # no known cell
    with pytest.raises(ValueError, match="input features"):
        input_features(f[:, :4], m)


def test_density_is_unit_free():
    """Standardised before the shrinkage: the same data in other units (a dimension x 1000,
    another / 1000) scores the same, and a dimension constant in training stays finite."""
    rng = np.random.default_rng(2)
    x = rng.multivariate_normal(np.zeros(4), np.diag([1.0, 2.0, 0.5, 1.0]), 200)
    x[:, 3] = 1.0
    test = rng.normal(size=(20, 4))
    units = np.array([1000.0, 0.001, 1.0, 1.0])
    a = FeatureDensity.fit(x).score(test)
    b = FeatureDensity.fit(x * units).score(test * units)
    np.testing.assert_allclose(a, b, rtol=1e-6)
    assert np.isfinite(a).all()


def test_density_ranks_shifted_vectors_higher():
    rng = np.random.default_rng(0)
    cov = np.diag(np.linspace(0.1, 3.0, 8))
    train = rng.multivariate_normal(np.zeros(8), cov, 300)
    familiar = rng.multivariate_normal(np.zeros(8), cov, 50)
    shifted = rng.multivariate_normal(np.r_[1.0, np.zeros(7)], cov, 50)  # 3 sd in a narrow one
    d = FeatureDensity.fit(train)
    assert auroc(d.score(shifted), d.score(familiar)) > 0.8
    again = rng.multivariate_normal(np.zeros(8), cov, 50)
    assert 0.3 < auroc(d.score(familiar), d.score(again)) < 0.7  # nothing to tell apart
    assert auroc(np.array([2.0, 3.0]), np.array([1.0])) == 1.0
    assert np.isnan(auroc(np.array([]), np.array([1.0])))
    with pytest.raises(ValueError, match="training vectors"):
        FeatureDensity.fit(train[:1])


def test_density_threshold_and_dict_round_trip():
    rng = np.random.default_rng(1)
    d = FeatureDensity.fit(rng.normal(size=(100, 4)))
    assert np.isnan(d.threshold) and d.n_fit == 100
    with pytest.raises(ValueError, match="threshold"):
        d.relative(np.zeros((1, 4)))
    held = rng.normal(size=(40, 4))
    t = d.with_threshold(d.score(held), 0.9)
    assert t.n_threshold == 40
    assert np.mean(d.score(held) > t.threshold) == pytest.approx(0.1, abs=0.03)
    back = FeatureDensity.from_dict(t.to_dict())
    np.testing.assert_array_equal(back.precision, t.precision)
    assert back.threshold == t.threshold and back.quantile == 0.9
    np.testing.assert_allclose(back.relative(held), d.score(held) / t.threshold)
    bad = {**t.to_dict(), "precision": [[1.0]]}
    with pytest.raises(ValueError, match="do not fit"):
        FeatureDensity.from_dict(bad, "x.ckpt")
    with pytest.raises(ValueError, match="unknown"):
        FeatureDensity.from_dict({**t.to_dict(), "colour": 1}, "x.ckpt")
    assert back.features == INPUTS
    old = {k: v for k, v in t.to_dict().items() if k != "features"}  # stored before the field
    assert FeatureDensity.from_dict(old).features == BOTTLENECK
    with pytest.raises(ValueError, match="features must be"):
        FeatureDensity.from_dict({**t.to_dict(), "features": "colours"}, "x.ckpt")
    with pytest.raises(ValueError, match="ID scores"):
        d.with_threshold(np.array([]))


def test_per_cell_scores_cover_the_grid():
    """Each grid cell gets its bottleneck cell's relative score (a 2^depth square shares one);
    a density fitted on the cells of the same sample scores them near its threshold."""
    from riskcvar.unfamiliar import cell_relative, cell_vectors

    net = tiny().eval()
    f, m, _, _ = inputs(1, 32, 32)
    sample = {"features": f[0], "mask": m[0]}
    x = cell_vectors(net, [sample, sample])
    c = net.backbone.encoder[-1].pconv.out_channels
    assert x.ndim == 2 and x.shape[1] == c
    d = FeatureDensity.fit(x)
    d = d.with_threshold(d.score(x), 0.5)
    r = cell_relative(net, d, sample)
    assert r.shape == (32, 32) and np.isfinite(r).all() and (r >= 0).all()
    stride = 2 ** len(net.backbone.encoder)
    assert (r[:stride, :stride] == r[0, 0]).all() and np.unique(r).size > 1
