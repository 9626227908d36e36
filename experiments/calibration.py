"""Calibrated where it has never been: recalibrate alpha on a held-out environment's first samples.

    python experiments/calibration.py logs/sweeps/ood [--out outputs/calibration]

For every finished leave-one-environment-out run under SWEEP_DIR (``.hydra/config.yaml`` with
``data.holdout`` and ``data.root``, ``checkpoints/last.ckpt``, ``metrics.parquet``): the
held-out environment's samples in time order (world, time), the model run at
``CALIBRATION_GRID``; for n = 5, 10, 20 an isotonic calibration (``riskcvar.calibrate``) on the
first n samples, tested on the rest against the uncalibrated model on the same samples --
pooled randomized implied alpha and CVaR error against the K draws (``cvar_oracle_mae``) at the
evaluation alphas -- and adaptive conformal inference along the whole traverse (the running
implied alpha). Writes ``summary.md``, ``rows.parquet`` (one row per env x n x alpha),
``online.parquet``, ``calibration.png``, ``online.png`` and the fitted files
``<ENV>_n<n>.json``.
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

import matplotlib
import numpy as np
import pandas as pd
import torch
from omegaconf import OmegaConf
from tqdm import tqdm

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from riskcvar.alpha import EVAL_ALPHAS
from riskcvar.calibrate import (
    ACI_STEP,
    CALIBRATION_GRID,
    REFINEMENTS,
    adaptive_alphas,
    calibrate_samples,
    implied_at,
    randomized_terms,
    running_mean,
)
from riskcvar.data.store import Dataset
from riskcvar.deploy.predictor import Checkpoint, load_checkpoint
from riskcvar.evaluate import TIE_TOLERANCE, RiskReference, pooled, sample_metrics

log = logging.getLogger("calibration")
N_CALIBRATION = (5, 10, 20)
#: The alphas the acceptance bar is read at (0.1 .. 0.9).
BAR_ALPHAS = tuple(a for a in EVAL_ALPHAS if 0.1 - 1e-9 <= a <= 0.9 + 1e-9)
CHUNK = 33  # alphas per forward pass


def finished_runs(sweep: Path) -> list[tuple[Path, str, Path]]:
    """(run dir, held-out environment, dataset root) of every finished holdout run."""
    runs = []
    for cfg_path in sorted(sweep.rglob(".hydra/config.yaml")):
        run = cfg_path.parent.parent
        cfg = OmegaConf.load(cfg_path)
        holdout = OmegaConf.select(cfg, "data.holdout")
        if not holdout:
            continue
        if not (run / "metrics.parquet").is_file() or not (run / "checkpoints/last.ckpt").is_file():
            log.warning("%s: not finished (no metrics.parquet / last.ckpt), skipped", run)
            continue
        runs.append((run, str(holdout), Path(OmegaConf.select(cfg, "data.root"))))
    return runs


def sweep_runs(
    p: argparse.ArgumentParser, args: argparse.Namespace
) -> list[tuple[Path, str, Path]]:
    """The study scripts' common start: logging, ``--threads`` torch threads, the sweep's
    finished holdout runs (exit 2 without any) and ``--out`` made."""
    logging.basicConfig(level=logging.INFO, format="%(name)s: %(message)s")
    torch.set_num_threads(args.threads)
    runs = finished_runs(args.sweep)
    if not runs:
        p.exit(2, f"{p.prog}: error: no finished holdout run under {args.sweep}\n")
    args.out.mkdir(parents=True, exist_ok=True)
    return runs


@torch.no_grad()
def model_var_cvar(
    ckpt: Checkpoint, sample: dict[str, np.ndarray], alphas: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The checkpoint's VaR and CVaR (A, H, W) of one stored sample at constant ``alphas``."""
    f = torch.from_numpy(sample["features"].astype(np.float32))[None]
    m = torch.from_numpy(sample["known"].astype(np.float32))[None, None]
    vox = torch.from_numpy(sample["voxels"].astype(np.float32))[None] if ckpt.net.needs_voxels \
        else None  # fmt: skip
    out_v, out_c = [], []
    for i in range(0, len(alphas), CHUNK):
        a = torch.as_tensor(alphas[i : i + CHUNK], dtype=torch.float32)
        n = len(a)
        alpha = a.view(n, 1, 1, 1).expand(n, 1, *f.shape[2:])
        v, c = ckpt.net.var_cvar(f.expand(n, -1, -1, -1), m.expand(n, -1, -1, -1), alpha,
                                 None if vox is None else vox.expand(n, -1, -1, -1))  # fmt: skip
        out_v.append(v[:, 0].numpy())
        out_c.append(c[:, 0].numpy())
    return np.concatenate(out_v), np.concatenate(out_c)


