"""``riskcvar-eval ckpt_path=<run>/checkpoints/last.ckpt [overrides]``: test a trained model
(``conf/eval.yaml``: ``train.yaml`` with ``fit: false``) on the ID split, the held-out worlds
and, with ``data.holdout=ENV``, the held-out environment, beside the handcrafted baseline, and
print the judge's table. The network is the checkpoint's (its recorded model and loss configs
replace the composed ones); ``data.root``, ``calibration=FILE`` or ``model.atom_snap`` apply as
in training. Results go to ``logs/eval/runs/<time>_eval``.
"""

from __future__ import annotations

import hydra
import torch
from omegaconf import DictConfig, OmegaConf, open_dict

from riskcvar.cli import run_command
from riskcvar.conf_schemas import CONF_DIR, register
from riskcvar.job import run
from riskcvar.models.metadata import ModelFileError


def with_checkpoint_model(cfg: DictConfig) -> DictConfig:
    """``cfg`` with the model and loss configs ``cfg.ckpt_path`` was trained with (the composed
    ``model.atom_snap`` and ``model.support`` kept: they change the test, not the network)."""
    path = cfg.get("ckpt_path")
    if not path:
        raise ValueError(
            "riskcvar-eval tests a checkpoint: give ckpt_path=<run>/checkpoints/X.ckpt"
        )
    try:
        hp = torch.load(path, map_location="cpu", weights_only=True).get("hyper_parameters")
    except FileNotFoundError:
        raise
    except Exception as err:  # pickle / zip errors of a file that is not a checkpoint
        raise ModelFileError(f"{path}: not a readable checkpoint ({err})") from None
    if not isinstance(hp, dict) or "model" not in hp or "loss" not in hp:
        raise ModelFileError(f"{path}: not a riskcvar checkpoint (no model and loss configs)")
    model = OmegaConf.create(hp["model"])
    model.atom_snap, model.support = cfg.model.atom_snap, cfg.model.support
    with open_dict(cfg):
        cfg.model = OmegaConf.merge(cfg.model, model)
        cfg.loss = OmegaConf.create(hp["loss"])
    return cfg


@hydra.main(config_path=str(CONF_DIR), config_name="eval", version_base="1.3")
def _hydra_main(cfg: DictConfig) -> None:
    run_command("riskcvar-eval", lambda: run(with_checkpoint_model(cfg)), [cfg.get("ckpt_path")])


def main() -> None:
    """The schemas registered, then Hydra (which reads ``sys.argv``)."""
    register()
    _hydra_main()


if __name__ == "__main__":
    main()
