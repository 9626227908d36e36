"""Hydra structured configs: the dataclasses that configure each part are the schemas of the
YAML under ``conf/`` and the one source of every default; a YAML file holds only what
differs from its dataclass.

``register()`` puts them in Hydra's ConfigStore (the entry points, ``riskcvar.config``'s
``compose_config`` and ``compose_yaml``, and the tests call it before composing):

* ``train_schema`` and ``generate_schema`` type the primary configs, which start from them
  (``train.yaml``, ``generate.yaml``): ``data`` is a ``DataNode`` (the dataset's
  ``DataConfig`` -- grid, sim, mapping, cost, labels, held-out worlds -- and the DataModule's
  ``LoadingConfig``), ``model`` a ``ModelConfig``, ``module`` a ``ModuleConfig``, ``paths`` a
  ``PathsConfig``, and the top-level keys ``TrainConfig``'s. Every group file merged into them
  (``data/``, ``model/``, ``mapping/``, ``cost/``, ``experiment/``) is checked at compose: a key
  its dataclass lacks -- a misspelt one -- fails there, the message naming it.
* ``loss/<Class>``, one per loss of ``riskcvar.losses``: its fields, defaults and
  ``_target_`` as a struct node (an unknown key fails at compose; the class checks the values
  when built). A loss file starts from one: ``defaults: [/loss/CVaRLoss@_here_, _self_]``.

``trainer``, ``logger`` and ``callbacks`` are Lightning's classes' arguments (``_target_``
nodes), checked by those classes when the run builds them, before anything runs.

Frozen dataclasses (GridSpec, VoxelSpec, MappingConfig, ...) give read-only nodes, which
refuse composition and overrides: the schemas are stored writable
(``riskcvar.config.structured_node``); ``to_dataclass`` builds the frozen instances.
"""

from __future__ import annotations

import dataclasses
import inspect
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from omegaconf import MISSING, DictConfig, OmegaConf

from riskcvar.config import CONF_DIR, structured_node
from riskcvar.data.augment import AugmentConfig
from riskcvar.data.config import DataConfig
from riskcvar.data.loading import LoadingConfig
from riskcvar.models import ModelConfig


@dataclass
class DataNode(LoadingConfig, DataConfig):
    """The ``data`` group: what a dataset is (``DataConfig``, written to its ``dataset.yaml``)
    and how training loads it (``LoadingConfig``); one file configures both."""


def _module_default(name: str) -> Any:
    """``CostmapModule``'s own default of an argument (its signature is the one source)."""
    from riskcvar.training.module import CostmapModule

    return inspect.signature(CostmapModule).parameters[name].default


@dataclass
class ModuleConfig:
    """``CostmapModule``'s arguments besides the model, the loss and what the data give. Adam
    at 2e-3 with one warm-up and anneal over the run (OneCycleLR; ``total_steps: null``: the
    run's): the paper's 5e-4 at batch 1 was for 16 GPU-hours, we have minutes on a CPU."""

    optimizer: dict[str, Any] = field(
        default_factory=lambda: {"_target_": "torch.optim.Adam", "lr": 2.0e-3}
    )
    scheduler: dict[str, Any] | None = field(
        default_factory=lambda: {
            "_target_": "torch.optim.lr_scheduler.OneCycleLR",
            "max_lr": "${module.optimizer.lr}",
            "total_steps": None,
            "pct_start": 0.1,
        }
    )
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    #: correlation length (cells) of the random training alpha images
    alpha_scale_px: list[float] = field(
        default_factory=lambda: list(_module_default("alpha_scale_px"))
    )
    #: the monotonicity term's extra forward pass every N steps (1: the paper's)
    monotonic_every: int = field(default_factory=lambda: _module_default("monotonic_every"))
    eval_alphas: list[float] = field(default_factory=lambda: list(_module_default("eval_alphas")))
    #: ``draws`` (the K label draws) or ``mu`` (the input's own handcrafted mean: a diagnostic)
    label_source: str = field(default_factory=lambda: _module_default("label_source"))
    #: label draws per sample per step, the loss averaged over them (1: the paper's)
    draws_per_step: int = field(default_factory=lambda: _module_default("draws_per_step"))


@dataclass
class PathsConfig:
    """Where runs read data and write logs (relative to the working directory)."""

    root_dir: str = "."
    data_dir: str = "${paths.root_dir}/data"
    log_dir: str = "${paths.root_dir}/logs"
    output_dir: str = "${hydra:runtime.output_dir}"


@dataclass
class TrainConfig:
    """``riskcvar-train``: data x model x loss x module x trainer, and the run's
    own keys. ``ckpt_path: last`` resumes from ``<run dir>/checkpoints/last.ckpt``;
    ``deterministic`` turns on torch's deterministic algorithms (slower; runs are seeded either
    way); ``threads`` sets torch's CPU threads (None: torch's default; sweeps set 1 per job);
    ``test`` runs the ID / OOD / baseline tests at the end; ``fit: false`` skips training and
    tests the weights of ``ckpt_path`` (a finished run's checkpoint) under this config;
    ``val_calibration`` fits an alpha
    recalibration on the validation split after the fit, stores it in the checkpoints and
    tests with it (``riskcvar.training.val_calibration``); ``calibration`` (a
    ``riskcvar.calibrate`` JSON file) replaces it: the model is tested at alpha' =
    calibration(alpha)."""

    data: DataNode = field(default_factory=DataNode)
    model: ModelConfig = field(default_factory=ModelConfig)
    loss: Any = MISSING
    module: ModuleConfig = field(default_factory=ModuleConfig)
    trainer: dict[str, Any] = field(default_factory=dict)
    logger: dict[str, Any] = field(default_factory=dict)
    callbacks: dict[str, Any] = field(default_factory=dict)
    paths: PathsConfig = field(default_factory=PathsConfig)
    task_name: str = "train"
    run_name: str = (
        "${basename:${hydra:runtime.choices.model}}_${hydra:runtime.choices.loss}"
        "_${split_name:${data.holdout}}"
    )
    seed: int = 0
    deterministic: bool = False
    ckpt_path: str | None = None
    fit: bool = True
    test: bool = True
    threads: int | None = None
    val_calibration: bool = False
    calibration: str | None = None


