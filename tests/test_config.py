"""The configs under conf: the dataclasses are their schemas and hold every default,
the YAML files only what differs; a misspelt key in any group fails at compose, naming it."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
from hydra.errors import ConfigCompositionException
from hydra.utils import instantiate
from omegaconf import OmegaConf

from riskcvar.alpha import EVAL_ALPHAS
from riskcvar.conf_schemas import DataNode, check_train_config, compose_config, compose_yaml
from riskcvar.config import CONF_DIR, structured_node, to_dataclass, to_dict
from riskcvar.cost import CostConfig
from riskcvar.data.augment import AugmentConfig
from riskcvar.data.bag_import import BagImportConfig
from riskcvar.data.config import DataConfig, HeldoutWorlds, data_config
from riskcvar.grid import GridSpec
from riskcvar.losses import CVaRLoss, EmpiricalRiskLoss, GaussianNLLLoss, L1Loss
from riskcvar.mapping import MappingConfig
from riskcvar.models import ModelConfig, PConvUNetConfig
from riskcvar.sim.recording import SimConfig

#: (group, file name, body) of a config file with a misspelt key, and the key
MISSPELT = [
    ("data", "typo", "defaults: [small, _self_]\nlabls: {truth_subsamples: 1}\n", "labls"),
    ("data", "typo", "defaults: [tiny, _self_]\nsim: {lidar: {n_colums: 8}}\n", "n_colums"),
    ("model", "typo", "defaults: [pconv_unet_lite, _self_]\npconv_unet: {dept: 3}\n", "dept"),
    ("model", "typo", "backbone: pconv_unet\nsuport: [0.0, 1.0]\n", "suport"),
    ("loss", "typo", "defaults: [cvar, _self_]\nlamda_v: 3.0\n", "lamda_v"),
    ("mapping", "typo", "elevaton: {sensor_sigma: 0.1}\n", "elevaton"),
    ("cost", "typo", "robot: {max_stp: 0.2}\n", "max_stp"),
    ("experiment", "typo", "# @package _global_\nmodule: {monotonic_evry: 2}\n", "monotonic_evry"),
    ("experiment", "typo", "# @package _global_\nsed: 3\n", "sed"),
    ("experiment", "typo", "# @package _global_\ndata: {batch_sise: 2}\n", "batch_sise"),
]
#: how train selects each group's option ``typo`` (mapping and cost sit under data)
SELECT = {"mapping": "mapping@data.mapping=typo", "cost": "cost@data.cost=typo"}


@pytest.mark.parametrize(("group", "name", "body", "key"), MISSPELT)
def test_a_misspelt_key_in_any_group_fails_at_compose_naming_it(tmp_path, group, name, body, key):
    (tmp_path / group).mkdir()
    (tmp_path / group / f"{name}.yaml").write_text(body)
    select = SELECT.get(group, f"{group}={name}")
    with pytest.raises(ConfigCompositionException, match=key):
        compose_config("train", [f"hydra.searchpath=[file://{tmp_path}]", select])


@pytest.mark.parametrize(
    "override",
    ["data.grid.sise=3", "model.hed=point", "module.label_sourc=mu", "data.sim.lidar.n_colums=8"],
)
def test_a_misspelt_override_fails_naming_it(override):
    with pytest.raises(ConfigCompositionException, match=override.split("=")[0]):
        compose_config("train", [override])


@pytest.mark.parametrize("key", ["sed", "module.optimizer_lr", "data.grid.sise", "model.hed"])
def test_a_key_added_with_plus_fails_at_start_naming_it(key):
    """``+key=value`` adds a key past the schema on purpose: the run refuses it before it
    starts (``riskcvar.job.build``)."""
    cfg = compose_config("train", [f"+{key}=1"])
    with pytest.raises(ValueError, match=rf"unknown key\(s\) {key} "):
        check_train_config(cfg)
    check_train_config(compose_config("train", ["+trainer.strategy=ddp_spawn"]))  # Lightning's


def test_wrong_types_fail_at_compose():
    with pytest.raises(ConfigCompositionException, match="label_draws"):
        compose_config("generate", ["data.label_draws=many"])


def test_the_data_files_hold_only_what_differs():
    """data=small is DataConfig's defaults but its held-out worlds; tiny and paper change
    what they name; every other field is the dataclass default."""
    small = data_config(compose_config("generate", ["data=small"]).data)
    held = HeldoutWorlds(worlds=2, samples_per_world=6)
    assert small == dataclasses.replace(DataConfig(), heldout_worlds=held)
    assert small.mapping == MappingConfig() and small.cost == CostConfig()
    tiny = data_config(compose_config("generate", ["data=tiny"]).data)
    assert tiny.mapping == MappingConfig(grid=GridSpec(32, 0.25)) and tiny.cost == CostConfig()
    sim = SimConfig()
    assert tiny.sim == dataclasses.replace(
        sim, history_s=1.0, lidar=dataclasses.replace(sim.lidar, n_columns=900),
        cameras=dataclasses.replace(sim.cameras, enabled=False),
    )  # fmt: skip
    assert tiny.labels.interaction == DataConfig().labels.interaction
    paper = data_config(compose_config("generate", ["data=paper"]).data)
    assert paper.mapping.grid == paper.grid == GridSpec(400, 0.1)  # one grid, from `grid`
    loading = compose_config("train", ["data=small"]).data
    assert loading.batch_size == 4 and loading.reference_values == 2_000_000  # LoadingConfig's


def test_frozen_nodes_take_overrides_and_the_mapping_follows_the_grid():
    cfg = data_config(compose_config("generate", ["data.grid.size=64"]).data)
    assert cfg.grid == cfg.mapping.grid == GridSpec(64, 0.25)
    cfg = data_config(compose_config("generate", ["data.mapping.voxels.voxel_size=1.0"]).data)
    assert cfg.mapping.voxels.voxel_size == 1.0 and cfg.mapping.voxels.z_max == 3.0


def test_the_train_config_defaults_come_from_the_dataclasses():
    cfg = compose_config("train")
    lite = PConvUNetConfig(depth=4, widths=[8, 16, 16, 32], kernels=[3], decoder_kernels=[1, 3],
                           final_kernel=1)  # fmt: skip
    # make train's model: the lite U-Net reading the handcrafted costmap, the residual head
    assert to_dataclass(ModelConfig, cfg.model) == ModelConfig(
        support=[0.0, 1.0], atom_snap=0.06, pconv_unet=lite, head="cvar_residual_certain",
        handcrafted_inputs=True, handcrafted_components=True,
    )  # fmt: skip
    assert instantiate(cfg.loss) == CVaRLoss(fit="mean") and cfg.threads == 1
    assert to_dataclass(AugmentConfig, cfg.module.augment) == AugmentConfig()
    assert tuple(cfg.module.eval_alphas) == EVAL_ALPHAS and cfg.module.label_source == "draws"
    assert cfg.module.optimizer.lr == 2e-3 and cfg.module.scheduler.max_lr == 2e-3
    assert cfg.seed == 0 and cfg.ckpt_path is None and cfg.test is True and cfg.fit is True
    assert cfg.module.draws_per_step == 1 and cfg.val_calibration is False
    assert cfg.trainer.max_epochs == 30 and "model_checkpoint" in cfg.callbacks


@pytest.mark.parametrize(
    ("loss", "built", "head"),
    [("cvar", CVaRLoss(), None), ("cvar_mean", CVaRLoss(fit="mean"), None),
     ("l1", L1Loss(), "point"), ("gaussian_nll", GaussianNLLLoss(), "gaussian"),
     ("empirical_risk", EmpiricalRiskLoss(), None), ("CVaRLoss", CVaRLoss(), None)],
)  # fmt: skip
def test_loss_files_start_from_their_class(loss, built, head):
    """The CVaR losses keep the model's own head (None); the baselines set theirs."""
    cfg = compose_config("train", [f"loss={loss}"])
    assert instantiate(cfg.loss) == built
    assert cfg.model.head == (head or compose_config("train").model.head)


