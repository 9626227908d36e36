"""Calibrated where it has never been: recalibrate alpha on a held-out environment's first samples.

    riskcvar-study calibration logs/sweeps/ood [--out outputs/calibration]

For every finished leave-one-environment-out run under SWEEP_DIR (``.hydra/config.yaml`` with
``data.holdout`` and ``data.root``, ``checkpoints/last.ckpt``, ``metrics.parquet``): the
held-out environment's samples in time order (world, time), the model run at
``CALIBRATION_GRID``; for n = 5, 10, 20 an isotonic calibration (``riskcvar.calibrate``) on the
first n samples, tested on the rest against the uncalibrated model on the same samples (at
n = 10 also the map fitted on those test samples themselves: the best any alpha map does) --
pooled randomized implied alpha and CVaR error against the K draws (``cvar_oracle_mae``) at the
evaluation alphas -- and adaptive conformal inference along the whole traverse (the running
implied alpha). Writes ``summary.md``, ``rows.parquet`` (one row per env x n x alpha),
``online.parquet``, ``calibration.png``, ``online.png`` and the fitted files
``<ENV>_n<n>.json``.
"""

from __future__ import annotations

import logging
from pathlib import Path

import matplotlib
import numpy as np
import pandas as pd
from tqdm import tqdm

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from riskcvar.alpha import EVAL_ALPHAS
from riskcvar.calibrate import (
    ACI_STEP,
    CALIBRATION_GRID,
    REFINEMENTS,
    Calibration,
    adaptive_alphas,
    calibrate_samples,
    implied_at,
    randomized_terms,
    running_mean,
)
from riskcvar.data.datamodule import SampleSet
from riskcvar.data.store import Dataset
from riskcvar.deploy.predictor import Checkpoint, load_checkpoint
from riskcvar.evaluate import TIE_TOLERANCE, RiskReference, pooled, sample_metrics
from riskcvar.io.files import atomic_path, atomic_write_text
from riskcvar.studies.sweep import BAR_ALPHAS, sweep_runs
from riskcvar.training.val_calibration import sample_var, sample_var_cvar

log = logging.getLogger("calibration")
N_CALIBRATION = (5, 10, 20)
#: The n the acceptance bar is read at; the study also fits the map on that n's test samples
#: themselves there (``IN_SAMPLE``): the best any alpha map can do, so a miss it shares is the
#: model's, not too few samples' or a change along the traverse.
N_BAR = 10
IN_SAMPLE = "in-sample map"


