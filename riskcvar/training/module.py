"""One LightningModule for every model x head x loss combination; behaviour from config.

Batches are dicts from ``riskcvar.data.datamodule`` (features, mask, voxels, all K label
draws ``labels``, ``truth``, ``mu``, ``sigma``, ``env``, ``sample``). The module:

* trains on a random smooth alpha image per sample (uniform on [0, 1]) and
  ``draws_per_step`` of its K label draws (the loss averaged over them), with joint
  augmentation applied on the device; all three drawn from (seed, global step);
* validates with the loss at a fixed-seed alpha and pooled implied alpha / VaR R2 at a few
  constant alphas;
* tests every sample at the constant evaluation alphas, for the trained model *and* the
  handcrafted baseline (Gaussian VaR/CVaR of the pipeline's own mu, sigma) on the same
  samples, collecting one row per method x sample x alpha (``test_rows``); the
  ``TestReport`` callback writes them out.

Hyperparameters are plain dicts (checkpoints load with ``weights_only=True``); the model and
the loss are built from them with ``hydra.utils.instantiate`` / the model factory.
"""

from __future__ import annotations

from collections import defaultdict
from typing import Any

import lightning as L
import numpy as np
import torch
from hydra.utils import instantiate
from torch import Tensor

from riskcvar.alpha import (
    EVAL_ALPHAS,
    constant_alpha,
    radial_alpha,
    random_alpha,
    validation_alphas,
)
from riskcvar.calibrate import Calibration
from riskcvar.channels import VoxelSpec, handcrafted_components, with_handcrafted
from riskcvar.config import to_dataclass
from riskcvar.data.augment import AugmentConfig, random_affine, warp
from riskcvar.evaluate import RiskReference, oracle_risk, sample_metrics, sample_terms
from riskcvar.metrics import r2_from_terms, safe_ratio
from riskcvar.models import ModelConfig, build_model
from riskcvar.models.checksum import checkpoint_sha256, verify_checkpoint
from riskcvar.models.metadata import CKPT_CHECKSUM
from riskcvar.risk import handcrafted_var_cvar

#: Maps warped together by the augmentation (those present in the batch).
SPATIAL_KEYS = ("features", "mask", "labels", "truth", "mu", "sigma", "voxels")
#: What the network is fitted to: the K label draws (the product), or the input realisation's
#: own handcrafted mu (a diagnostic: a deterministic function of the same cloud, so its error
#: is the floor of what the inputs and the network allow).
LABEL_SOURCES = ("draws", "mu")


