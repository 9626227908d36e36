"""Turning Hydra / OmegaConf nodes into the dataclasses that configure each part, and where
the configs under ``conf/`` are (``CONF_DIR``; ``riskcvar.conf_schemas`` composes them).

Every part of the pipeline is configured by a dataclass (``MappingConfig``, ``CostConfig``,
...), the one source of its defaults: the YAML under ``conf/`` holds only what differs, and
``riskcvar.conf_schemas`` makes the dataclasses Hydra's schemas, so a misspelt key fails at
compose. ``to_dataclass`` merges a node onto the dataclass defaults, so unknown keys and wrong
types fail loudly there too (a file read without Hydra, a checkpoint's or a dataset's config).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, TypeVar

from omegaconf import DictConfig, OmegaConf

T = TypeVar("T")


def _conf_dir() -> Path:
    """The Hydra config tree: the checkout's top-level ``conf/`` (a source tree, an editable
    install), or the copy a wheel carries inside the package (``setup.py`` maps ``conf/`` to
    ``riskcvar/conf``), so an installed package finds it from any directory."""
    here = Path(__file__).resolve().parent
    packaged = here / "conf"
    return packaged if packaged.is_dir() else here.parent / "conf"


#: the one source of the Hydra configs (``conf/``)
CONF_DIR = _conf_dir()


def to_dataclass(cls: type[T], node: Any = None) -> T:
    """Build ``cls`` (a dataclass, nested ones included) from a dict / DictConfig / instance."""
    if isinstance(node, cls):
        return node
    base = structured_node(cls)
    if node is not None:
        if dataclasses.is_dataclass(node):
            node = OmegaConf.structured(node)
        base = OmegaConf.merge(
            base, node if isinstance(node, DictConfig) else OmegaConf.create(node)
        )
    return OmegaConf.to_object(base)


def structured_node(cls: type) -> DictConfig:
    """``cls``'s typed node (its defaults; unknown keys and wrong types refused), writable at
    every depth: frozen dataclasses (GridSpec, VoxelSpec) put read-only flags on their nodes,
    which would refuse merges and Hydra's composition and overrides. ``to_object`` builds frozen
    instances again."""
    node = OmegaConf.structured(cls)
    _writable(node)
    return node


def _writable(node: DictConfig) -> None:
    OmegaConf.set_readonly(node, False)
    for key in node:
        child = node._get_node(key)
        if isinstance(child, DictConfig):
            _writable(child)


def to_dict(obj: Any) -> dict[str, Any]:
    """Plain-dict form of a config dataclass (for saving with a dataset or a checkpoint)."""
    return OmegaConf.to_container(OmegaConf.structured(obj), resolve=True)


def differences(a: Any, b: Any, ignore: tuple[str, ...] = ()) -> dict[str, tuple[Any, Any]]:
    """The dotted keys (``robot.max_step``) whose values differ between two configs (dataclass
    instances or dicts), with both values, in key order; keys in ``ignore`` are left out."""
    flat_a, flat_b = _flatten(_plain(a)), _flatten(_plain(b))
    keys = sorted(flat_a.keys() | flat_b.keys())
    return {
        k: (flat_a.get(k), flat_b.get(k))
        for k in keys
        if k not in ignore and flat_a.get(k) != flat_b.get(k)
    }


def _plain(config: Any) -> dict[str, Any]:
    if dataclasses.is_dataclass(config):
        return to_dict(config)
    if isinstance(config, DictConfig):
        return OmegaConf.to_container(config, resolve=True)
    return dict(config)


def _flatten(node: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in node.items():
        if isinstance(value, dict):
            out.update(_flatten(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out