def study_environment(
    ckpt: Checkpoint,
    data: Dataset,
    env: str,
    out: Path,
    gamma: float = ACI_STEP,
    n_calibration: tuple[int, ...] = N_CALIBRATION,
    refinements: int = REFINEMENTS,
    in_sample_at: int = N_BAR,
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Rows (env, n, method, alpha, pooled metrics) and the online curve of one environment
    (``IN_SAMPLE`` rows at n = ``in_sample_at``)."""
    rows = data.manifest.reset_index(drop=True)
    order = rows.index[rows["environment"] == env]
    order = rows.loc[order].sort_values(["world", "time"]).index.to_numpy()
    grid = np.asarray(CALIBRATION_GRID)
    targets = np.asarray(EVAL_ALPHAS)
    idx = [CALIBRATION_GRID.index(a) for a in EVAL_ALPHAS]
    items = SampleSet(data, order)  # the network's inputs (with the handcrafted mu, sigma)
    below, known, samples, labelled, before = [], [], [], [], []
    ref = None
    for j in tqdm(range(len(order)), desc=f"{env}: model at {len(grid)} alphas", leave=False):
        s = items[j]  # read once, kept: every fit and test below runs the model on it again
        labels, mask = s["labels"].numpy(), s["mask"][0].numpy()
        var, cvar = sample_var_cvar(ckpt.net, s, grid)
        b, n = randomized_terms(labels, mask, var, grid, TIE_TOLERANCE)
        below.append(b)
        known.append(n)
        if ref is None:  # the R2s' reference is not reported here; any labels do
            ref = RiskReference.from_labels(labels, mask, EVAL_ALPHAS)
        samples.append(s)
        labelled.append((labels, mask))
        before.append(_metrics(s, var[idx], cvar[idx], targets, ref))
    below, known = np.stack(below), np.asarray(known)

    def fit(fit_on: np.ndarray, source: str) -> Calibration:
        return calibrate_samples(
            lambda j, a: sample_var(ckpt.net, samples[int(fit_on[j])], a),
            [labelled[j] for j in fit_on], TIE_TOLERANCE,
            source=source, grid=grid, refinements=refinements,
            first=(below[fit_on], known[fit_on]),
        )  # fmt: skip

    def scored(model_alphas: np.ndarray, test: np.ndarray, desc: str) -> list[pd.DataFrame]:
        frames = []
        for j in tqdm(test, desc=desc, leave=False):
            var, cvar = sample_var_cvar(ckpt.net, samples[int(j)], model_alphas)
            frames.append(_metrics(samples[j], var, cvar, targets, ref))
        return frames

    out_rows = []
    for n_cal in n_calibration:
        if n_cal >= len(order):
            log.warning("%s: %d samples, too few to calibrate on %d and test", env, len(order),
                        n_cal)  # fmt: skip
            continue
        test = np.arange(n_cal, len(order))
        cal = fit(np.arange(n_cal), f"{env}: first {n_cal} samples")
        cal.save(out / f"{env}_n{n_cal}.json")
        maps = {"uncalibrated": targets, f"n={n_cal}": np.asarray(cal(targets))}
        frames = {
            "uncalibrated": [before[j] for j in test],
            f"n={n_cal}": scored(maps[f"n={n_cal}"], test, f"{env}: calibrated on {n_cal}"),
        }
        if n_cal == in_sample_at:  # the best any alpha map can do on these test samples
            best = fit(test, f"{env}: its {len(test)} test samples")
            maps[IN_SAMPLE] = np.asarray(best(targets))
            frames[IN_SAMPLE] = scored(maps[IN_SAMPLE], test, f"{env}: {IN_SAMPLE}")
        for method, f in frames.items():
            # the model's curve at alpha'(t): the implied alpha if ties were spread over the
            # model's own alphas (what the online methods use); implied_alpha_rand is the
            # metric of record
            fine = implied_at(np.tile(maps[method], (len(test), 1)), grid, below[test],
                              known[test])  # fmt: skip
            p = pooled(pd.concat(f), ["alpha"]).assign(
                env=env, n_calibration=n_cal, method=method, n_test=len(test),
                implied_alpha_fine=(fine * known[test, None]).sum(0) / known[test].sum(),
            )  # fmt: skip
            out_rows.append(p)
    with atomic_path(out / f"{env}_curves.npz") as tmp:
        np.savez(tmp, below=below, known=known, alphas=grid)
    return pd.concat(out_rows) if out_rows else pd.DataFrame(), online_curves(
        env, below, known, gamma
    )


def online_curves(env: str, below: np.ndarray, known: np.ndarray, gamma: float) -> pd.DataFrame:
    """ACI along the traverse (refitted base map, and plain ACI): alpha' and implied per step."""
    targets, frames = np.asarray(EVAL_ALPHAS), []
    for method, refit in (("refit + ACI", True), ("ACI", False)):
        used, implied = adaptive_alphas(targets, CALIBRATION_GRID, below, known, gamma, refit)
        n = len(known)
        frames.append(pd.DataFrame({
            "env": env, "method": method, "step": np.repeat(np.arange(1, n + 1), len(targets)),
            "alpha": np.tile(targets, n), "model_alpha": used.ravel(),
            "implied": implied.ravel(), "running_implied": running_mean(implied).ravel(),
        }))  # fmt: skip
    return pd.concat(frames, ignore_index=True)


def _metrics(s, var, cvar, alphas, ref) -> pd.DataFrame:
    """The metrics rows of a ``SampleSet`` item's predictions."""
    truth = s["truth"][0].numpy() if "truth" in s else None
    m = sample_metrics(s["labels"].numpy(), s["mask"][0].numpy(), var, cvar, alphas, ref, truth)
    return pd.DataFrame({"alpha": alphas, **m})


def summary(rows: pd.DataFrame, online: pd.DataFrame) -> str:
    """The markdown tables: |implied - alpha| (max and mean over 0.1..0.9) and CVaR error."""
    bar = rows[rows["alpha"].round(4).isin(np.round(BAR_ALPHAS, 4))].copy()
    bar["err"] = (bar["implied_alpha_rand"] - bar["alpha"]).abs()
    bar["err_fine"] = (bar["implied_alpha_fine"] - bar["alpha"]).abs()
    t = bar.groupby(["env", "n_calibration", "method"]).agg(
        n_test=("n_test", "first"), max_err=("err", "max"), mean_err=("err", "mean"),
        max_err_fine=("err_fine", "max"), mean_err_fine=("err_fine", "mean"),
        cvar_oracle_mae=("cvar_oracle_mae", "mean"),
    ).reset_index()  # fmt: skip
    lines = ["## Batch recalibration on the first n samples, tested on the rest", "",
             "|implied alpha - alpha| (randomized) over alpha 0.1..0.9 -- `err`: the calibrated "
             "model scored as the runs' metrics.parquet; `err_fine`: the model's curve at "
             "alpha'(alpha), ties spread over the model's own alphas -- and the CVaR error "
             "against the K draws (mean over those alphas), on the same test samples:",
             ""]  # fmt: skip
    lines.append(t.to_markdown(index=False, floatfmt=".3f"))
    for col, what in (("implied_alpha_rand", "the metric of record"),
                      ("implied_alpha_fine", "the model's curve at alpha'")):  # fmt: skip
        per_alpha = bar.pivot_table(index=["env", "n_calibration", "method"], columns="alpha",
                                    values=col)  # fmt: skip
        lines += ["", f"Randomized implied alpha per alpha ({what}):", "",
                  per_alpha.to_markdown(floatfmt=".3f")]  # fmt: skip
    o = online[online["alpha"].round(4).isin(np.round(BAR_ALPHAS, 4))]
    at = o[o["step"].isin([10, 20, 40])].copy()
    at["err"] = (at["running_implied"] - at["alpha"]).abs()
    ot = at.groupby(["env", "method", "step"])["err"].max().unstack()
    last = o[o["step"] == o.groupby("env")["step"].transform("max")].copy()
    last["err"] = (last["running_implied"] - last["alpha"]).abs()
    ot["whole traverse"] = last.groupby(["env", "method"])["err"].max()
    lines += ["", "## Online: adaptive conformal inference", "",
              "max over alpha 0.1..0.9 of |running implied alpha - alpha| (the model's curve at "
              "alpha') after a "
              "number of samples:", "", ot.to_markdown(floatfmt=".3f")]  # fmt: skip
    return "\n".join(lines) + "\n"


def figures(rows: pd.DataFrame, online: pd.DataFrame, out: Path) -> None:
    envs = sorted(rows["env"].unique())
    fig, axes = plt.subplots(1, len(envs), figsize=(3.2 * len(envs), 3.2), squeeze=False)
    for ax, env in zip(axes[0], envs, strict=True):
        r = rows[rows["env"] == env]
        unc = r[(r["method"] == "uncalibrated") & (r["n_calibration"] == r["n_calibration"].min())]
        ax.plot(unc["alpha"], unc["implied_alpha_rand"], "k--", label="uncalibrated")
        for n_cal, g in r[r["method"].str.startswith("n=")].groupby("n_calibration"):
            ax.plot(g["alpha"], g["implied_alpha_rand"], marker=".", label=f"n = {n_cal}")
        best = r[r["method"] == IN_SAMPLE]
        ax.plot(best["alpha"], best["implied_alpha_rand"], "k:", label=IN_SAMPLE)
        ax.plot([0, 1], [0, 1], color="0.7", lw=0.8)
        ax.set(title=f"{env} held out", xlabel="alpha", xlim=(0, 1), ylim=(0, 1))
    axes[0, 0].set_ylabel("implied alpha (ties at random)")
    axes[0, 0].legend(fontsize=7)
    fig.tight_layout()
    with atomic_path(out / "calibration.png") as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)
    envs = sorted(online["env"].unique())
    fig, axes = plt.subplots(1, len(envs), figsize=(3.2 * len(envs), 3.2), squeeze=False)
    for ax, env in zip(axes[0], envs, strict=True):
        o = online[(online["env"] == env) & (online["method"] == "refit + ACI")]
        for a in (0.1, 0.5, 0.9):
            g = o[np.isclose(o["alpha"], a)]
            ax.plot(g["step"], g["running_implied"], label=f"alpha {a}")
            ax.axhline(a, color="0.7", lw=0.8)
        ax.set(title=f"{env}: refit + ACI", xlabel="samples along the traverse", ylim=(0, 1))
    axes[0, 0].set_ylabel("running implied alpha")
    axes[0, 0].legend(fontsize=7)
    fig.tight_layout()
    with atomic_path(out / "online.png") as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)