def _option(path: Path) -> str:
    """A model file's option name (``pconv_unet_lite``, ``ablation/pconv_unet_lite_hc``)."""
    return path.relative_to(CONF_DIR / "model").with_suffix("").as_posix()


@pytest.mark.parametrize("path", sorted((CONF_DIR / "model").rglob("*.yaml")), ids=_option)
def test_every_model_file_builds_the_same_alone_and_in_train(path: Path):
    alone = to_dataclass(ModelConfig, compose_yaml(path))
    option = _option(path)
    assert alone == to_dataclass(ModelConfig, compose_config("train", [f"model={option}"]).model)
    assert alone.support == [0.0, 1.0] and alone.atom_snap == 0.06


def test_files_read_without_hydra_are_the_dataclass_defaults():
    """riskcvar-import-bag and riskcvar-costmap read these with OmegaConf alone."""
    for cls, rel in ((MappingConfig, "mapping/default.yaml"), (CostConfig, "cost/spot.yaml"),
                     (BagImportConfig, "deploy/import_bag.yaml")):  # fmt: skip
        assert to_dataclass(cls, OmegaConf.load(CONF_DIR / rel)) == cls(), rel


def test_full_configs_written_before_still_load(tmp_path):
    """Old files repeated every field (and datasets and checkpoints save them all): they
    still build the same dataclasses."""
    for cls in (MappingConfig, CostConfig, BagImportConfig, DataConfig):
        path = tmp_path / f"{cls.__name__}.yaml"
        path.write_text(OmegaConf.to_yaml(to_dict(cls())))
        assert to_dataclass(cls, OmegaConf.load(path)) == cls()


