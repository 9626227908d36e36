"""A fallback when unfamiliar: the blend of model and handcrafted maps, by a rule fitted elsewhere.

    riskcvar-study fallback logs/sweeps/ood [--out outputs/fallback] [--per-cell]

For every finished leave-one-environment-out run (``riskcvar.studies.sweep``): the run's training
feature density (``riskcvar.unfamiliar``: the one its checkpoint carries, else fitted here on its
training split, threshold the 0.95 quantile of its validation split), the relative score of every
test sample (ID test and the held-out environment), the model's and the handcrafted VaR / CVaR at
alpha 0.1 .. 0.9, and each sample's oracle CVaR error of the blend on
``riskcvar.fallback.WEIGHT_GRID``. The rule for a held-out environment is fitted on the *other*
runs' test samples (each run's ID and held-out sets weigh alike), so no reported number is fitted on
itself; ``rule_all.json`` is the rule fitted on every run (the one to deploy; ``riskcvar-fallback``
fits it alone). Online (``riskcvar.fallback.hedge``): along each test set in time order (world, then
time), Hedge mixes the model, the handcrafted map and the rule, learning from each sample's labels
once it is passed; its rate is fitted like the rule, on the other runs (with the rule fitted on
them) and stored in the rule file. ``--per-cell`` scores each grid cell instead (a density of the
training split's bottleneck cells, fitted here; the rule is fitted on bins of cells of like score).
Writes ``summary.md`` (per environment and alpha: oracle VaR / CVaR errors and randomized implied
alpha of model, handcrafted, blend and online blend, with the oracle's sampling error),
``rows.parquet`` (pooled rows), ``sample_rows.parquet`` (per sample), ``samples.parquet`` (scores
and weights), ``online.png`` (running CVaR error along each held-out environment) and the rules
``rule_<ENV>.json``.
"""

from __future__ import annotations

import logging
from dataclasses import replace
from pathlib import Path
from typing import NamedTuple

import matplotlib
import numpy as np
import pandas as pd
from omegaconf import OmegaConf
from tqdm import tqdm

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from riskcvar.calibrate import running_mean
from riskcvar.data.datamodule import SampleSet, split_rows
from riskcvar.data.store import Dataset
from riskcvar.deploy.predictor import load_checkpoint
from riskcvar.evaluate import RiskReference, empirical_risk, pooled, sample_metrics
from riskcvar.fallback import (
    HEDGE_RATES,
    OBJECTIVES,
    FallbackRule,
    blend,
    blend_error,
    fit_rule,
    hedge,
    mixture_weight,
    weight_errors,
    weight_scores,
)
from riskcvar.io.files import atomic_path, atomic_write_text
from riskcvar.judge import DEPLOYED, DEPLOYED_ROWS, OOD_SPLIT
from riskcvar.risk import handcrafted_var_cvar
from riskcvar.studies.sweep import BAR_ALPHAS, sweep_runs
from riskcvar.training.val_calibration import sample_var_cvar
from riskcvar.unfamiliar import cell_relative, sample_vector, training_density

log = logging.getLogger("fallback")
#: The test splits of a holdout run the rule is fitted on and judged on.
SPLITS = {"test_id": "id", "test_ood": "held out"}
METHODS = ("model", "handcrafted", "blend", "online")


#: Per-cell scores: the cells of a sample are pooled into bins of log relative score this wide
#: for the rule's fit (each bin one point of ``fit_rule``).
LOG_BIN = 0.5


class Bin(NamedTuple):
    """One point of the rule's fit: a sample's cells of like relative score, their
    (geometric) mean score, how many cells every draw knows, and the blend's loss on
    ``WEIGHT_GRID`` (W, A) per objective -- oracle CVaR error against all draws (``cvar``),
    against the draws Hedge learns from (``learn``), mean joint score (``joint``)."""

    relative: float
    cells: int
    cvar: np.ndarray
    learn: np.ndarray
    joint: np.ndarray


class Sample(NamedTuple):
    """One test sample on its P known cells: label draws (K, 1, P), truth (1, P) or None, the
    model's and the handcrafted (VaR, CVaR) (A, 1, P), the relative score per cell (P,) (one
    value for all with a per-sample score), and the fit's points: per bin of cells of like score,
    (relative score, cells every draw knows, oracle CVaR error of the blend on the weight grid
    (W, A), the same against the oracle of the draws Hedge learns from, mean joint score of the
    blend on the weight grid (W, A)). ``run`` is the run's held-out environment, ``env`` and
    ``row`` the sample's own environment and manifest row (the judge's sample keys)."""

    run: str
    split: str
    env: str
    row: int
    run_dir: str
    labels: np.ndarray
    truth: np.ndarray | None
    model: tuple[np.ndarray, np.ndarray]
    handcrafted: tuple[np.ndarray, np.ndarray]
    relative: np.ndarray
    bins: list[Bin]


