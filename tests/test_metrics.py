"""Metrics: hand values, sklearn's D2 pinball score, degenerate data gives NaN."""

import numpy as np
import pytest
from sklearn.metrics import d2_pinball_score

from riskcvar.metrics import constant_risk, cvar_r2, implied_alpha, randomized_below, var_r2
from riskcvar.risk import empirical_cvar, empirical_var


def test_implied_alpha_hand_values():
    r = np.array([[0.1, 0.5, 0.9, 0.3]])
    v = np.full_like(r, 0.5)
    assert implied_alpha(r, v) == 0.75
    assert implied_alpha(r, v, mask=np.array([[1, 1, 1, 0]])) == pytest.approx(2 / 3)


@pytest.mark.parametrize("alpha", [0.1, 0.5, 0.9])
def test_var_r2_equals_sklearn_d2_pinball(alpha):
    rng = np.random.default_rng(0)
    x = rng.uniform(size=500)
    y = x + rng.gamma(2.0, 0.1 * (1 + x))
    pred = x + 0.2
    vbar = np.quantile(y, alpha, method="averaged_inverted_cdf")
    expected = d2_pinball_score(y, pred, alpha=alpha)
    assert var_r2(y, pred, alpha, vbar) == pytest.approx(expected, rel=1e-10)


def test_cvar_r2_zero_for_constants_and_one_for_perfect_score():
    rng = np.random.default_rng(1)
    r = rng.uniform(size=(4, 8, 8))
    vbar, cbar = constant_risk(r, 0.7)
    assert cvar_r2(r, vbar, cbar, 0.7, vbar, cbar) == pytest.approx(0.0)
    # A "prediction" equal to the per-pixel score has zero error: R2 = 1.
    v = r - 0.01
    c = v + np.maximum(r - v, 0) / (1 - 0.7)
    assert cvar_r2(r, v, c, 0.7, vbar, cbar) == pytest.approx(1.0)


def test_per_sample_axis():
    rng = np.random.default_rng(2)
    r = rng.uniform(size=(3, 5, 5))
    v = np.full_like(r, 0.5)
    per = implied_alpha(r, v, axis=(1, 2))
    assert per.shape == (3,)
    np.testing.assert_allclose(per, [(r[i] <= 0.5).mean() for i in range(3)])
    assert var_r2(r, v, 0.5, 0.4, axis=(1, 2)).shape == (3,)


def test_degenerate_data_gives_nan_not_an_exception():
    r = np.full((2, 4, 4), 0.3)
    assert np.isnan(var_r2(r, r, 0.5, 0.3))  # labels equal to the constant: den = 0
    assert np.isnan(cvar_r2(r, r, r, 0.5, 0.3, 0.3))
    empty = np.zeros_like(r)
    assert np.isnan(implied_alpha(r, r, mask=empty))
    per = var_r2(
        r, r + 0.1, 0.5, 0.2, mask=np.stack([np.ones((4, 4)), np.zeros((4, 4))]), axis=(1, 2)
    )
    assert np.isfinite(per[0]) and np.isnan(per[1])
    vbar, cbar = constant_risk(r, np.array([0.5, 0.9]), mask=empty)
    assert np.isnan(vbar).all() and np.isnan(cbar).all()


def test_constant_risk_matches_empirical():
    rng = np.random.default_rng(3)
    labels = rng.beta(0.5, 3.0, size=(6, 10, 10))
    mask = rng.uniform(size=labels.shape) > 0.2
    alphas = np.array([0.05, 0.1, 0.5, 0.9, 0.95])
    vbar, cbar = constant_risk(labels, alphas, mask)
    flat = labels[mask]
    for a, vb, cb in zip(alphas, vbar, cbar, strict=True):
        assert vb == empirical_var(flat, a)
        assert cb == pytest.approx(empirical_cvar(flat, a), rel=1e-12)


