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


def summary_metrics(table: pd.DataFrame) -> dict[str, float]:
    """The run-level numbers of TensorBoard's HPARAMS tab from the pooled ``table`` (by split,
    method and alpha), per split and method: mean |implied alpha - alpha| and the mean over
    alpha of the pooled VaR / CVaR pseudo-R2 (alpha in 0.1..0.9, where the paper's claims
    are made)."""
    table = table[(table["alpha"] >= 0.1 - 1e-9) & (table["alpha"] <= 0.9 + 1e-9)]
    out = {}
    for (split, method), part in table.groupby(["split", "method"]):
        out[f"hp/{split}/{method}/implied_alpha_mae"] = float(
            np.abs(part["implied_alpha"] - part["alpha"]).mean()
        )
        out[f"hp/{split}/{method}/var_r2_mean"] = float(part["var_r2"].mean())
        out[f"hp/{split}/{method}/cvar_r2_mean"] = float(part["cvar_r2"].mean())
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

    def on_test_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if not pl_module.test_rows:
            return
        rows = pd.DataFrame(pl_module.test_rows).assign(**self.run_info)
        self.rows = rows
        self.table = pooled(rows, ["split", "method", "alpha"])
        self.run_dir.mkdir(parents=True, exist_ok=True)
        rows.to_parquet(self.run_dir / "metrics.parquet", index=False)
        figures = self._figures(rows, self.table, pl_module.test_previews)
        for name, fig in figures.items():
            fig.savefig(self.run_dir / f"{name}.png", dpi=110)
        tb = next((lg for lg in trainer.loggers if isinstance(lg, TensorBoardLogger)), None)
        if tb is not None:
            self._log_tensorboard(tb, self.table, figures)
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

    def _log_tensorboard(
        self, tb: TensorBoardLogger, table: pd.DataFrame, figures: dict[str, plt.Figure]
    ) -> None:
        writer = tb.experiment
        for rec in table.to_dict("records"):
            step = round(100 * rec["alpha"])  # x axis of these curves: alpha in percent
            for metric in ("implied_alpha", "implied_alpha_rand", "var_r2", "cvar_r2",
                           "var_oracle_mae", "cvar_oracle_mae"):  # fmt: skip
                value = rec[metric]
                if np.isfinite(value):
                    writer.add_scalar(f"test/{rec['split']}/{rec['method']}/{metric}", value, step)
        for name, fig in figures.items():
            writer.add_figure(f"figures/{name}", fig, close=False)
        # also writes the metrics as scalars under the same tags, as the HPARAMS tab needs
        tb.log_hyperparams(self.hparams, metrics=summary_metrics(table))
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
