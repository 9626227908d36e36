"""The fallback blend: the model's pair at weight 0, the handcrafted one at 1, CVaR >= VaR in
between; a monotone rule that recovers a known switch; Hedge online, which learns what the
rule cannot; the fallback study (``riskcvar.studies.fallback_blend``) and ``riskcvar-fallback``
on a tiny two-run sweep."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from riskcvar.commands.fallback import main as fallback_main
from riskcvar.fallback import (
    HEDGE_PRIOR,
    HEDGE_RATES,
    WEIGHT_GRID,
    FallbackRule,
    blend,
    blend_error,
    fit_rule,
    hedge,
    load_rule,
    mixture_weight,
    rule_error,
    weight_errors,
    weight_scores,
)
from riskcvar.metrics import fz_terms
from riskcvar.studies import fallback_blend as study


def _pair(rng, shape):
    var = rng.uniform(0, 1, shape).astype(np.float32)
    return var, np.minimum(var + rng.uniform(0, 0.5, shape).astype(np.float32), 1.0)


def test_blend_ends_and_consistency():
    rng = np.random.default_rng(0)
    model, hand = _pair(rng, (3, 8, 8)), _pair(rng, (3, 8, 8))
    for got, want in zip(blend(model, hand, 0.0), model, strict=True):
        np.testing.assert_array_equal(got, want)
    for got, want in zip(blend(model, hand, 1.0), hand, strict=True):
        np.testing.assert_allclose(got, want, atol=1e-7)
    w = rng.uniform(0, 1, (3, 8, 8))  # per cell
    var, cvar = blend(model, hand, w)
    assert var.dtype == np.float32 and (cvar >= var - 1e-7).all()
    assert ((var >= 0) & (cvar <= 1)).all()
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        blend(model, hand, 1.5)


def test_weight_scores_are_the_judges_score_of_each_blend():
    """At each weight the mean joint score over draws and known cells is what
    ``riskcvar.metrics.fz_terms`` sums for that blend; a draw that saw nothing adds nothing;
    and a rule fitted on those curves leans on the map that scores better."""
    rng = np.random.default_rng(3)
    alphas = np.array([0.1, 0.5, 0.9])
    draws = rng.beta(0.5, 3.0, (6, 40))
    draws[0, :5] = np.nan
    good = (np.quantile(draws[1:], alphas, axis=0),) * 2
    good = (good[0], np.maximum(good[0] + 0.05, good[1]))
    bad = _pair(rng, (3, 40))
    got = weight_scores(bad, good, draws, alphas)
    assert got.shape == (len(WEIGHT_GRID), 3)
    known = np.isfinite(draws)
    r = np.where(known, draws, 0.0)[:, None]
    for i in (0, len(WEIGHT_GRID) // 2, len(WEIGHT_GRID) - 1):
        var, cvar = blend(bad, good, WEIGHT_GRID[i])
        num, _ = fz_terms(r, var[None], cvar[None], alphas[None, :, None], 0.0, 0.0,
                          known[:, None], (0, 2))  # fmt: skip
        np.testing.assert_allclose(got[i], num / known.sum(), rtol=1e-6)
    assert (got[-1] < got[0]).all()  # the good pair, at weight 1, scores better
    rule = fit_rule(tuple(alphas), np.ones(4), np.stack([got] * 4), np.full(4, 40))
    assert (rule.weight(1.0, alphas) > 0.9).all()


def test_rule_is_monotone_in_the_score_and_round_trips(tmp_path):
    rule = FallbackRule((0.1, 0.9), (0.0, 1.0), (2.0, 0.5), 10, "test")
    r = np.geomspace(0.01, 100, 50)
    for a in (0.05, 0.1, 0.5, 0.9, 0.95):
        w = rule.weight(r, a)
        assert (np.diff(w) >= 0).all() and ((w > 0) & (w < 1)).all()
    assert rule.weight(1.0, 0.1) == pytest.approx(0.5)
    alpha_image = np.linspace(0, 1, 16).reshape(4, 4)  # a spatial alpha: a weight per cell
    assert rule.weight(2.0, alpha_image).shape == (4, 4)
    assert load_rule(rule.save(tmp_path / "r.json")) == rule
    with pytest.raises(ValueError, match="slopes"):
        FallbackRule((0.5,), (0.0,), (-1.0,))
    (tmp_path / "bad.json").write_text(json.dumps({**rule.to_dict(), "alphas": [0.9, 0.1]}))
    with pytest.raises(ValueError, match=r"bad\.json.*increasing"):
        load_rule(tmp_path / "bad.json")
    rated = FallbackRule((0.5,), (0.0,), (1.0,), hedge_rate=40.0)
    assert load_rule(rated.save(tmp_path / "rated.json")).hedge_rate == 40.0
    old = {k: v for k, v in rated.to_dict().items() if k != "hedge_rate"}  # before the field
    assert FallbackRule.from_dict(old).hedge_rate == 0.0
    with pytest.raises(ValueError, match="hedge_rate"):
        FallbackRule.from_dict({**old, "hedge_rate": -1.0})


def test_fit_recovers_a_switch_from_model_to_handcrafted():
    """Familiar samples (r < 1): the model is right; unfamiliar ones (r > 1): the handcrafted
    map is. The fitted rule gives the model to the first and the handcrafted map to the
    second, and beats both constant weights."""
    rng = np.random.default_rng(1)
    n, p, alphas = 60, 50, (0.1, 0.5, 0.9)
    relative = np.exp(rng.uniform(-2, 2, n))
    curves = []
    for r in relative:
        oracle = rng.uniform(0, 1, (3, p))
        noise = rng.normal(0, 0.2, (3, p))
        model, hand = (oracle, oracle + noise) if r < 1 else (oracle + noise, oracle)
        curves.append(weight_errors(model, hand, oracle))
    curves = np.stack(curves)
    assert curves.shape == (n, len(WEIGHT_GRID), 3)
    cells = np.full(n, p)
    rule = fit_rule(alphas, relative, curves, cells)
    assert all(b > 0 for b in rule.slopes)
    w = np.stack([rule.weight(relative, a) for a in alphas], axis=-1)
    assert (w[relative < 0.5] < 0.2).all() and (w[relative > 2] > 0.8).all()
    groups = np.zeros(n)
    fitted = rule_error(w, curves, cells, groups)
    for const in (0.0, 1.0):
        assert (fitted < rule_error(np.full_like(w, const), curves, cells, groups) - 0.02).all()
    with pytest.raises(ValueError, match="do not match"):
        fit_rule(alphas, relative, curves[:, :, :2], cells)


def test_hedge_starts_at_the_prior_and_finds_the_better_expert():
    """The first sample gets the prior; an expert better on every sample takes the mass; the
    mixture's summed loss stays within Hedge's bound of the best expert's on random losses;
    unlabelled (NaN) samples change nothing."""
    rng = np.random.default_rng(2)
    n, a = 200, 3
    losses = rng.uniform(0, 1, (n, 3, a))
    losses[:, 1] *= 0.5  # the handcrafted map: better on average, not on every sample
    p = hedge(losses, 4.0)
    assert p.shape == losses.shape
    np.testing.assert_allclose(p.sum(axis=1), 1.0)
    np.testing.assert_allclose(p[0], np.broadcast_to(np.asarray(HEDGE_PRIOR)[:, None], (3, a)))
    assert (p[-20:, 1] > 0.9).all()
    mixed = (p * losses).sum(axis=(0, 1))
    best = losses.sum(axis=0).min(axis=0)
    eta = 4.0  # regret <= sqrt(T) (ln(1 / prior_j) / eta + eta) for losses in [0, 1]
    assert (mixed - best <= np.sqrt(n) * (np.log(1 / HEDGE_PRIOR[1]) / eta + eta)).all()
    assert (mixed - best < 0.05 * n).all()  # and far below it in practice
    gap = losses.copy()
    gap[5] = np.nan
    q = hedge(gap, 4.0)
    np.testing.assert_allclose(q[6], q[5])
    with pytest.raises(ValueError, match="rate"):
        hedge(losses, 0.0)
    with pytest.raises(ValueError, match="experts"):
        hedge(losses[:, :2], 4.0)


def test_online_blend_learns_where_the_rule_cannot():
    """A place where the model loses at every score while the rule (fitted elsewhere) keeps
    it: Hedge moves the weight to the handcrafted map within a few samples, and its summed
    error ends close to the handcrafted map's, far below the rule's."""
    rng = np.random.default_rng(3)
    n, p = 60, 40
    curves = []
    for _ in range(n):
        oracle = rng.uniform(0, 1, (3, p))
        model, hand = oracle + rng.normal(0, 0.2, (3, p)), oracle + rng.normal(0, 0.05, (3, p))
        curves.append(weight_errors(model, hand, oracle))
    curves = np.stack(curves)
    w_rule = np.full((n, 3), 0.05)
    w = np.stack([np.zeros_like(w_rule), np.ones_like(w_rule), w_rule], axis=1)  # (N, 3, A)
    losses = np.stack([blend_error(curves, w[:, j]) for j in range(3)], axis=1)
    probs = hedge(losses, HEDGE_RATES[3])
    w_online = mixture_weight(np.moveaxis(probs, 1, 0), w_rule)
    assert (w_online[:2] < 0.5).all() and (w_online[10:] > 0.95).all()
    err = blend_error(curves, w_online).sum(axis=0)
    hand_err, rule_err = losses[:, 1].sum(axis=0), losses[:, 2].sum(axis=0)
    assert (err < hand_err + 0.1 * (rule_err - hand_err)).all()


def _sweep(tmp_path, checkpoint, root, envs) -> None:
    for i, env in enumerate(envs):
        run = tmp_path / "sweep" / f"{i}_holdout-{env}"
        (run / ".hydra").mkdir(parents=True)
        (run / ".hydra" / "config.yaml").write_text(
            f"seed: 0\ndata:\n  holdout: {env}\n  root: {root}\n"
        )
        (run / "checkpoints").mkdir()
        (run / "checkpoints" / "last.ckpt").write_bytes(checkpoint.read_bytes())
        (run / "metrics.parquet").write_bytes(b"")


@pytest.mark.parametrize("per_cell", [False, True])
def test_fallback_study_on_two_runs(checkpoint, tiny_dataset, tmp_path, per_cell):
    """The tiny checkpoint (its grid is data=tiny's) over data=tiny with LC and SA held out:
    each run's rule is fitted on the other, and every blend's error lies between (at most
    the worse of) the model's and the handcrafted map's, sample by sample."""
    _sweep(tmp_path, checkpoint, tiny_dataset, ["LC", "SA"])
    out = tmp_path / "out"
    hedge_draws = None if per_cell else 2  # Hedge on 2 of the draws
    study.study(tmp_path / "sweep", out, per_cell=per_cell, hedge_draws=hedge_draws)
    for name in ("summary.md", "rule_LC.json", "rule_SA.json", "rule_all.json"):
        assert (out / name).is_file(), name
    assert load_rule(out / "rule_LC.json").source == "joint objective, runs SA"
    deployed = pd.read_parquet(out / "deployed.parquet")  # what riskcvar-report judges
    assert set(deployed["method"]) == {"deployed"} and set(deployed["split"]) == {"ood"}
    assert set(deployed["holdout"]) == {"LC", "SA"}
    assert (deployed["env"] == deployed["holdout"]).all()
    assert {p.rsplit("/", 1)[1] for p in deployed["run_dir"]} == {"0_holdout-LC", "1_holdout-SA"}
    rows = pd.read_parquet(out / "rows.parquet")
    assert set(rows["method"]) == {"model", "handcrafted", "blend", "online"}
    assert load_rule(out / "rule_all.json").hedge_rate in HEDGE_RATES
    assert (out / "online.png").stat().st_size > 0
    assert set(rows["holdout"]) == {"LC", "SA"} and set(rows["split"]) == {"id", "held out"}
    per = pd.read_parquet(out / "sample_rows.parquet").pivot_table(
        index=["holdout", "split", "sample", "alpha"], columns="method", values="cvar_oracle_mae"
    )
    worse = per[["model", "handcrafted"]].max(axis=1) + 1e-6
    assert len(per) and (per["blend"] <= worse).all() and (per["online"] <= worse).all()
    text = (out / "summary.md").read_text()
    assert "held out test samples" in text and ("per-cell" in text) == per_cell
    with pytest.raises(ValueError, match="2 draws"):  # one draw has no CVaR
        study.study(tmp_path / "sweep", out, hedge_draws=1)
    if not per_cell:  # riskcvar-fallback fits the deployed rule alone: rule_all's
        assert fallback_main([str(tmp_path / "sweep"), "-o", str(tmp_path / "rule"), "-q"]) == 0
        assert load_rule(tmp_path / "rule.json") == load_rule(out / "rule_all.json")
        argv = [str(tmp_path / "sweep"), "-o", str(tmp_path / "cvar"), "--objective", "cvar"]
        assert fallback_main([*argv, "-q"]) == 0  # the oracle CVaR error's rule: another one
        assert load_rule(tmp_path / "cvar.json").source.startswith("cvar objective")
