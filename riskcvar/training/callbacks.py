"""What every run leaves behind after its test: the metrics table, TensorBoard scalars,
images, box plots and hparams (so TensorBoard's HPARAMS tab compares runs)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import lightning as L
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from lightning.pytorch.loggers import TensorBoardLogger

from riskcvar import plots
from riskcvar.evaluate import pooled
from riskcvar.io.files import atomic_path
from riskcvar.judge import BAR_RANGE, skill_differences

#: Pooled metrics logged as TensorBoard scalars per split, method and alpha.
TB_METRICS = (
    "implied_alpha",
    "implied_alpha_rand",
    "var_r2",
    "cvar_r2",
    "fz_skill",
    "var_oracle_mae",
    "cvar_oracle_mae",
    "var_oracle_noise",
    "cvar_oracle_noise",
)


def summary_metrics(
    table: pd.DataFrame, judge: pd.DataFrame | None = None, over: pd.DataFrame | None = None
) -> dict[str, float]:
    """The run-level numbers of TensorBoard's HPARAMS tab from the pooled ``table`` (by split,
    method and alpha), per split and method: mean |implied alpha - alpha| (both forms), the
    largest |randomized implied alpha - alpha| and the means over alpha of the pooled VaR /
    CVaR pseudo-R2, the joint score's skill and the oracle errors (alpha in 0.1..0.9, where
    the paper's claims are made); from the judge (``riskcvar.judge``), per model, the skill
    difference to the handcrafted map pooled over alpha with its bootstrap interval
    (``over``) and the lowest 5th percentile over the alphas (``judge``)."""
    table = table[table["alpha"].between(*BAR_RANGE)]
    out = {}
    for (split, method), part in table.groupby(["split", "method"]):
        out[f"hp/{split}/{method}/implied_alpha_mae"] = float(
            np.abs(part["implied_alpha"] - part["alpha"]).mean()
        )
        out[f"hp/{split}/{method}/implied_alpha_rand_mae"] = float(
            np.abs(part["implied_alpha_rand"] - part["alpha"]).mean()
        )
        out[f"hp/{split}/{method}/calibration_error"] = float(
            np.abs(part["implied_alpha_rand"] - part["alpha"]).max()
        )
        for metric in ("var_r2", "cvar_r2", "fz_skill", "var_oracle_mae", "cvar_oracle_mae"):
            out[f"hp/{split}/{method}/{metric}_mean"] = float(part[metric].mean())
    if judge is not None and len(judge):
        judge = judge[judge["alpha"].between(*BAR_RANGE)]
        for (split, method), part in judge.groupby(["split", "method"]):
            out[f"hp/{split}/{method}/fz_skill_diff_lo_min"] = float(part["lo"].min())
    if over is not None:
        for r in over.to_dict("records"):
            key = f"hp/{r['split']}/{r['method']}/fz_skill_diff"
            out[key], out[f"{key}_lo"], out[f"{key}_hi"] = r["difference"], r["lo"], r["hi"]
    return out


class TestReport(L.Callback):
    """Writes ``metrics.parquet`` and figures into ``run_dir`` and logs them to TensorBoard.

    ``run_info`` (run name, model, loss, holdout, seed, ...) is added to every row so the
    report can collect many runs into one table.
    """

    def __init__(
        self,
        run_dir: str | Path,
        run_info: dict[str, Any] | None = None,
        hparams: dict[str, Any] | None = None,
    ) -> None:
        self.run_dir = Path(run_dir)
        self.run_info = dict(run_info or {})
        self.hparams = dict(hparams or {})
        self.rows: pd.DataFrame | None = None
        #: ``rows`` pooled by split, method and alpha (figures, TensorBoard, the summary)
        self.table: pd.DataFrame | None = None
        #: the judge per split and alpha, and pooled over alpha (``riskcvar.judge``)
        self.judge: pd.DataFrame | None = None
        self.judge_pooled: pd.DataFrame | None = None

    def on_test_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if not pl_module.test_rows:
            return
        rows = pd.DataFrame(pl_module.test_rows).assign(**self.run_info)
        self.rows = rows
        self.table = pooled(rows, ["split", "method", "alpha"])
        self.judge = skill_differences(rows, ["split", "alpha"])
        self.judge_pooled = skill_differences(rows, ["split"])
        self.run_dir.mkdir(parents=True, exist_ok=True)
        with atomic_path(self.run_dir / "metrics.parquet") as tmp:
            rows.to_parquet(tmp, index=False)
        judge = pd.concat([self.judge, self.judge_pooled.assign(alpha=np.nan)])
        with atomic_path(self.run_dir / "judge.parquet") as tmp:
            judge.to_parquet(tmp, index=False)
        figures = self._figures(rows, self.table, pl_module.test_previews)
        for name, fig in figures.items():
            with atomic_path(self.run_dir / f"{name}.png") as tmp:
                fig.savefig(tmp, dpi=110)
        tb = next((lg for lg in trainer.loggers if isinstance(lg, TensorBoardLogger)), None)
        if tb is not None:
            self._log_tensorboard(tb, figures)
        for fig in figures.values():
            plt.close(fig)

    @staticmethod
    def _figures(
        rows: pd.DataFrame, table: pd.DataFrame, previews: list[dict]
    ) -> dict[str, plt.Figure]:
        figs = {}
        for split, part in rows.groupby("split"):
            model = part[part["method"] == "model"]
            figs[f"boxplots_{split}"] = plots.metric_boxplots(model, title=f"{split} test")
            if model["env"].nunique() > 1:
                figs[f"boxplots_{split}_per_env"] = plots.metric_boxplots(
                    model, hue="env", title=f"{split} test, per environment"
                )
            methods = table[table["split"] == split].rename(columns={"method": "label"})
            figs[f"methods_{split}"] = plots.method_comparison(methods, title=f"{split} test")
            shown = [p for p in previews if p["split"] == split]
            if shown:
                figs[f"network_outputs_{split}"] = plots.network_outputs(shown)
        return figs

    def _log_tensorboard(self, tb: TensorBoardLogger, figures: dict[str, plt.Figure]) -> None:
        writer = tb.experiment
        for rec in self.table.to_dict("records"):
            step = round(100 * rec["alpha"])  # x axis of these curves: alpha in percent
            for metric in TB_METRICS:
                value = rec[metric]
                if np.isfinite(value):
                    writer.add_scalar(f"test/{rec['split']}/{rec['method']}/{metric}", value, step)
        for rec in self.judge.to_dict("records"):  # the skill difference to the handcrafted
            step, tag = round(100 * rec["alpha"]), f"test/{rec['split']}/{rec['method']}"
            for key, name in (("difference", ""), ("lo", "_lo"), ("hi", "_hi")):
                if np.isfinite(rec[key]):
                    writer.add_scalar(f"{tag}/fz_skill_diff{name}", rec[key], step)
        for name, fig in figures.items():
            writer.add_figure(f"figures/{name}", fig, close=False)
        # also writes the metrics as scalars under the same tags, as the HPARAMS tab needs
        metrics = summary_metrics(self.table, self.judge, self.judge_pooled)
        tb.log_hyperparams(self.hparams, metrics=metrics)
        writer.flush()


class StopAfterEpochs(L.Callback):
    """Ends a fit after ``epochs`` epochs while the schedule still spans ``max_epochs``, so
    a long run can be split across jobs with a wall-clock limit and resumed with
    ``ckpt_path=last`` (lowering ``max_epochs`` instead would change OneCycleLR's length)."""

    def __init__(self, epochs: int) -> None:
        if epochs < 1:
            raise ValueError(f"StopAfterEpochs needs epochs >= 1, got {epochs}")
        self.epochs = epochs

    def on_train_epoch_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if trainer.current_epoch + 1 >= self.epochs:
            trainer.should_stop = True
