"""Recalibration of alpha: a known miscalibration recovered on synthetic data, a monotone map,
the file checked on load, and adaptive conformal inference along a stream."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from riskcvar.calibrate import (
    CALIBRATION_GRID,
    Calibration,
    CalibrationFileError,
    adaptive_alphas,
    compose,
    fit_calibration,
    load_calibration,
    randomized_terms,
    running_mean,
)
from riskcvar.evaluate import TIE_TOLERANCE


def _samples(n, rng, k=4, size=16, zeros=0.0):
    """Label draws i.i.d. U(0, 1) per cell, a share ``zeros`` of them exactly 0 (an atom)."""
    labels = rng.uniform(size=(n, k, size, size))
    labels[rng.uniform(size=labels.shape) < zeros] = 0.0
    return labels, np.ones((size, size))


def _miscalibrated_var(alpha, zeros=0.0):
    """The labels' quantile of level sqrt(alpha): asked 0.49, it gives the 0.7-quantile."""
    q = np.sqrt(np.asarray(alpha, np.float64))
    return np.clip((q - zeros) / (1 - zeros), 0.0, 1.0)  # the quantile of the atom + uniform


def _terms(labels, mask, alphas, var_of, cal=None):
    model_alphas = np.asarray(alphas) if cal is None else cal(np.asarray(alphas))
    var = np.broadcast_to(var_of(model_alphas)[:, None, None], (len(alphas), *mask.shape))
    out = [randomized_terms(lab, mask, var, alphas, TIE_TOLERANCE) for lab in labels]
    return np.stack([b for b, _ in out]), np.array([n for _, n in out])


@pytest.mark.parametrize("zeros", [0.0, 0.4])
def test_recalibration_recovers_a_known_miscalibration(zeros):
    rng = np.random.default_rng(0)
    labels, mask = _samples(10, rng, zeros=zeros)
    var_of = lambda a: _miscalibrated_var(a, zeros)  # noqa: E731
    below, n = _terms(labels, mask, CALIBRATION_GRID, var_of)
    before = below.sum(0) / n.sum()
    i = CALIBRATION_GRID.index(0.49)
    assert abs(before[i] - 0.7) < 0.03  # asked 0.49, it is the 0.7-quantile
    cal = fit_calibration(CALIBRATION_GRID, below, n)
    # the inverse of sqrt: alpha' = alpha^2 (above the atom; within it ties are spread evenly)
    t = np.array([0.3, 0.5, 0.7])
    t = t[t > zeros]
    np.testing.assert_allclose(cal(t), t**2, atol=0.03)
    test_labels, _ = _samples(10, rng, zeros=zeros)
    # scored on the fine grid: ties at random place R linearly between grid alphas
    below_t, n_t = _terms(test_labels, mask, CALIBRATION_GRID, var_of, cal)
    below_u, _ = _terms(test_labels, mask, CALIBRATION_GRID, var_of)
    targets = np.round(np.arange(0.1, 0.91, 0.1), 2)
    idx = [CALIBRATION_GRID.index(t) for t in targets]
    np.testing.assert_allclose(below_t.sum(0)[idx] / n_t.sum(), targets, atol=0.02)
    assert np.abs(below_u.sum(0)[idx] / n_t.sum() - targets).max() > 0.2  # it was far off


def test_map_is_monotone_even_for_a_noisy_curve():
    rng = np.random.default_rng(1)
    a = np.asarray(CALIBRATION_GRID)
    noisy = np.clip(a + rng.normal(0, 0.08, a.size), 0, 1)  # a non-monotone measured curve
    cal = fit_calibration(a, noisy[None] * 100, np.array([100.0]))
    m = np.asarray(cal.model_alphas)
    assert (np.diff(m) >= 0).all() and m.min() >= 0 and m.max() <= 1
    x = np.linspace(0, 1, 1001)
    assert (np.diff(cal(x)) >= 0).all() and cal(0.0) == 0.0 and cal(1.0) == 1.0


def test_identity_for_a_calibrated_model():
    rng = np.random.default_rng(2)
    labels, mask = _samples(8, rng)
    below, n = _terms(labels, mask, CALIBRATION_GRID, lambda a: np.asarray(a))
    cal = fit_calibration(CALIBRATION_GRID, below, n)
    np.testing.assert_allclose(cal.model_alphas, CALIBRATION_GRID, atol=0.03)