def test_randomized_implied_alpha_is_alpha_for_true_quantiles_of_costs_with_an_atom():
    # half the mass exactly at 0 (a flat floor), the rest uniform on (0, 1)
    rng = np.random.default_rng(4)
    r = np.where(rng.uniform(size=200_000) < 0.5, 0.0, rng.uniform(size=200_000))
    alphas = np.array([0.05, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 0.95])
    true_var = np.maximum(2 * (alphas - 0.5), 0.0)  # VaR_a = 0 up to a = 0.5
    var = np.broadcast_to(true_var[:, None], (alphas.size, r.size))
    paper = (r[None] <= var).mean(axis=1)
    rand = randomized_below(r[None], var, alphas, tol=1e-9, alpha_axis=0).mean(axis=1)
    assert paper[1] == pytest.approx(0.5, abs=0.01)  # the paper's: 0.5 at alpha = 0.1
    np.testing.assert_allclose(rand, alphas, atol=0.03)
    # a deterministic cell predicted exactly: the tie spans every alpha
    det = randomized_below(np.zeros((1, 1)), np.zeros((alphas.size, 1)), alphas, 0.01, 0)
    np.testing.assert_allclose(det[:, 0], alphas)
    # no ties: the strict indicator
    strict = randomized_below(np.array([[0.5]]), np.array([[0.2], [0.9]]), [0.1, 0.9], 0.01, 0)
    assert strict[:, 0].tolist() == [0.0, 1.0]


def _weighted_risk(x: np.ndarray, w: np.ndarray, alpha: float) -> tuple[float, float]:
    """VaR (inf{z: F(z) >= a}) and Rockafellar-Uryasev CVaR of a weighted discrete law."""
    order = np.argsort(x)
    x, w = x[order], w[order]
    var = float(x[np.searchsorted(np.cumsum(w), alpha - 1e-12)])
    return var, var + float(np.sum(w * np.maximum(x - var, 0.0))) / (1 - alpha)


def _costs_with_atoms() -> tuple[np.ndarray, np.ndarray]:
    """46 % exactly 0, 32 % exactly 1, the rest Beta(2, 3) on (0, 1) by quadrature."""
    from scipy.stats import beta

    grid = (np.arange(2000) + 0.5) / 2000
    dens = beta(2, 3).pdf(grid)
    x = np.concatenate([[0.0, 1.0], grid])
    w = np.concatenate([[0.46, 0.32], 0.22 * dens / dens.sum()])
    return x, w


@pytest.mark.parametrize("law", ["atoms", "beta"])
@pytest.mark.parametrize("alpha", [0.1, 0.5, 0.7, 0.9])
def test_fz_score_expectation_is_lowest_at_the_true_pair(law, alpha):
    from scipy.stats import beta

    from riskcvar.risk import fz_score

    if law == "atoms":
        x, w = _costs_with_atoms()
    else:
        x = (np.arange(4000) + 0.5) / 4000
        w = beta(2, 5).pdf(x)
        w = w / w.sum()
    v0, c0 = _weighted_risk(x, w, alpha)

    def expected(v: float, c: float) -> float:
        return float(np.sum(w * fz_score(x, np.float64(v), np.float64(c), alpha)))

    best = expected(v0, c0)
    assert np.isfinite(best)
    for dv, dc in (
        [(d, 0) for d in (-0.1, -0.03, 0.03, 0.1)]
        + [(0, d) for d in (-0.1, -0.03, 0.03, 0.1)]
        + [(0.05, 0.05), (-0.05, 0.05), (0.05, -0.05)]
    ):
        v, c = v0 + dv, c0 + dc
        if (v, c) != (v0, c0):
            assert expected(v, c) > best, (dv, dc)
    # the all-lethal map wins only where it is the truth (with 32 % at 1, VaR_a = 1 for a > 0.68)
    if (v0, c0) != (1.0, 1.0):
        assert expected(1.0, 1.0) > best


def test_fz_score_is_zero_only_for_a_perfect_pair_and_skill_is_relative():
    from riskcvar.metrics import fz_skill
    from riskcvar.risk import fz_score

    rng = np.random.default_rng(3)
    r = rng.choice([0.0, 1.0, 0.3], size=(4, 16, 16))
    assert np.allclose(fz_score(r, r, r, 0.6), 0.0)
    v, c = rng.uniform(size=(2, 4, 16, 16))
    assert (fz_score(r, v, np.maximum(c, v), 0.6) >= 0).all()
    vbar, cbar = constant_risk(r, 0.6)
    assert fz_skill(r, vbar, cbar, 0.6, vbar, cbar) == pytest.approx(0.0)
    assert fz_skill(r, r, r, 0.6, vbar, cbar) == pytest.approx(1.0)
    assert fz_skill(r, np.ones_like(r), np.ones_like(r), 0.6, vbar, cbar) < 1.0
