"""Per-sample evaluation rows against the metric functions and oracle values."""

import numpy as np
import pytest

from riskcvar.evaluate import METRIC_COLUMNS, RiskReference, sample_metrics, sample_terms
from riskcvar.metrics import cvar_r2, implied_alpha, var_r2
from riskcvar.risk import empirical_cvar, empirical_var

ALPHAS = (0.1, 0.5, 0.9)


def _data(seed=0, k=6, h=5, w=7):
    rng = np.random.default_rng(seed)
    labels = rng.beta(0.5, 2.0, size=(k, h, w))
    labels[0, 0, 0] = np.nan  # one draw saw nothing here
    mask = rng.uniform(size=(h, w)) > 0.2
    return labels, mask, RiskReference.from_labels(rng.beta(0.5, 2.0, (50, h, w)), None, ALPHAS)


def test_rows_match_the_metric_functions_pooled_over_draws():
    labels, mask, ref = _data()
    a = np.asarray(ALPHAS)
    var = np.stack([np.full(mask.shape, v) for v in (0.05, 0.2, 0.6)])
    cvar = var + 0.1
    out = sample_metrics(labels, mask, var, cvar, a, ref)
    assert set(METRIC_COLUMNS) <= set(out)
    known = mask[None] & np.isfinite(labels)
    for i, alpha in enumerate(ALPHAS):
        vb, cb = ref.at(np.array([alpha]))
        r = np.where(np.isfinite(labels), labels, 0)
        assert out["implied_alpha"][i] == pytest.approx(implied_alpha(r, var[i], known))
        assert out["var_r2"][i] == pytest.approx(var_r2(r, var[i], alpha, vb[0], known))
        assert out["cvar_r2"][i] == pytest.approx(
            cvar_r2(r, var[i], cvar[i], alpha, vb[0], cb[0], known)
        )
    assert out["n_known"][0] == known.sum()
    terms = sample_terms(labels, mask, var, cvar, a, ref)  # what validation pools
    assert set(terms) == {"n_known", "n_below", "var_r2_num", "var_r2_den", "cvar_r2_num",
                          "cvar_r2_den"}  # fmt: skip
    for key, value in terms.items():
        np.testing.assert_array_equal(value, out[key], err_msg=key)


def test_oracle_errors_vanish_for_the_empirical_risk_of_the_draws():
    labels, mask, ref = _data(1)
    labels[0, 0, 0] = 0.3  # all draws finite here
    a = np.asarray(ALPHAS)
    var = np.stack([empirical_var(labels, x, axis=0) for x in ALPHAS])
    cvar = np.stack([empirical_cvar(labels, x, axis=0) for x in ALPHAS])
    out = sample_metrics(labels, mask, var, cvar, a, ref, truth=np.zeros(mask.shape))
    np.testing.assert_allclose(out["var_oracle_mae"], 0, atol=1e-12)
    np.testing.assert_allclose(out["cvar_oracle_mae"], 0, atol=1e-12)
    assert (out["truth_above_cvar"] == 0).all()  # truth 0 never exceeds a CVaR >= 0
    wrong = sample_metrics(labels, mask, var + 0.1, cvar, a, ref)
    np.testing.assert_allclose(wrong["var_oracle_mae"], 0.1, atol=1e-12)


def test_empty_mask_gives_nan_and_shape_errors_are_clear():
    labels, mask, ref = _data(2)
    a = np.asarray(ALPHAS)
    var = np.zeros((3, *mask.shape))
    out = sample_metrics(labels, np.zeros_like(mask), var, var, a, ref)
    assert np.isnan(out["implied_alpha"]).all() and np.isnan(out["var_r2"]).all()
    with pytest.raises(ValueError, match="do not match"):
        sample_metrics(labels, mask, var[:2], var[:2], a, ref)
