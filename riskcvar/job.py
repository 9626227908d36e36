"""One training job from a composed train config: what ``riskcvar-train`` and ``riskcvar-eval``
run (``riskcvar.commands``).

Lightning-hydra-template style: build the data module, the LightningModule, callbacks, loggers
and trainer from the config; fit; test on the ID split (and the OOD environment with
``data.holdout=ENV``) for the model and the handcrafted baseline; print a short table. After
the fit, the training split's feature density
(``riskcvar.unfamiliar``) goes into the checkpoints, so deployment can say when a scan is
unfamiliar. ``calibration=FILE`` (``riskcvar.calibrate``) tests the model at alpha' =
calibration(alpha). ``fit=false ckpt_path=<run>/checkpoints/last.ckpt`` tests a finished
run's weights under this config (the run's model overrides, plus e.g. another calibration,
``model.atom_snap``), without training. Multirun works for any key:
``riskcvar-train -m model=pconv_unet,linknet_voxel data.holdout=LC,TA``.
"""

from __future__ import annotations

import contextlib
import json
import logging
import time
from pathlib import Path
from typing import Any, TypeVar

import lightning as L
import pandas as pd
import torch
from hydra.core.hydra_config import HydraConfig
from hydra.utils import instantiate
from lightning.pytorch.callbacks import LearningRateMonitor
from omegaconf import DictConfig, OmegaConf

from riskcvar.calibrate import Calibration, load_calibration
from riskcvar.config import differences, to_dataclass, to_dict
from riskcvar.cost import CostConfig
from riskcvar.data.datamodule import CostmapDataModule, SampleSet
from riskcvar.data.loading import holdout_env
from riskcvar.data.store import read_config
from riskcvar.io.files import atomic_write_text
from riskcvar.judge import judge_table
from riskcvar.mapping import MappingConfig
from riskcvar.models.checksum import attach_to_checkpoint, verify_checkpoint
from riskcvar.models.metadata import CKPT_CALIBRATION
from riskcvar.training.callbacks import TestReport
from riskcvar.training.module import CostmapModule
from riskcvar.training.val_calibration import validation_calibration
from riskcvar.unfamiliar import attach_density, training_density

log = logging.getLogger("riskcvar.job")
T = TypeVar("T")


def _container(node: Any) -> Any:
    return OmegaConf.to_container(node, resolve=True) if isinstance(node, DictConfig) else node


LOSS_NAMES = {"CVaRLoss": "cvar", "EmpiricalRiskLoss": "empirical_risk", "L1Loss": "l1",
              "GaussianNLLLoss": "gaussian_nll"}  # fmt: skip


def loss_name(loss: Any) -> str:
    """``cvar`` / ``cvar_mean`` / ``l1`` / ``gaussian_nll``, from the loss config itself."""
    cls = str(loss.get("_target_", "?")).rsplit(".", 1)[-1]
    name = LOSS_NAMES.get(cls, cls)
    return f"{name}_mean" if name == "cvar" and loss.get("fit") == "mean" else name


def run_info(cfg: DictConfig) -> dict[str, Any]:
    """Columns that identify a run in the collected metrics tables."""
    model = str(cfg.model.get("backbone", "?"))
    with contextlib.suppress(ValueError):  # composed without @hydra.main (tests): no choices
        model = HydraConfig.get().runtime.choices.get("model", model)
    info = {
        "run": str(cfg.run_name),
        "model_name": model,
        "loss_name": loss_name(cfg.loss),
        "holdout": holdout_env(cfg.data.get("holdout")) or "",
        "seed": int(cfg.seed),
        "data_name": str(cfg.data.get("name") or ""),
    }
    if cfg.get("calibration"):
        info["calibration"] = str(cfg.calibration)
    elif cfg.get("val_calibration"):
        info["calibration"] = "validation split"
    return info


def flat_hparams(cfg: DictConfig) -> dict[str, Any]:
    """The config keys shown in TensorBoard's HPARAMS tab."""
    keep = {"model": cfg.model, "loss": cfg.loss, "module": cfg.module, "seed": cfg.seed,
            "holdout": cfg.data.get("holdout"), "data": cfg.data.get("name"),
            "max_epochs": cfg.trainer.get("max_epochs")}  # fmt: skip
    return pd.json_normalize(_container(OmegaConf.create(keep)), sep=".").iloc[0].to_dict()


def check_data_config(data: dict[str, Any]) -> None:
    """Fail at start on a key no dataset or DataModule knows (a misspelt one), naming it;
    the simulator's config classes load here, open3d does not (``riskcvar.sim.sensors``)."""
    from riskcvar.data.config import data_config

    data_config(data)