def study(
    sweep: Path,
    out: Path,
    n: tuple[int, ...] = N_CALIBRATION,
    refinements: int = REFINEMENTS,
    gamma: float = ACI_STEP,
    reuse: bool = False,
    in_sample_at: int = N_BAR,
    threads: int = 1,
    atom_snap: float | None = None,
) -> str:
    """The study over every finished holdout run of ``sweep`` into ``out``; returns the summary.
    ``reuse``: an environment's model outputs already under ``out`` are read, not recomputed;
    ``atom_snap``: test the runs with this ``model.atom_snap`` instead of their own."""
    runs = sweep_runs(sweep, out, threads)
    rows, online = [], []
    for run, env, root in runs:
        cache = out / f"{env}_rows.parquet", out / f"{env}_online.parquet"
        curves = out / f"{env}_curves.npz"
        if reuse and cache[0].is_file() and curves.is_file():
            log.info("%s: %s held out, the model's outputs of an earlier run reused", run.name, env)
            r = pd.read_parquet(cache[0])
            with np.load(curves) as z:
                o = online_curves(env, z["below"], z["known"], gamma)
        else:
            log.info("%s: %s held out, data %s", run.name, env, root)
            ckpt = load_checkpoint(run / "checkpoints/last.ckpt")
            if atom_snap is not None:
                ckpt.net.atom_snap = atom_snap
            r, o = study_environment(ckpt, Dataset(root, verify=False), env, out, gamma,
                                     tuple(n), refinements,
                                     in_sample_at)  # fmt: skip
            r = r.assign(run_dir=str(run))
            with atomic_path(cache[0]) as tmp:
                r.to_parquet(tmp)
            with atomic_path(cache[1]) as tmp:
                o.to_parquet(tmp)
        rows.append(r)
        online.append(o)
    rows_df, online_df = pd.concat(rows, ignore_index=True), pd.concat(online, ignore_index=True)
    with atomic_path(out / "rows.parquet") as tmp:
        rows_df.to_parquet(tmp)
    with atomic_path(out / "online.parquet") as tmp:
        online_df.to_parquet(tmp)
    text = summary(rows_df, online_df)
    atomic_write_text(out / "summary.md", text)
    figures(rows_df, online_df, out)
    return text