def run_samples(
    run: Path,
    env: str,
    root: Path,
    alphas: np.ndarray,
    per_cell: bool = False,
    hedge_draws: int | None = None,
) -> list[Sample]:
    """The test samples of one holdout run in time order (world, then time), with their
    relative scores and blend curves (``per_cell``: a density of the bottleneck cells, fitted
    here, scores each grid cell; ``hedge_draws``: Hedge learns from the first this many label
    draws of a sample, default all)."""
    cfg = OmegaConf.load(run / ".hydra" / "config.yaml")
    seed = int(OmegaConf.select(cfg, "seed", default=0))
    ckpt = load_checkpoint(run / "checkpoints" / "last.ckpt")
    data = Dataset(root, verify=False)
    man = data.manifest
    held = man["heldout_world"].to_numpy(bool) if "heldout_world" in man else None
    splits = split_rows(man["environment"].to_numpy(), env, seed, heldout_world=held)
    if per_cell:
        density = training_density(ckpt.net, SampleSet(data, splits["train"]),
                                   SampleSet(data, splits["val"]), per_cell=True)  # fmt: skip
    else:
        density = ckpt.density or training_density(  # a checkpoint that carries none
            None, SampleSet(data, splits["train"]), SampleSet(data, splits["val"])
        )
    support = ckpt.net.support
    out = []
    for split in SPLITS:
        rows = np.asarray(splits[split])
        rows = rows[np.lexsort((man["time"].to_numpy()[rows], man["world"].to_numpy()[rows]))]
        items = SampleSet(data, rows)
        for i in tqdm(range(len(rows)), desc=f"{env}: {split} maps", leave=False):
            s = items[i]  # read once: the network's inputs and the labels
            known = s["mask"][0].numpy() > 0.5
            labels = s["labels"].numpy()[:, known][:, None]
            all_known = np.isfinite(labels[:, 0]).all(axis=0)
            if labels.shape[0] < 2 or not all_known.any():
                continue
            var, cvar = sample_var_cvar(ckpt.net, s, alphas)
            a = alphas[:, None]
            mu, sigma = (s[k][0].numpy()[known][None] for k in ("mu", "sigma"))
            hv, hc = handcrafted_var_cvar(mu, sigma, a, support)
            model = (var[:, known][:, None], cvar[:, known][:, None])
            hand = (hv[:, None].astype(np.float32), hc[:, None].astype(np.float32))
            draws = labels[:, 0, all_known].astype(np.float64)
            oracle = empirical_risk(draws, alphas)[1]
            learn = oracle
            if hedge_draws is not None:
                learn = empirical_risk(draws[:hedge_draws], alphas)[1]
            joint = (
                model[0][:, 0, all_known],
                model[1][:, 0, all_known],
                hand[0][:, 0, all_known],
                hand[1][:, 0, all_known],
            )
            if per_cell:  # unknown bottleneck cells (none under known grid cells): neutral
                r = np.nan_to_num(cell_relative(ckpt.net, density, s)[known], nan=1.0)
            else:
                x = sample_vector(ckpt.net, s, density.features)
                r = np.full(int(known.sum()), density.relative(x[None])[0])
            bins = []
            log_r = np.floor(np.log(np.maximum(r[all_known], 1e-12)) / LOG_BIN)
            for b in np.unique(log_r):
                sel = log_r == b
                m, h = model[1][:, 0, all_known][:, sel], hand[1][:, 0, all_known][:, sel]
                curve = weight_errors(m, h, oracle[:, sel])
                learn_curve = curve if learn is oracle else weight_errors(m, h, learn[:, sel])
                scores = weight_scores(
                    (joint[0][:, sel], joint[1][:, sel]),
                    (joint[2][:, sel], joint[3][:, sel]),
                    draws[:, sel],
                    alphas,
                )
                bins.append(Bin(float(np.exp(np.log(r[all_known][sel]).mean())),
                                int(sel.sum()), curve, learn_curve, scores))  # fmt: skip
            truth = s["truth"][0].numpy()[known][None] if "truth" in s else None
            out.append(Sample(env, split, str(man["environment"].iloc[rows[i]]), int(rows[i]),
                              str(run), labels, truth, model, hand, r, bins))  # fmt: skip
    return out


