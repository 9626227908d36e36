"""Risk measures against numpy's quantile, Monte Carlo and hand-computed atoms."""

import numpy as np
import pytest
import torch

from riskcvar.risk import (
    empirical_cvar,
    empirical_var,
    empirical_var_cvar,
    gaussian_cvar,
    gaussian_var,
    pinball,
    project_onto_support,
    ru_cvar_score,
)


@pytest.mark.parametrize("alpha", [0.0, 0.05, 0.3, 0.5, 0.9, 0.95, 1.0])
def test_empirical_var_is_inverted_cdf_quantile(alpha):
    x = np.random.default_rng(1).normal(size=(37, 4))
    expected = np.quantile(x, alpha, axis=0, method="inverted_cdf")
    np.testing.assert_allclose(empirical_var(x, alpha, axis=0), expected)


def test_per_element_alpha_and_axis():
    x = np.random.default_rng(2).uniform(size=(3, 5, 50))
    alpha = np.linspace(0.1, 0.9, 15).reshape(3, 5)
    got = empirical_var(x, alpha, axis=-1)
    for i in range(3):
        for j in range(5):
            assert got[i, j] == np.quantile(x[i, j], alpha[i, j], method="inverted_cdf")


def test_torch_matches_numpy():
    x = np.random.default_rng(3).gamma(2.0, size=(8, 6, 7))
    alpha = np.random.default_rng(4).uniform(size=(6, 7))
    for fn in (empirical_var, empirical_cvar):
        got = fn(torch.from_numpy(x), torch.from_numpy(alpha), axis=0)
        assert isinstance(got, torch.Tensor)
        np.testing.assert_allclose(got.numpy(), fn(x, alpha, axis=0), rtol=1e-12)


def test_cvar_with_atoms_is_the_tail_mean():
    # 80% zeros and 20% ones: CVaR_0.5 is the mean of the top half = 0.4. The naive
    # E[R | R >= VaR] with VaR = 0 would give the overall mean 0.2.
    x = np.array([0.0] * 8 + [1.0] * 2)
    assert empirical_var(x, 0.5) == 0.0
    assert empirical_cvar(x, 0.5) == pytest.approx(0.4)
    assert empirical_cvar(x, 1.0) == 1.0  # alpha = 1: the maximum
    assert empirical_cvar(x, 0.0) == pytest.approx(x.mean())


def test_exponential_cvar():
    x = np.random.default_rng(5).exponential(size=400_000)
    assert empirical_var(x, 0.9) == pytest.approx(np.log(10), abs=0.02)
    assert empirical_cvar(x, 0.9) == pytest.approx(1 + np.log(10), abs=0.02)


@pytest.mark.parametrize("alpha", [0.1, 0.5, 0.9, 0.95])
def test_gaussian_var_cvar_against_monte_carlo(alpha):
    mu, sigma = 0.3, 0.7
    x = np.random.default_rng(6).normal(mu, sigma, size=1_000_000)
    assert gaussian_var(mu, sigma, alpha) == pytest.approx(empirical_var(x, alpha), abs=5e-3)
    assert gaussian_cvar(mu, sigma, alpha) == pytest.approx(empirical_cvar(x, alpha), abs=5e-3)


def test_gaussian_cvar_multiplier_and_torch():
    assert gaussian_cvar(0.0, 1.0, 0.9) == pytest.approx(1.7550, abs=1e-4)
    mu, sigma = torch.zeros(2, 3), torch.ones(2, 3)
    alpha = torch.tensor([0.1, 0.5, 0.9])
    got = gaussian_var(mu, sigma, alpha)
    np.testing.assert_allclose(got[0].numpy(), [-1.2815516, 0.0, 1.2815516], atol=1e-6)
    # alpha = 0 and 1 are clamped: finite values, never NaN or inf
    assert np.isfinite(gaussian_var(0.0, 0.0, np.array([0.0, 1.0]))).all()
    assert torch.isfinite(gaussian_cvar(mu, sigma, torch.tensor([0.0, 1.0, 0.5]))).all()


def test_alpha_out_of_range():
    with pytest.raises(ValueError, match="alpha"):
        empirical_var(np.ones(3), 1.5)
    with pytest.raises(ValueError, match="alpha"):
        gaussian_cvar(torch.zeros(2), torch.ones(2), torch.tensor([-0.1, 0.5]))


def test_pinball_and_ru_score_hand_values():
    e = np.array([0.5, -0.5, 0.0])
    np.testing.assert_allclose(pinball(e, 0.9), [0.45, 0.05, 0.0])
    assert (pinball(np.array([-1.0, 2.0]), 0.3) >= 0).all()  # the paper's sign error fixed
    np.testing.assert_allclose(ru_cvar_score(np.array([1.0, 0.0]), 0.5, 0.9), [5.5, 0.5])