def _leaves(node: dict, prefix: str = ""):
    for key, value in node.items():
        if isinstance(value, dict) and value:
            yield from _leaves(value, f"{prefix}{key}.")
        else:
            yield f"{prefix}{key}", value


def _base(group: str, parents: list[str]) -> dict:
    """What a file of ``group`` starts from: its parent file's config, or its dataclass's."""
    if group in ("model", "ablation"):
        parent = parents[0].removeprefix("/model/").split("@")[0] if parents else None
        node = compose_yaml(CONF_DIR / "model" / f"{parent}.yaml") if parents else None
        return to_dict(to_dataclass(ModelConfig, node))
    if group == "data":
        if parents:
            cfg = compose_config("generate", [f"data={parents[0]}"]).data
            return OmegaConf.to_container(cfg, resolve=True)
        return OmegaConf.to_container(structured_node(DataNode))
    cls = {"mapping": MappingConfig, "cost": CostConfig, "deploy": BagImportConfig}[group]
    return to_dict(cls())


SCHEMA_GROUPS = ("data", "model", "mapping", "cost", "deploy")


@pytest.mark.parametrize(
    "path",
    sorted(p for g in SCHEMA_GROUPS for p in (CONF_DIR / g).rglob("*.yaml")),
    ids=lambda p: f"{p.parent.name}/{p.stem}",
)
def test_config_files_hold_only_what_differs(path: Path):
    """No value in a file repeats what it starts from (its parent file or its dataclass): the
    dataclasses stay the one source of defaults."""
    body = OmegaConf.to_container(OmegaConf.load(path))
    parents = [d for d in body.pop("defaults", []) if isinstance(d, str) and d != "_self_"]
    base = OmegaConf.create(_base(path.parent.name, parents))
    same = [k for k, v in _leaves(body) if OmegaConf.select(base, k, default=object()) == v]
    assert not same, f"{path.name} repeats the values it starts from: {same}"