def study_environment(
    ckpt: Checkpoint,
    data: Dataset,
    env: str,
    out: Path,
    gamma: float = ACI_STEP,
    n_calibration: tuple[int, ...] = N_CALIBRATION,
    refinements: int = REFINEMENTS,
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Rows (env, n, method, alpha, pooled metrics) and the online curve of one environment."""
    rows = data.manifest.reset_index(drop=True)
    order = rows.index[rows["environment"] == env]
    order = rows.loc[order].sort_values(["world", "time"]).index.to_numpy()
    grid = np.asarray(CALIBRATION_GRID)
    targets = np.asarray(EVAL_ALPHAS)
    idx = [CALIBRATION_GRID.index(a) for a in EVAL_ALPHAS]
    below, known, samples, before = [], [], [], []
    ref = None
    for i in tqdm(order, desc=f"{env}: model at {len(grid)} alphas", leave=False):
        s = data[int(i)]
        var, cvar = model_var_cvar(ckpt, s, grid)
        b, n = randomized_terms(s["labels"], s["known"], var, grid, TIE_TOLERANCE)
        below.append(b)
        known.append(n)
        if ref is None:  # the R2s' reference is not reported here; any labels do
            ref = RiskReference.from_labels(s["labels"], s["known"], EVAL_ALPHAS)
        samples.append(s)
        before.append(_metrics(s, var[idx], cvar[idx], targets, ref))
    below, known = np.stack(below), np.asarray(known)
    out_rows = []
    for n_cal in n_calibration:
        if n_cal >= len(order):
            log.warning("%s: %d samples, too few to calibrate on %d and test", env, len(order),
                        n_cal)  # fmt: skip
            continue
        cal = calibrate_samples(
            lambda j, a: model_var_cvar(ckpt, samples[j], a)[0],
            [(s["labels"], s["known"]) for s in samples[:n_cal]], TIE_TOLERANCE,
            source=f"{env}: first {n_cal} samples", grid=grid, refinements=refinements,
            first=(below[:n_cal], known[:n_cal]),
        )  # fmt: skip
        cal.save(out / f"{env}_n{n_cal}.json")
        test = range(n_cal, len(order))
        model_alphas = np.asarray(cal(targets))
        after = []
        for j in tqdm(test, desc=f"{env}: calibrated on {n_cal}", leave=False):
            var, cvar = model_var_cvar(ckpt, samples[j], model_alphas)
            after.append(_metrics(samples[j], var, cvar, targets, ref))
        # the model's curve at alpha'(t): the implied alpha if ties were spread over the model's
        # own alphas (what the online methods use); implied_alpha_rand is the metric of record
        fine = {"uncalibrated": implied_at(np.tile(targets, (len(test), 1)), grid, below[n_cal:],
                                           known[n_cal:]),
                f"n={n_cal}": implied_at(np.tile(model_alphas, (len(test), 1)), grid,
                                         below[n_cal:], known[n_cal:])}  # fmt: skip
        for method, frames in (("uncalibrated", [before[j] for j in test]),
                               (f"n={n_cal}", after)):  # fmt: skip
            p = pooled(pd.concat(frames), ["alpha"]).assign(
                env=env, n_calibration=n_cal, method=method, n_test=len(test),
                implied_alpha_fine=(fine[method] * known[n_cal:, None]).sum(0)
                / known[n_cal:].sum(),
            )  # fmt: skip
            out_rows.append(p)
    np.savez(out / f"{env}_curves.npz", below=below, known=known, alphas=grid)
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
    truth = s["truth"].astype(np.float32) if "truth" in s else None
    m = sample_metrics(s["labels"].astype(np.float32), s["known"], var, cvar, alphas, ref, truth)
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
        for n_cal, g in r[r["method"] != "uncalibrated"].groupby("n_calibration"):
            ax.plot(g["alpha"], g["implied_alpha_rand"], marker=".", label=f"n = {n_cal}")
        ax.plot([0, 1], [0, 1], color="0.7", lw=0.8)
        ax.set(title=f"{env} held out", xlabel="alpha", xlim=(0, 1), ylim=(0, 1))
    axes[0, 0].set_ylabel("implied alpha (ties at random)")
    axes[0, 0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "calibration.png", dpi=110)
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
    fig.savefig(out / "online.png", dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("sweep", type=Path, help="a leave-one-environment-out sweep directory")
    p.add_argument("--out", type=Path, default=Path("outputs/calibration"))
    p.add_argument("--n", type=int, nargs="+", default=list(N_CALIBRATION),
                   help="calibration set sizes (default 5 10 20)")  # fmt: skip
    p.add_argument("--refinements", type=int, default=REFINEMENTS,
                   help="rounds of refitting the calibrated model (calibrate.compose)")  # fmt: skip
    p.add_argument("--gamma", type=float, default=ACI_STEP, help="ACI step size")
    p.add_argument("--reuse", action="store_true",
                   help="reuse an environment's results already under --out")  # fmt: skip
    p.add_argument("--threads", type=int, default=1, help="torch threads")
    p.add_argument("--atom-snap", type=float, default=None,
                   help="test the runs with this model.atom_snap instead of their own")  # fmt: skip
    args = p.parse_args(argv)
    runs = sweep_runs(p, args)
    rows, online = [], []
    for run, env, root in runs:
        cache = args.out / f"{env}_rows.parquet", args.out / f"{env}_online.parquet"
        curves = args.out / f"{env}_curves.npz"
        if args.reuse and cache[0].is_file() and curves.is_file():
            log.info("%s: %s held out, the model's outputs of an earlier run reused", run.name, env)
            r = pd.read_parquet(cache[0])
            with np.load(curves) as z:
                o = online_curves(env, z["below"], z["known"], args.gamma)
        else:
            log.info("%s: %s held out, data %s", run.name, env, root)
            ckpt = load_checkpoint(run / "checkpoints/last.ckpt")
            if args.atom_snap is not None:
                ckpt.net.atom_snap = args.atom_snap
            r, o = study_environment(ckpt, Dataset(root, verify=False), env, args.out, args.gamma,
                                     tuple(args.n), args.refinements)  # fmt: skip
            r = r.assign(run_dir=str(run))
            r.to_parquet(cache[0])
            o.to_parquet(cache[1])
        rows.append(r)
        online.append(o)
    rows_df, online_df = pd.concat(rows, ignore_index=True), pd.concat(online, ignore_index=True)
    rows_df.to_parquet(args.out / "rows.parquet")
    online_df.to_parquet(args.out / "online.parquet")
    text = summary(rows_df, online_df)
    (args.out / "summary.md").write_text(text)
    figures(rows_df, online_df, args.out)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