def test_handcrafted_var_cvar_is_the_gaussian_pair_projected_onto_the_support():
    from riskcvar.risk import gaussian_cvar, gaussian_var, handcrafted_var_cvar

    mu, sigma = np.array([0.0, 0.5, 0.98]), np.array([0.1, 0.2, 0.1])
    var, cvar = handcrafted_var_cvar(mu, sigma, 0.9)
    np.testing.assert_allclose(var, gaussian_var(mu, sigma, 0.9))
    np.testing.assert_allclose(cvar, gaussian_cvar(mu, sigma, 0.9))
    var, cvar = handcrafted_var_cvar(mu, sigma, 0.9, (0.0, 1.0))
    assert (
        var.max() <= 1.0 and cvar[2] == 1.0 and cvar[1] == pytest.approx(0.5 + 0.2 * 1.7550, 1e-3)
    )
    tv, tc = handcrafted_var_cvar(torch.tensor(mu), torch.tensor(sigma), 0.9, (0.0, 1.0))
    np.testing.assert_allclose(tv.numpy(), var) and np.testing.assert_allclose(tc.numpy(), cvar)


def test_composable_inverse_normal_cdf_is_within_1e_6_of_the_exact_one():
    """The Phi^-1 that ONNX graphs use (Giles' single-precision erfinv), on a fine grid of the
    clamped alpha range, in float32 torch and in numpy."""
    from scipy.special import ndtri

    from riskcvar.risk import ALPHA_MAX, ndtri_composable

    a = np.linspace(1.0 - ALPHA_MAX, ALPHA_MAX, 100_001)
    want = ndtri(a)
    a32 = torch.tensor(a, dtype=torch.float32)
    got_torch = ndtri_composable(a32).double().numpy()
    assert np.abs(got_torch - ndtri(a32.double().numpy())).max() < 1e-6  # at the rounded alphas
    assert np.abs(ndtri_composable(a) - want).max() < 1e-6
    assert ndtri_composable(np.float64(0.5)) == 0.0
    # both branches matter: w = -log(4a(1 - a)) passes 5 near a = 0.0034 and 0.9966
    assert np.abs(ndtri_composable(np.array([0.003, 0.004])) - ndtri([0.003, 0.004])).max() < 1e-6


@pytest.mark.parametrize("as_torch", [False, True])
def test_the_atom_snap_puts_a_var_near_0_or_1_on_the_atom(as_torch):
    from riskcvar.risk import handcrafted_var_cvar

    var = np.array([-0.1, 0.0, 0.03, 0.06, 0.0601, 0.5, 0.9399, 0.94, 0.99, 1.2])
    cvar = np.array([0.0, 0.02, 0.05, 0.07, 0.07, 0.6, 0.95, 0.95, 0.995, 1.3])
    v, c = (torch.tensor(var), torch.tensor(cvar)) if as_torch else (var, cvar)
    sv, sc = project_onto_support(v, c, (0.0, 1.0), atom_snap=0.06)
    sv, sc = np.asarray(sv), np.asarray(sc)
    np.testing.assert_allclose(sv, [0, 0, 0, 0, 0.0601, 0.5, 0.9399, 1, 1, 1])
    np.testing.assert_allclose(sc, [0, 0.02, 0.05, 0.07, 0.07, 0.6, 0.95, 1, 1, 1])
    assert (sc >= sv).all()
    plain_v, plain_c = project_onto_support(v, c, (0.0, 1.0))  # no snap: the clamp only
    np.testing.assert_allclose(np.asarray(plain_v), np.clip(var, 0, 1))
    np.testing.assert_allclose(np.asarray(plain_c), np.clip(cvar, 0, 1))
    same = project_onto_support(v, c, None, atom_snap=0.06)
    np.testing.assert_allclose(np.asarray(same[0]), var)
    hv, hc = handcrafted_var_cvar(np.full(3, 0.05), np.full(3, 0.0), 0.5, (0.0, 1.0), 0.06)
    np.testing.assert_allclose(hv, 0.0)
    np.testing.assert_allclose(hc, 0.05)


def test_the_pair_from_one_sort_is_the_two_functions():
    rng = np.random.default_rng(0)
    x = rng.random((8, 3, 5))
    a = rng.random((3, 5))
    var, cvar = empirical_var_cvar(x, a)
    assert np.array_equal(var, empirical_var(x, a)) and np.array_equal(cvar, empirical_cvar(x, a))
    t = torch.as_tensor(x)
    tv, tc = empirical_var_cvar(t, torch.as_tensor(a), axis=0)
    assert np.array_equal(tv.numpy(), var) and np.allclose(tc.numpy(), cvar)