def dataset_section(
    root: str | Path, recorded_config: dict[str, Any], section: str, cls: type[T], composed: Any
) -> T:
    """The ``section`` config (``mapping``, ``cost``) a dataset was made with: its
    ``dataset.yaml``'s (``recorded_config``, ``read_config(root)``), so a model trains on inputs
    and labels that match and deploys with the same mapping and robot, whatever the run
    composed; the composed one only for a dataset about to be generated from it."""
    recorded = recorded_config.get(section)
    config = to_dataclass(cls, composed)
    if recorded is None:
        return config
    own = to_dataclass(cls, recorded)
    if own != config:
        changed = ", ".join(f"{k} {a} -> {b}" for k, (a, b) in differences(config, own).items())
        log.warning(
            "%s was made with another %s config than the run composed (%s): training and "
            "deploying with the dataset's own (dataset.yaml)",
            root,
            section,
            changed,
        )
    return own


def check_heldout_worlds(root: str | Path, recorded: dict[str, Any], composed: Any) -> None:
    """Warn when the run asks for held-out worlds its existing dataset (``recorded``: its
    ``read_config``, empty when it is yet to be generated) was generated without (an older
    ``dataset.yaml``, or ``worlds: 0``): its ``worlds`` test would be silently empty."""
    wanted = (composed or {}).get("worlds", 0)
    if recorded and wanted and not (recorded.get("heldout_worlds") or {}).get("worlds", 0):
        log.warning(
            "%s holds no held-out-world samples (generated without data.heldout_worlds): the "
            "'worlds' test is empty; regenerate it (riskcvar-generate "
            "data.root=%s data.overwrite=true) for the held-out-world judge",
            root,
            root,
        )


def build(cfg: DictConfig) -> tuple[CostmapDataModule, CostmapModule, L.Trainer, TestReport]:
    """Everything a run needs, from the composed config."""
    from riskcvar.conf_schemas import check_train_config

    check_train_config(cfg)
    out_dir = Path(cfg.paths.output_dir)
    data = _container(cfg.data)
    check_data_config(data)
    datamodule = CostmapDataModule(**data, split_seed=int(cfg.seed))
    root, recorded = datamodule.root, read_config(datamodule.root)  # one read of dataset.yaml
    mapping = dataset_section(root, recorded, "mapping", MappingConfig, data.get("mapping"))
    cost = dataset_section(root, recorded, "cost", CostConfig, data.get("cost"))
    check_heldout_worlds(root, recorded, data.get("heldout_worlds"))
    module = CostmapModule(
        model=_container(cfg.model),
        loss=_container(cfg.loss),
        seed=int(cfg.seed),
        voxels=to_dict(mapping.voxels),
        mapping=to_dict(mapping),  # deployment maps a robot's clouds as these data were
        cost=to_dict(cost),  # the robot the labels were made for (the deployed baseline's)
        **_container(cfg.module),
    )
    report = TestReport(out_dir, run_info(cfg), flat_hparams(cfg))
    loggers = [instantiate(c) for c in (cfg.get("logger") or {}).values()]
    callbacks = [instantiate(c) for c in (cfg.get("callbacks") or {}).values()]
    if not loggers:  # logger=none: a learning-rate monitor would have nowhere to write
        callbacks = [c for c in callbacks if not isinstance(c, LearningRateMonitor)]
    callbacks.append(report)
    trainer = instantiate(cfg.trainer, callbacks=callbacks, logger=loggers or False)
    return datamodule, module, trainer, report


