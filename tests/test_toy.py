"""The toy 1-D problem: exact risk formulas, a short fit, and the experiment script."""

import numpy as np
import pandas as pd
import pytest

from experiments import toy_1d
from riskcvar import toy
from riskcvar.risk import empirical_cvar


@pytest.mark.parametrize("x0", [-2.0, 0.0, 2.5])
def test_exact_var_cvar_match_monte_carlo(x0):
    rng = np.random.default_rng(0)
    y = toy.sample(np.full(400_000, x0), rng)
    for a in (0.1, 0.5, 0.9):
        # compare in probability: where the CDF is flat between modes the sample quantile is
        # noisy, but the share of samples below the exact VaR is not
        assert (y <= toy.exact_var(np.array([x0]), a)[0]).mean() == pytest.approx(a, abs=3e-3)
        assert toy.exact_cvar(np.array([x0]), a)[0] == pytest.approx(empirical_cvar(y, a), abs=0.01)


def test_short_fit_tracks_alpha_and_mean_fit_is_less_biased():
    alphas = np.array([0.3, 0.5, 0.8])
    rows = {fit: toy.evaluate(toy.train(toy.ToyConfig(fit=fit, steps=600), progress=False),
                              alphas, n=20_000)
            for fit in ("l1", "mean")}  # fmt: skip
    for r in rows["mean"]:
        assert abs(r["implied_alpha"] - r["alpha"]) < 0.05
    # at alpha = 0.3 the tail is bimodal: the L1 fit (a median) is far below the tail mean
    assert rows["mean"][0]["cvar_abs_err"] < 0.5 * rows["l1"][0]["cvar_abs_err"]


def test_experiment_script_writes_figure_and_table(tmp_path):
    mod = toy_1d
    mod.main(["--steps", "20", "--out", str(tmp_path)])
    assert (tmp_path / "toy_cvar.png").stat().st_size > 10_000
    table = pd.read_csv(tmp_path / "toy_table.csv")
    assert len(table) == len(mod.TABLE_ALPHAS)
    assert {"implied_alpha[l1]", "cvar_abs_err[mean]"} <= set(table.columns)
    assert (tmp_path / "toy_table.md").read_text().startswith("|   alpha |")
