"""What a model file carries besides its weights, named in one place: the entries a training
checkpoint holds and the properties an ONNX file's metadata holds (written by training and
``riskcvar-export``, read by deployment and verified by ``riskcvar.models.checksum``), and
``load_section``, one config section read from a YAML file, a ``dataset.yaml`` or a checkpoint.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

#: checkpoint entries: the weights' checksum, the training feature density
#: (``riskcvar.unfamiliar``), the validation split's alpha recalibration (``riskcvar.calibrate``)
CKPT_CHECKSUM = "riskcvar_weights_sha256"
CKPT_DENSITY = "riskcvar_feature_density"
CKPT_CALIBRATION = "riskcvar_calibration"

#: ONNX metadata: the checksum of the graph and of every other entry, the density, the calibration
ONNX_CHECKSUM = "riskcvar.weights_sha256"
ONNX_DENSITY = "riskcvar.feature_density"
ONNX_CALIBRATION = "riskcvar.calibration"
#: ONNX metadata of the configs (JSON) and of what the graph returns
ONNX_CONFIGS = (
    "riskcvar.mapping",
    "riskcvar.model",
    "riskcvar.voxels",
    "riskcvar.outputs",
    "riskcvar.head",
    "riskcvar.checkpoint",
    "riskcvar.cost",
)


class ModelFileError(ValueError):
    """A model file that cannot be used; the message names the file."""


def load_section(cls: type, path: str | Path, section: str) -> Any:
    """A config dataclass from a YAML file: the file itself (``conf/mapping/*.yaml``), its
    ``section`` (a dataset's ``dataset.yaml``), or, for a ``.ckpt``, the checkpoint's recorded
    ``section`` (its training data's mapping)."""
    import torch
    from omegaconf import OmegaConf

    from riskcvar.config import to_dataclass

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no config file at {path}")
    if path.suffix.lower() == ".ckpt":
        try:
            ckpt = torch.load(path, map_location="cpu", weights_only=True)
        except Exception:  # pickle / zip errors of a file that is no checkpoint
            raise ModelFileError(
                f"{path}: not a readable checkpoint (torch cannot load it)"
            ) from None
        hp = ckpt.get("hyper_parameters") if isinstance(ckpt, dict) else None
        if not isinstance(hp, dict):
            raise ModelFileError(f"{path}: not a riskcvar training checkpoint (it records no "
                                 "configs)")  # fmt: skip
        if not hp.get(section):
            raise ValueError(f"{path}: the checkpoint records no {section!r} config")
        return to_dataclass(cls, hp[section])
    try:
        node = OmegaConf.load(path)
        if section in node and section not in {f.name for f in dataclasses.fields(cls)}:
            node = node[section]
        return to_dataclass(cls, node)
    except Exception as err:  # omegaconf's validation errors name the key
        raise ValueError(f"{path}: not a {cls.__name__} config ({err})") from err