class CostmapModule(L.LightningModule):
    """Costmap network + loss. ``model`` (a ``ModelConfig`` dict), ``loss`` (a ``_target_``
    dict), ``optimizer``/``scheduler`` (``_target_`` dicts) and ``voxels`` (the data's
    ``VoxelSpec``) are plain dicts, so checkpoints hold no objects. ``mapping`` (the data's
    ``MappingConfig``) and ``cost`` (the ``CostConfig`` of the robot its labels were made for)
    are only recorded: deployment maps a robot's clouds exactly as the training data were
    mapped, and computes the handcrafted baseline for the model's robot."""

    def __init__(
        self,
        model: dict[str, Any],
        loss: dict[str, Any],
        optimizer: dict[str, Any] | None = None,
        scheduler: dict[str, Any] | None = None,
        augment: dict[str, Any] | None = None,
        alpha_scale_px: tuple[float, float] = (4.0, 32.0),
        eval_alphas: tuple[float, ...] = EVAL_ALPHAS,
        seed: int = 0,
        voxels: dict[str, Any] | None = None,
        mapping: dict[str, Any] | None = None,
        cost: dict[str, Any] | None = None,
        monotonic_every: int = 1,
        label_source: str = "draws",
        draws_per_step: int = 1,
    ) -> None:
        super().__init__()
        self.save_hyperparameters(logger=False)
        self.net = build_model(to_dataclass(ModelConfig, model), to_dataclass(VoxelSpec, voxels))
        self.loss_fn = instantiate(loss)
        self.augment = to_dataclass(AugmentConfig, augment)
        self.alpha_scale_px = tuple(alpha_scale_px)
        self.eval_alphas = tuple(float(a) for a in eval_alphas)
        self.val_alphas = validation_alphas(self.eval_alphas)
        self.seed = int(seed)
        if monotonic_every < 1:
            raise ValueError(f"monotonic_every must be >= 1, got {monotonic_every}")
        self.monotonic_every = int(monotonic_every)
        if label_source not in LABEL_SOURCES:
            raise ValueError(f"label_source must be one of {LABEL_SOURCES}, got {label_source!r}")
        self.label_source = label_source
        if draws_per_step < 1:
            raise ValueError(f"draws_per_step must be >= 1, got {draws_per_step}")
        self.draws_per_step = int(draws_per_step)
        self.reference: RiskReference | None = None  # from the training labels, at fit/test
        #: alpha -> the network's alpha, set for the test (``riskcvar.calibrate``: a place's
        #: file or the validation split's, ``train.store_calibration``; not a hyperparameter:
        #: it is fitted after the weights, and stored beside them)
        self.calibration: Calibration | None = None
        self.test_rows: list[dict[str, Any]] = []
        self.test_previews: list[dict[str, Any]] = []
        self._val_terms: dict[str, np.ndarray] = defaultdict(float)

    # --- forward ---------------------------------------------------------------------------
    def forward(self, batch: dict[str, Any], alpha: Tensor) -> dict[str, Tensor]:
        return self.net(batch["features"], batch["mask"], alpha, batch.get("voxels"))

    def var_cvar(self, batch: dict[str, Any], alpha: Tensor) -> tuple[Tensor, Tensor]:
        return self.net.var_cvar(batch["features"], batch["mask"], alpha, batch.get("voxels"))

    # --- training --------------------------------------------------------------------------
    def _step_generator(self) -> torch.Generator:
        """Randomness of a training step (alpha image, augmentation, label draw) derives from
        (seed, global step) alone, so a run resumed from a checkpoint continues exactly."""
        return torch.Generator().manual_seed(self.seed * 1_000_003 + self.global_step)

    def _augment(self, batch: dict[str, Any], gen: torch.Generator) -> dict[str, Any]:
        if not self.augment.enabled:
            return batch
        maps = {k: batch[k] for k in SPATIAL_KEYS if isinstance(batch.get(k), Tensor)}
        theta = random_affine(self.augment, batch["features"].shape[0], gen, self.device)
        return {**batch, **warp(theta, maps)}

    def _pick_draw(self, batch: dict[str, Any], gen: torch.Generator) -> dict[str, Any]:
        """``draws_per_step`` of the K label draws per sample (without replacement; all K when
        it is K or more): i.i.d. samples of p(R | m). The loss's minimiser per cell is the same
        for any number; more draws give each step a less noisy estimate of the quantile and
        tail-mean gradients, at the price of the loss's per-pixel terms only. A loss that fits
        each sample's own empirical risk (``needs_all_draws``) gets all K."""
        labels = batch["labels"]
        b, k = labels.shape[:2]
        if getattr(self.loss_fn, "needs_all_draws", False):
            return {**batch, "label": labels}
        n = min(self.draws_per_step, k)
        if n == 1:  # the paper's one draw (the random stream of runs before this option)
            idx = torch.randint(k, (b,), generator=gen)[:, None]
        else:
            idx = torch.rand(b, k, generator=gen).argsort(dim=1)[:, :n]
        idx = idx.to(labels.device)
        label = torch.gather(labels, 1, idx[:, :, None, None].expand(-1, -1, *labels.shape[2:]))
        return {**batch, "label": label}

    def _loss(
        self, batch: dict[str, Any], alpha: Tensor, monotonic: bool = True
    ) -> dict[str, Tensor]:
        label = batch["label"]
        mask = batch["mask"] * torch.isfinite(label)
        out = self(batch, alpha)
        shifted = None
        if self.loss_fn.needs_shift and monotonic:

            def shifted(delta: float) -> dict[str, Tensor]:
                return self(batch, torch.clamp(alpha + delta, max=1.0))

        return self.loss_fn(out, label, alpha, mask, shifted)

    def on_after_batch_transfer(self, batch: dict[str, Any], dataloader_idx: int) -> Any:
        """The network's inputs (the handcrafted mu, sigma -- and components -- appended for
        models that read them, before augmentation warps them with the rest) and the labels
        it is fitted to."""
        if self.net.handcrafted_inputs:
            components = handcrafted_components(batch, self.net.handcrafted_components)
            batch = {**batch, "features": with_handcrafted(batch["features"], batch["mu"],
                                                           batch["sigma"], components)}  # fmt: skip
        if self.label_source == "mu":
            batch = {**batch, "labels": batch["mu"]}
        return batch

    def training_step(self, batch: dict[str, Any], batch_idx: int) -> Tensor:
        gen = self._step_generator()
        batch = self._pick_draw(self._augment(batch, gen), gen)
        b, _, h, w = batch["features"].shape
        alpha = random_alpha(b, h, w, self.alpha_scale_px, gen).to(self.device)
        terms = self._loss(batch, alpha, self.global_step % self.monotonic_every == 0)
        self.log_dict({f"train/{k}": v for k, v in terms.items()}, batch_size=b)
        self.log("train_loss", terms["loss"], prog_bar=True, batch_size=b, logger=False)
        return terms["loss"]

    # --- validation ------------------------------------------------------------------------
    def validation_step(self, batch: dict[str, Any], batch_idx: int) -> None:
        b, _, h, w = batch["features"].shape
        gen = torch.Generator().manual_seed(batch_idx)  # the same alphas and draws every epoch
        batch = self._pick_draw(batch, gen)
        alpha = random_alpha(b, h, w, self.alpha_scale_px, generator=gen).to(self.device)
        terms = self._loss(batch, alpha)
        self.log_dict({f"val/{k}": v for k, v in terms.items()}, batch_size=b)
        self.log("val_loss", terms["loss"], prog_bar=True, batch_size=b, logger=False)
        if self.reference is None:
            return
        for i in range(b):
            labels, mask, _ = self._targets(batch, i)
            var, cvar = self._model_var_cvar(batch, i, self.val_alphas)
            terms = sample_terms(
                labels, mask, var, cvar, np.asarray(self.val_alphas), self.reference
            )
            for key, value in terms.items():
                self._val_terms[key] = self._val_terms[key] + value

    def on_save_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        checkpoint[CKPT_CHECKSUM] = checkpoint_sha256(checkpoint)

    def on_load_checkpoint(self, checkpoint: dict[str, Any]) -> None:  # resuming: verify first
        verify_checkpoint("the resumed checkpoint", checkpoint)

    def on_validation_epoch_start(self) -> None:
        self._val_terms = defaultdict(float)
        if self.reference is None and self.trainer.datamodule is not None:
            self.reference = self.trainer.datamodule.risk_reference(self.eval_alphas)

    def on_validation_epoch_end(self) -> None:
        t = self._val_terms
        if "n_known" not in t:
            return
        implied = safe_ratio(t["n_below"], t["n_known"])
        var_r2 = r2_from_terms(t["var_r2_num"], t["var_r2_den"])
        cvar_r2 = r2_from_terms(t["cvar_r2_num"], t["cvar_r2_den"])
        for i, a in enumerate(self.val_alphas):
            self.log(f"val/implied_alpha_{a}", float(implied[i]))
            self.log(f"val/var_r2_{a}", float(var_r2[i]))
            self.log(f"val/cvar_r2_{a}", float(cvar_r2[i]))

    # --- test ------------------------------------------------------------------------------
    def on_test_epoch_start(self) -> None:
        self.test_rows, self.test_previews = [], []
        if self.reference is None:
            self.reference = self.trainer.datamodule.risk_reference(self.eval_alphas)

    def test_step(self, batch: dict[str, Any], batch_idx: int, dataloader_idx: int = 0) -> None:
        split = self.trainer.datamodule.test_split_names[dataloader_idx]
        for i in range(batch["features"].shape[0]):
            meta = {"split": split, "env": batch["env"][i], "sample": int(batch["sample"][i])}
            predictions = {
                "model": self._model_var_cvar(batch, i, self.eval_alphas),
                "handcrafted": self._handcrafted_var_cvar(batch, i, self.eval_alphas),
            }
            labels, mask, truth = self._targets(batch, i)
            alphas = np.asarray(self.eval_alphas)
            oracle = oracle_risk(labels, mask, alphas)  # once: both methods score against it
            for method, (var, cvar) in predictions.items():
                m = sample_metrics(labels, mask, var, cvar, alphas, self.reference, truth,
                                   oracle=oracle)  # fmt: skip
                for j, a in enumerate(self.eval_alphas):
                    self.test_rows.append({"method": method, **meta, "alpha": a,
                                           **{k: float(v[j]) for k, v in m.items()}})  # fmt: skip
            if len([p for p in self.test_previews if p["split"] == split]) < 4:
                self.test_previews.append({**meta, **self._preview(batch, i)})

    # --- helpers ---------------------------------------------------------------------------
    def _one(self, batch: dict[str, Any], i: int) -> dict[str, Any]:
        return {k: (v[i : i + 1] if isinstance(v, Tensor) else v) for k, v in batch.items()}

    @torch.no_grad()
    def _model_var_cvar(
        self, batch: dict[str, Any], i: int, alphas: tuple[float, ...]
    ) -> tuple[np.ndarray, np.ndarray]:
        """VaR and CVaR maps (A, H, W) of sample i at constant alphas (one batched pass)."""
        one = self._one(batch, i)
        n = len(alphas)
        rep = {k: (v.expand(n, *v.shape[1:]) if isinstance(v, Tensor) else v)
               for k, v in one.items()}  # fmt: skip
        _, _, h, w = one["features"].shape
        alpha = torch.cat([constant_alpha(1, h, w, a, self.device) for a in alphas])
        if self.calibration is not None:
            alpha = self.calibration(alpha)
        var, cvar = self.var_cvar(rep, alpha)
        return var[:, 0].float().cpu().numpy(), cvar[:, 0].float().cpu().numpy()

    def _handcrafted_var_cvar(
        self, batch: dict[str, Any], i: int, alphas: tuple[float, ...]
    ) -> tuple[np.ndarray, np.ndarray]:
        """The Gaussian baseline, projected onto the model's cost support (and its atoms) like
        the model's own outputs (a fair comparison: the projection only brings predictions
        closer)."""
        mu = batch["mu"][i, 0].float().cpu().numpy()
        sigma = batch["sigma"][i, 0].float().cpu().numpy()
        a = np.asarray(alphas)[:, None, None]
        return handcrafted_var_cvar(mu[None], sigma[None], a, self.net.support, self.net.atom_snap)

    @staticmethod
    def _targets(batch: dict[str, Any], i: int) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """Sample i's label draws (K, H, W), known mask (H, W) and truth (H, W) or None."""
        labels = batch["labels"][i].float().cpu().numpy()
        mask = batch["mask"][i, 0].float().cpu().numpy()
        truth = batch["truth"][i, 0].float().cpu().numpy() if "truth" in batch else None
        return labels, mask, truth

    @torch.no_grad()
    def _preview(self, batch: dict[str, Any], i: int) -> dict[str, np.ndarray]:
        """The paper's network-output figure for one sample: label, CVaR at 0.1/0.5/0.9,
        CVaR - VaR_0.1, and the radial-alpha output."""
        alphas = (0.1, 0.5, 0.9)
        var, cvar = self._model_var_cvar(batch, i, alphas)
        one = self._one(batch, i)
        _, _, h, w = one["features"].shape
        rad_alpha = radial_alpha(1, h, w, self.device)
        _, rad_cvar = self.var_cvar(one, rad_alpha)
        mask = batch["mask"][i, 0].float().cpu().numpy()
        return {
            "label": batch["labels"][i, 0].float().cpu().numpy(), "mask": mask,
            "cvar": cvar, "var_0.1": var[0], "alphas": np.asarray(alphas),
            "radial_cvar": rad_cvar[0, 0].float().cpu().numpy(),
        }  # fmt: skip

    def configure_optimizers(self) -> Any:
        """Adam (the paper's) unless configured otherwise; a per-step scheduler whose
        ``total_steps`` is null gets the run's number of optimizer steps (e.g. OneCycleLR)."""
        opt_cfg = dict(self.hparams.optimizer or {"_target_": "torch.optim.Adam", "lr": 5e-4})
        opt = instantiate(opt_cfg, params=self.parameters())
        if not self.hparams.scheduler:
            return opt
        sched_cfg = dict(self.hparams.scheduler)
        if "total_steps" in sched_cfg and sched_cfg["total_steps"] is None:
            sched_cfg["total_steps"] = int(self.trainer.estimated_stepping_batches)
        sched = instantiate(sched_cfg, optimizer=opt)
        return {"optimizer": opt, "lr_scheduler": {"scheduler": sched, "interval": "step"}}