def fit_samples_rule(
    fit: list[Sample], alphas: tuple[float, ...], objective: str = OBJECTIVES[0]
) -> FallbackRule:
    """The rule (and its Hedge rate) fitted on the samples ``fit``, minimising ``objective``
    (``riskcvar.fallback.OBJECTIVES``)."""
    if objective not in OBJECTIVES:
        raise ValueError(f"objective {objective!r}: not one of {', '.join(OBJECTIVES)}")
    points = [(s, b.relative, b.cells, getattr(b, objective)) for s in fit for b in s.bins]
    rule = fit_rule(
        alphas,
        np.array([r for _, r, _, _ in points]),
        np.stack([c for _, _, _, c in points]),
        np.array([n for _, _, n, _ in points]),
        np.array([f"{s.run}/{s.split}" for s, *_ in points]),
        source=f"{objective} objective, runs " + ", ".join(sorted({s.run for s in fit})),
    )
    return replace(rule, hedge_rate=fit_rate(fit, rule))


def fit_rules(
    samples: list[Sample], alphas: tuple[float, ...], objective: str = OBJECTIVES[0]
) -> dict[str, FallbackRule]:
    """Per run, the rule fitted on the other runs' samples; ``all``: on every run's."""
    rules = {}
    for target in [*sorted({s.run for s in samples}), "all"]:
        fit = [s for s in samples if s.run != target]
        if not fit:
            log.warning("%s: no other run to fit its rule on", target)
            continue
        rules[target] = fit_samples_rule(fit, alphas, objective)
    return rules


def expert_losses(samples: list[Sample], rule: FallbackRule) -> np.ndarray:
    """The oracle CVaR error (N, 3, A) of the model, the handcrafted map and the rule's blend
    on every sample (its bins pooled by cells), against the oracle of the draws Hedge learns
    from."""
    alphas = np.asarray(rule.alphas)
    out = np.zeros((len(samples), 3, alphas.size))
    for i, s in enumerate(samples):
        for b in s.bins:
            r, n, curve = b.relative, b.cells, b.learn
            w_rule = rule.weight(r, alphas)[None]
            w = np.stack([np.zeros_like(w_rule), np.ones_like(w_rule), w_rule])  # (3, 1, A)
            out[i] += n * blend_error(curve[None], w)[:, 0]
        out[i] /= _cells(s)
    return out


def _cells(s: Sample) -> int:
    """The cells every draw knows in a sample (its bins')."""
    return max(sum(b.cells for b in s.bins), 1)


def sequences(samples: list[Sample]) -> dict[tuple[str, str], list[int]]:
    """The samples' indices per (run, split), in time order: the traverses Hedge runs along."""
    out: dict[tuple[str, str], list[int]] = {}
    for i, s in enumerate(samples):
        out.setdefault((s.run, s.split), []).append(i)
    return out


def online_probabilities(samples: list[Sample], losses: np.ndarray, rate: float) -> np.ndarray:
    """Hedge's probabilities (N, 3, A) of every sample from its ``expert_losses``, each
    sequence learning on its own."""
    out = np.empty_like(losses)
    for idx in sequences(samples).values():
        out[idx] = hedge(losses[idx], rate)
    return out


def online_errors(samples: list[Sample], rule: FallbackRule, p: np.ndarray) -> np.ndarray:
    """The oracle CVaR error (N, A) of the online blend of every sample (bins pooled)."""
    alphas = np.asarray(rule.alphas)
    out = np.zeros((len(samples), alphas.size))
    for i, s in enumerate(samples):
        for b in s.bins:
            r, n, curve = b.relative, b.cells, b.cvar
            w = mixture_weight(p[i], rule.weight(r, alphas))
            out[i] += n * blend_error(curve[None], w[None])[0]
        out[i] /= _cells(s)
    return out


def fit_rate(samples: list[Sample], rule: FallbackRule) -> float:
    """Hedge's eta from ``HEDGE_RATES`` minimising the online blend's CVaR error on
    ``samples`` (mean over alphas of the mean over (run, split) of the pooled error), with
    ``rule`` (fitted on these samples) as its third expert."""
    cells = np.array([_cells(s) for s in samples], np.float64)
    losses = expert_losses(samples, rule)  # the same for every rate
    best, best_err = HEDGE_RATES[0], np.inf
    for rate in HEDGE_RATES:
        err = online_errors(samples, rule, online_probabilities(samples, losses, rate))
        per_group = [(err[idx] * cells[idx, None]).sum(0) / max(cells[idx].sum(), 1e-12)
                     for idx in sequences(samples).values()]  # fmt: skip
        mean = float(np.mean(per_group))
        if mean < best_err:
            best, best_err = rate, mean
    return best