def run(cfg: DictConfig) -> pd.DataFrame | None:
    """Fit, then test; returns the test rows (also in ``<run dir>/metrics.parquet``)."""
    L.seed_everything(int(cfg.seed), workers=True)
    if cfg.get("threads"):
        torch.set_num_threads(int(cfg.threads))
    if cfg.get("deterministic"):
        torch.use_deterministic_algorithms(True, warn_only=True)
    out_dir = Path(cfg.paths.output_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    calibration = load_calibration(cfg.calibration) if cfg.get("calibration") else None
    datamodule, module, trainer, report = build(cfg)
    if cfg.get("fit", True):
        start = time.perf_counter()
        datamodule.prepare_data()  # a missing dataset is generated here, outside the fit's time
        timing = {"data_seconds": time.perf_counter() - start}
        start = time.perf_counter()
        trainer.fit(module, datamodule=datamodule, ckpt_path=cfg.get("ckpt_path"))
        timing.update(fit_seconds=time.perf_counter() - start, global_step=trainer.global_step)
        store_density(datamodule, trainer)
    else:
        timing = {"tested_checkpoint": load_weights(module, cfg.get("ckpt_path"))}
    if calibration is None and cfg.get("val_calibration"):
        calibration = store_calibration(module, datamodule, trainer, out_dir)
    if cfg.get("test", True):
        module.calibration = calibration
        start = time.perf_counter()
        trainer.test(module, datamodule=datamodule)
        timing["test_seconds"] = time.perf_counter() - start
    atomic_write_text(out_dir / "run.json", json.dumps({**run_info(cfg), **timing}, indent=2))
    if report.table is not None:
        print_summary(report, out_dir)
    return report.rows


def load_weights(module: CostmapModule, path: str | None) -> str:
    """``fit=false``: the weights of a run's checkpoint (checksum verified) into the module
    built from this config, which must describe the same network."""
    if not path:
        raise ValueError("fit=false tests a checkpoint: give ckpt_path=<run>/checkpoints/X.ckpt")
    ckpt = torch.load(path, map_location="cpu", weights_only=True)
    verify_checkpoint(path, ckpt)
    try:
        module.load_state_dict(ckpt["state_dict"])
    except RuntimeError as err:
        raise ValueError(f"{path}: its weights do not fit this run's model config (give the "
                         f"run's own model=... overrides): {err}") from None  # fmt: skip
    return str(path)


def own_checkpoints(trainer: L.Trainer) -> set[str]:
    """The checkpoints this run wrote (the best epoch's and ``last.ckpt``; never a resumed
    run's files); none on processes other than the first, so that one process writes them."""
    if not trainer.is_global_zero:
        return set()
    out = set()
    for ckpt in trainer.checkpoint_callbacks:
        here = Path(getattr(ckpt, "dirpath", None) or "").resolve()
        for p in (getattr(ckpt, "last_model_path", ""), getattr(ckpt, "best_model_path", "")):
            if p and Path(p).is_file() and Path(p).resolve().parent == here:
                out.add(p)
    return out


def store_calibration(
    module: CostmapModule, datamodule: CostmapDataModule, trainer: L.Trainer, out_dir: Path
) -> Calibration | None:
    """The validation split's alpha recalibration (``riskcvar.training.val_calibration``), into
    ``<run dir>/calibration.json`` and the run's checkpoints; None, with a warning, where
    the split has no labelled cell."""
    datamodule.setup()  # a no-op after a fit; fit=false has not read the data yet
    data, rows = datamodule.data, datamodule.rows
    try:
        calibration = validation_calibration(module.net.cpu(), SampleSet(data, rows["val"]))
    except ValueError as err:
        log.warning("no validation calibration: %s", err)
        return None
    finally:
        module.to(trainer.strategy.root_device)
    if trainer.is_global_zero:
        calibration.save(out_dir / "calibration.json")
    for path in sorted(own_checkpoints(trainer)):
        attach_to_checkpoint(path, {CKPT_CALIBRATION: calibration.to_dict()})
    bar = [(a, float(calibration(a))) for a in (0.1, 0.5, 0.9)]
    log.info("alpha recalibrated on %d validation samples: %s", calibration.n_samples,
             ", ".join(f"{a:g} -> {m:.3f}" for a, m in bar))  # fmt: skip
    return calibration


def store_density(datamodule: CostmapDataModule, trainer: L.Trainer) -> None:
    """The training split's feature density, its threshold from the validation split, into
    the run's last and best checkpoints (skipped, with a warning, where it cannot be fitted:
    fewer than two training samples)."""
    paths = own_checkpoints(trainer)
    if not paths:
        return
    data, rows = datamodule.data, datamodule.rows
    try:  # of the input features: the network is not run
        train, val = SampleSet(data, rows["train"]), SampleSet(data, rows["val"])
        density = training_density(None, train, val)
    except ValueError as err:
        log.warning("no feature density stored: %s", err)
        return
    for path in sorted(paths):
        attach_density(path, density)
    log.info("feature density of %d training samples in the checkpoints (unfamiliar above %.1f, "
             "the %g quantile of %d validation samples)", density.n_fit, density.threshold,
             density.quantile, density.n_threshold)  # fmt: skip


def print_summary(report: TestReport, out_dir: Path) -> None:
    """Per split, the judge's table: model against the handcrafted baseline at every alpha
    (``riskcvar.judge.judge_table``), and the difference pooled over alpha 0.1..0.9."""
    for split, part in report.table.groupby("split"):
        print(f"\n{split} test ({int(part['n_samples'].max())} samples), pooled:")
        print(judge_table(report.judge, report.table, split).to_markdown(index=False))
        over = report.judge_pooled
        row = over[(over["split"] == split) & (over["method"] == "model")]
        if len(row):
            r = row.iloc[0]
            print(f"joint skill pooled over alpha 0.1..0.9: model {r['skill']:.3f}, handcrafted "
                  f"{r['baseline_skill']:.3f}, difference {r['difference']:+.3f} "
                  f"[{r['lo']:+.3f}, {r['hi']:+.3f}] (paired bootstrap over samples)")  # fmt: skip
    print(f"\nrun directory: {out_dir}")
    print(f"TensorBoard:   tensorboard --logdir {out_dir.parent}")