@dataclass
class GenerateConfig:
    """``riskcvar-generate``: everything lives under ``data``."""

    data: DataNode = field(default_factory=DataNode)


def loss_node(cls: type) -> DictConfig:
    """A loss class's fields and defaults with its ``_target_``, closed to other keys."""
    node = OmegaConf.create(
        {
            "_target_": f"{cls.__module__}.{cls.__qualname__}",
            **{f.name: f.default for f in dataclasses.fields(cls)},
        }
    )
    OmegaConf.set_struct(node, True)
    return node


def unknown_keys(cfg: DictConfig, schema: DictConfig, prefix: str = "") -> list[str]:
    """The keys of ``cfg`` that the typed ``schema`` node lacks, at every depth (a
    ``dict``-typed field, such as ``trainer``, takes any key)."""
    if OmegaConf.get_type(schema) is dict:
        return []
    out = []
    for key in cfg:
        sub, child = schema._get_node(key, validate_access=False), cfg._get_node(key)
        if sub is None:
            out.append(f"{prefix}{key}")
        elif isinstance(sub, DictConfig) and isinstance(child, DictConfig):
            out += unknown_keys(child, sub, f"{prefix}{key}.")
    return out


def check_train_config(cfg: DictConfig) -> None:
    """Fail at start on a key ``TrainConfig`` does not know, naming it: composition refuses
    misspelt keys, but ``+key=value`` adds one on purpose, and a config can be built by hand."""
    unknown = [k for k in unknown_keys(cfg, structured_node(TrainConfig)) if k != "hydra"]
    if unknown:
        raise ValueError(
            f"unknown key(s) {', '.join(unknown)} in the train config "
            "(riskcvar.conf_schemas.TrainConfig): misspelt?"
        )


def split_name(holdout: Any) -> str:
    """``random`` or ``holdout-ENV``: names runs and their directories."""
    from riskcvar.data.loading import holdout_env

    env = holdout_env(holdout)
    return "random" if env is None else f"holdout-{env}"


def basename(choice: Any) -> str:
    """A group option's last part (``ablation/pconv_unet_lite_hc`` -> ``pconv_unet_lite_hc``):
    run names stay one directory."""
    return str(choice).rsplit("/", 1)[-1]


_REGISTERED: list[bool] = []


def register() -> None:
    """Store the schemas in Hydra's ConfigStore (once per process)."""
    if _REGISTERED:
        return
    from hydra.core.config_store import ConfigStore

    from riskcvar.losses import CVaRLoss, EmpiricalRiskLoss, GaussianNLLLoss, L1Loss

    for name, resolver in (("split_name", split_name), ("basename", basename)):
        if not OmegaConf.has_resolver(name):
            OmegaConf.register_new_resolver(name, resolver)
    store = ConfigStore.instance()
    for name, cls in (("train_schema", TrainConfig), ("generate_schema", GenerateConfig)):
        node = structured_node(cls)
        # one grid: the mapping's is the dataset's (a typed node takes an interpolation when
        # assigned, not when merged from a YAML file)
        node.data.mapping.grid = "${..grid}"
        store.store(name=name, node=node, provider="riskcvar")
    for cls in (CVaRLoss, EmpiricalRiskLoss, L1Loss, GaussianNLLLoss):
        store.store(group="loss", name=cls.__name__, node=loss_node(cls), provider="riskcvar")
    _REGISTERED.append(True)


def compose_config(
    name: str, overrides: Sequence[str] = (), return_hydra_config: bool = False
) -> DictConfig:
    """``conf/<name>.yaml`` (``train`` or ``generate``) composed with ``overrides`` as
    the entry point composes it, without running it: for tests, benchmarks and notebooks."""
    from hydra import compose, initialize_config_dir

    register()
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        return compose(name, overrides=list(overrides), return_hydra_config=return_hydra_config)


def compose_yaml(path: str | Path) -> DictConfig:
    """The config of one YAML file of a Hydra group (``conf/model/pconv_unet_paper.yaml``),
    its ``defaults`` list resolved -- what ``OmegaConf.load`` alone does not do (it keeps
    ``defaults`` as a key) -- within the file's directory, then ``conf/`` (absolute entries:
    ``/model/pconv_unet_lite@_here_`` in ``conf/model/ablation/``), and the schemas
    (``/loss/CVaRLoss``) from ``riskcvar.conf_schemas``."""
    from hydra import compose, initialize_config_dir

    path = Path(path).resolve()
    if not path.is_file():
        raise FileNotFoundError(f"no config file {path}")
    register()
    with initialize_config_dir(config_dir=str(path.parent), version_base=None):
        return compose(config_name=path.stem, overrides=[f"hydra.searchpath=[file://{CONF_DIR}]"])


def default_choice(group: str) -> str:
    """The option of ``group`` that ``conf/train.yaml``'s defaults list picks (``model`` ->
    ``pconv_unet_lite``): benchmarks time what ``make train`` trains."""
    for entry in OmegaConf.load(CONF_DIR / "train.yaml").get("defaults", []):
        if isinstance(entry, DictConfig) and group in entry:
            return str(entry[group])
    raise KeyError(f"conf/train.yaml picks no default for {group!r}")