def evaluate(samples: list[Sample], rules: dict[str, FallbackRule], alphas: np.ndarray):
    """Per-sample metric rows of the four methods (the blends with their run's rule)."""
    rows, weights = [], []
    ref = RiskReference.from_labels(samples[0].labels, None, tuple(alphas))  # R2s unreported
    online = {}
    for run, rule in rules.items():
        idx = [i for i, s in enumerate(samples) if s.run == run]
        if idx:
            mine = [samples[i] for i in idx]
            p = online_probabilities(mine, expert_losses(mine, rule), rule.hedge_rate)
            online.update(zip(idx, p, strict=True))
    for i, s in enumerate(tqdm(samples, desc="metrics", leave=False)):
        rule = rules.get(s.run)
        maps = {"model": s.model, "handcrafted": s.handcrafted}
        if rule is not None:
            w = rule.weight(s.relative[None, None], alphas[:, None, None])  # (A, 1, P)
            maps["blend"] = blend(s.model, s.handcrafted, w)
            w_online = mixture_weight(online[i][..., None, None], w)
            maps["online"] = blend(s.model, s.handcrafted, w_online)
            r = float(np.median(s.relative))
            weights.append({"holdout": s.run, "split": SPLITS[s.split], "sample": i,
                            "relative_score": r,
                            **{f"w_{a:g}": float(x) for a, x in zip(alphas, w.mean(axis=(1, 2)),
                                                                    strict=True)},
                            **{f"online_w_{a:g}": float(x) for a, x in
                               zip(alphas, w_online.mean(axis=(1, 2)), strict=True)}})  # fmt: skip
        mask = np.ones(s.labels.shape[1:], np.float32)
        for method, (var, cvar) in maps.items():
            m = sample_metrics(s.labels, mask, var, cvar, alphas, ref, s.truth)
            rows.append(pd.DataFrame({"holdout": s.run, "split": SPLITS[s.split], "sample": i,
                                      "env": s.env, "row": s.row, "run_dir": s.run_dir,
                                      "method": method, "alpha": alphas, **m}))  # fmt: skip
    return pd.concat(rows, ignore_index=True), pd.DataFrame(weights)


def summary(table: pd.DataFrame, rules: dict[str, FallbackRule], per_cell: bool = False) -> str:
    """Markdown: per held-out environment and alpha, the three methods side by side."""
    score = "per-cell" if per_cell else "per-sample"
    lines = [f"## Fallback when unfamiliar: blend of model and handcrafted by a {score} score, "
             "rule fitted on the other runs", "",
             "Oracle CVaR / VaR error against the K draws (mean over the cells every draw knows) "
             "and randomized implied alpha; `noise` / `VaR noise` the oracle's own sampling "
             "error (bootstrap of the K draws); `bar` (`bar online`): blend (online blend) "
             "CVaR error <= min(model, handcrafted) + noise. The online blend is Hedge over "
             "model, handcrafted map and rule along each test set in time order.",
             ""]  # fmt: skip
    for split, part in table.groupby("split", sort=False):
        wide = part.pivot_table(index=["holdout", "alpha"], columns="method",
                                values=["cvar_oracle_mae", "var_oracle_mae",
                                        "implied_alpha_rand", "cvar_oracle_noise",
                                        "var_oracle_noise"])  # fmt: skip
        out = pd.DataFrame(index=wide.index)
        for method in METHODS:
            out[f"CVaR err {method}"] = wide["cvar_oracle_mae"][method]
        out["noise"] = wide["cvar_oracle_noise"]["model"]
        best = np.minimum(out["CVaR err model"], out["CVaR err handcrafted"])
        for method, col in (("blend", "bar"), ("online", "bar online")):
            out[col] = np.where(out[f"CVaR err {method}"] <= best + out["noise"], "met", "missed")
        for method in METHODS:
            out[f"VaR err {method}"] = wide["var_oracle_mae"][method]
        out["VaR noise"] = wide["var_oracle_noise"]["model"]
        for method in METHODS:
            out[f"implied {method}"] = wide["implied_alpha_rand"][method]
        lines += [f"### {split} test samples", "", out.to_markdown(floatfmt=".3f"), ""]
    lines += ["### Rules (w = sigmoid(a + b log(score / threshold)); Hedge's eta)", ""]
    for name, rule in rules.items():
        lines.append(f"- {name} ({rule.source}): a = {list(rule.intercepts)}, "
                     f"b = {list(rule.slopes)}, eta = {rule.hedge_rate:g}")  # fmt: skip
    return "\n".join(lines) + "\n"


