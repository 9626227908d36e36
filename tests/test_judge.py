"""The judge: pooled joint-score skills as ``riskcvar.evaluate.pooled`` gives them, and a paired
bootstrap interval of the model - handcrafted difference that says which is better only when
the samples agree."""

import numpy as np
import pandas as pd
import pytest

from riskcvar.evaluate import pooled
from riskcvar.judge import bootstrap_difference, skill_differences


def _rows(rng, n=30, gain=0.2, noise=0.05):
    """Per-sample score sums of a model ``gain`` better than the handcrafted map, on average."""
    out = []
    for alpha in (0.1, 0.5, 0.9, 0.95):
        for i in range(n):
            den = rng.uniform(1, 2)
            hand = den * rng.uniform(0.4, 0.6)
            model = hand * (1 - gain + noise * rng.standard_normal())
            for method, num in (("model", model), ("handcrafted", hand)):
                out.append({"split": "worlds", "method": method, "env": "SA", "sample": i,
                            "alpha": alpha, "fz_num": num, "fz_den": den})  # fmt: skip
    return pd.DataFrame(out)


def test_skills_are_the_pooled_ones_and_the_interval_holds_the_difference():
    rows = _rows(np.random.default_rng(0))
    got = skill_differences(rows)
    table = pooled(rows.assign(n_known=1, n_below=0, n_below_rand=0, var_r2_num=0, var_r2_den=1,
                               cvar_r2_num=0, cvar_r2_den=1, n_oracle=0, truth_above_cvar=0,
                               **{c: 0.0 for c in ("var_oracle_mae", "cvar_oracle_mae",
                                                   "var_oracle_noise", "cvar_oracle_noise")}),
                   ["split", "method", "alpha"])  # fmt: skip
    for _, r in got.iterrows():
        want = table[(table["method"] == "model") & np.isclose(table["alpha"], r["alpha"])]
        assert r["skill"] == pytest.approx(float(want["fz_skill"].iloc[0]))
        assert r["lo"] < r["difference"] < r["hi"] and r["lo"] > 0  # clearly better
    assert len(got) == 4 and set(got["n_samples"]) == {30}


def test_a_worse_model_and_a_tie_read_as_such():
    rng = np.random.default_rng(1)
    worse = skill_differences(_rows(rng, gain=-0.2))
    assert (worse["hi"] < 0).all()
    tie = skill_differences(_rows(rng, gain=0.0, noise=0.2))
    assert ((tie["lo"] < 0) & (tie["hi"] > 0)).any()


def test_pooled_over_alpha_sums_each_samples_scores_over_0_1_to_0_9():
    rows = _rows(np.random.default_rng(2))
    got = skill_differences(rows, by=["split"]).iloc[0]
    part = rows[rows["alpha"] <= 0.9]
    sums = part.groupby("method")[["fz_num", "fz_den"]].sum()
    want = 1 - sums.loc["model", "fz_num"] / sums.loc["model", "fz_den"]
    assert got["skill"] == pytest.approx(want) and got["n_samples"] == 30


def test_the_bootstrap_is_seeded_and_needs_two_samples():
    terms = np.random.default_rng(3).uniform(0.5, 1.5, (20, 4))
    assert bootstrap_difference(terms) == bootstrap_difference(terms)
    assert np.isnan(bootstrap_difference(terms[:1])[2])