def test_applies_to_numbers_arrays_and_tensors():
    cal = Calibration((0.5,), (0.25,))
    assert cal(0.5) == pytest.approx(0.25) and cal(0.75) == pytest.approx(0.625)
    img = np.full((3, 3), 0.5, np.float32)
    assert cal(img).dtype == np.float32 and np.allclose(cal(img), 0.25)
    t = torch.full((1, 1, 2, 2), 0.5)
    assert torch.allclose(cal(t), torch.full_like(t, 0.25))


def test_file_round_trip(tmp_path):
    cal = Calibration((0.1, 0.5, 0.9), (0.05, 0.3, 0.8), n_samples=10, n_values=1234,
                      source="LC first 10")  # fmt: skip
    assert load_calibration(cal.save(tmp_path / "c.json")) == cal


@pytest.mark.parametrize(
    ("content", "message"),
    [
        ("not json", "not a JSON calibration file"),
        ("[1, 2]", "not a JSON object"),
        ('{"format": "other", "version": 1}', "'format'"),
        ('{"format": "riskcvar-calibration", "version": 7}', "unknown version"),
        ('{"format": "riskcvar-calibration", "version": 1, "alphas": [0.5]}', "'model_alphas'"),
        ('{"format": "riskcvar-calibration", "version": 1, "alphas": [0.5, 0.4],'
         ' "model_alphas": [0.1, 0.2]}', "strictly increasing"),
        ('{"format": "riskcvar-calibration", "version": 1, "alphas": [0.4, 0.5],'
         ' "model_alphas": [0.3, 0.2]}', "monotone"),
        ('{"format": "riskcvar-calibration", "version": 1, "alphas": [0.5],'
         ' "model_alphas": [1.5]}', r"in \[0, 1\]"),
        ('{"format": "riskcvar-calibration", "version": 1, "alphas": [0.5],'
         ' "model_alphas": [0.5], "colour": 1}', "unknown fields"),
    ],
)  # fmt: skip
def test_bad_files_give_a_clear_error(tmp_path, content, message):
    path = tmp_path / "bad.json"
    path.write_text(content)
    with pytest.raises(CalibrationFileError, match=message) as err:
        load_calibration(path)
    assert str(path) in str(err.value)


def test_missing_file():
    with pytest.raises(FileNotFoundError, match="no calibration file"):
        load_calibration("/nonexistent/c.json")


def test_adaptive_conformal_inference_meets_its_bound():
    """A stream whose miscalibration changes half way: ACI's running implied alpha obeys
    Gibbs and Candes' bound (max(a1, 1 - a1) + gamma) / (gamma T) at every T."""
    rng = np.random.default_rng(3)
    a = np.asarray(CALIBRATION_GRID)
    n = 200
    power = np.where(np.arange(n) < n // 2, 0.5, 2.0)  # sqrt, then square: both far off
    curves = np.clip(a[None] ** power[:, None] + rng.normal(0, 0.02, (n, a.size)), 0, 1)
    known = np.full(n, 50.0)
    targets = np.array([0.1, 0.5, 0.9])
    gamma = 0.05
    for refit, numerator in ((False, np.maximum(targets, 1 - targets) + gamma), (True, 1 + gamma)):
        used, implied = adaptive_alphas(targets, a, curves * 50, known, gamma, refit=refit)
        run = running_mean(implied)
        t = np.arange(1, n + 1)[:, None]
        assert (np.abs(run - targets) <= numerator / (gamma * t) + 1e-9).all()
        assert np.abs(run[-1] - targets).max() < 0.1
        assert (used[1:] != used[:-1]).any()
    _, implied_plain = adaptive_alphas(targets, a, curves * 50, known, gamma, refit=False)
    _, implied_refit = adaptive_alphas(targets, a, curves * 50, known, gamma, refit=True)
    assert np.abs(implied_plain[:20].mean(0) - targets).max() > 0.1  # plain ACI starts off
    # refitting on the samples so far is calibrated within a few samples
    assert np.abs(implied_refit[1:40].mean(0) - targets).max() < 0.05


def test_compose_is_the_composition():
    outer = Calibration((0.5,), (0.25,))
    inner = Calibration((0.2, 0.5, 0.8), (0.3, 0.6, 0.9))
    both = compose(outer, inner)
    x = np.array([0.2, 0.5, 0.8])
    np.testing.assert_allclose(both(x), outer(inner(x)))
    assert both.alphas == inner.alphas and (np.diff(both.model_alphas) >= 0).all()