def figure(rows: pd.DataFrame, out: Path, alpha: float = 0.9) -> None:
    """``online.png``: the running mean CVaR error at ``alpha`` of the four methods along each
    held-out environment's samples in time order."""
    part = rows[(rows["split"] == SPLITS["test_ood"]) & np.isclose(rows["alpha"], alpha)]
    envs = sorted(part["holdout"].unique())
    if not envs:
        return
    fig, axes = plt.subplots(1, len(envs), figsize=(3.2 * len(envs), 3.2), squeeze=False)
    for ax, env in zip(axes[0], envs, strict=True):
        e = part[part["holdout"] == env]
        for method in METHODS:
            g = e[e["method"] == method].sort_values("sample")
            ax.plot(np.arange(1, len(g) + 1), running_mean(g["cvar_oracle_mae"].to_numpy()),
                    label=method)  # fmt: skip
        ax.set(title=f"{env} held out", xlabel="samples in time order")
    axes[0, 0].set_ylabel(f"running mean CVaR error, alpha {alpha:g}")
    axes[0, 0].legend(fontsize=7)
    fig.tight_layout()
    with atomic_path(out / "online.png") as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)


def study_samples(
    sweep: Path,
    out: Path,
    per_cell: bool = False,
    hedge_draws: int | None = None,
    threads: int = 1,
) -> list[Sample]:
    """Every test sample of every finished holdout run of ``sweep``, scored and run
    (``run_samples``)."""
    if hedge_draws is not None and hedge_draws < 2:
        raise ValueError(f"hedge_draws {hedge_draws}: an empirical CVaR needs at least 2 draws")
    runs = sweep_runs(sweep, out, threads)
    alphas = np.asarray(BAR_ALPHAS)
    return [s for run in runs for s in run_samples(*run, alphas, per_cell, hedge_draws)]


def deployed_rows(rows: pd.DataFrame) -> pd.DataFrame:
    """The blend's metric rows on each run's held-out environment, as the job writes them
    (method ``deployed``, split ``ood``, the sample's manifest row, the run's directory):
    ``riskcvar-report`` judges them as the deployed map (``riskcvar.report.ood``)."""
    part = rows[(rows["method"] == "blend") & (rows["split"] == SPLITS["test_ood"])]
    return (
        part.drop(columns="sample")
        .rename(columns={"row": "sample"})
        .assign(method=DEPLOYED, split=OOD_SPLIT)
    )


def fit_deployed_rule(
    sweep: Path, out: Path, threads: int = 1, objective: str = OBJECTIVES[0]
) -> FallbackRule:
    """The rule to deploy (``riskcvar-fallback``): fitted on every run's test samples
    (``fit_rules``' ``all``), minimising ``objective``, written to ``out``."""
    samples = study_samples(sweep, Path(out).parent, threads=threads)
    rule = fit_samples_rule(samples, tuple(BAR_ALPHAS), objective)
    rule.save(out)
    return rule


def study(
    sweep: Path,
    out: Path,
    per_cell: bool = False,
    hedge_draws: int | None = None,
    threads: int = 1,
    objective: str = OBJECTIVES[0],
) -> str:
    """The fallback study of every finished holdout run of ``sweep`` into ``out`` (the rules,
    ``summary.md``, the tables, ``deployed.parquet`` and ``online.png``); returns the
    summary."""
    samples = study_samples(sweep, out, per_cell, hedge_draws, threads)
    alphas = np.asarray(BAR_ALPHAS)
    rules = fit_rules(samples, tuple(BAR_ALPHAS), objective)
    for name, rule in rules.items():
        rule.save(out / f"rule_{name}.json")
    rows, weights = evaluate(samples, rules, alphas)
    table = pooled(rows, ["split", "holdout", "method", "alpha"])
    with atomic_path(out / "rows.parquet") as tmp:
        table.to_parquet(tmp)
    with atomic_path(out / "sample_rows.parquet") as tmp:
        rows.to_parquet(tmp)
    with atomic_path(out / "samples.parquet") as tmp:
        weights.to_parquet(tmp)
    with atomic_path(out / DEPLOYED_ROWS) as tmp:
        deployed_rows(rows).to_parquet(tmp, index=False)
    figure(rows, out)
    text = summary(table, rules, per_cell)
    atomic_write_text(out / "summary.md", text)
    return text
