"""A trained costmap model for deployment: a Lightning checkpoint (.ckpt) or an ONNX file.

Both give ``predictor.var_cvar(features, known, alpha, voxels)`` -> (VaR, CVaR) maps (H, W)
and carry the ``MappingConfig`` the model's training data were mapped with, so a robot's clouds
are mapped the same way, and the ``CostConfig`` its labels were made with (``cost``: the
model's robot, None for a model trained before it was recorded), so the handcrafted baseline
is the same robot's. A checkpoint holds them in its hyperparameters (``mapping``, ``cost``,
with ``model`` and ``voxels``: plain dicts, loaded with ``weights_only=True``); an ONNX file
written by ``riskcvar-export`` holds them in its metadata (``ONNX_CONFIGS``). The gaussian head's
VaR / CVaR need Phi^-1, which ONNX lacks: its file returns the head's maps (mu, log_var) and
the head's own ``var_cvar`` (``riskcvar.risk``) runs on them here.

A predictor with a ``calibration`` (``riskcvar.calibrate``: the one training fitted on its
validation split and stored in the checkpoint, recorded in an ONNX file by ``riskcvar-export``,
or ``--calibration FILE``, which replaces it) feeds the network alpha' = calibration(alpha)
for the alpha image it is asked for.

A predictor whose file carries the training feature density (``riskcvar.unfamiliar``: a
checkpoint of ``riskcvar.job``) has ``density`` and gives ``unfamiliar_score``, the squared
Mahalanobis distance of the scan's input-feature vector (for a density stored before, of its
bottleneck features: one more pass at a constant alpha).
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from riskcvar import shipped
from riskcvar.calibrate import Calibration, CalibrationFileError
from riskcvar.channels import VoxelSpec, with_handcrafted
from riskcvar.config import to_dataclass, to_dict
from riskcvar.cost import CostConfig
from riskcvar.mapping import MappingConfig
from riskcvar.models import HEADS, CostmapNet, ModelConfig, build_head, build_model
from riskcvar.models.checksum import verify_checkpoint, verify_onnx
from riskcvar.models.metadata import (
    CKPT_CALIBRATION,
    ONNX_CALIBRATION,
    ONNX_CONFIGS,
    ONNX_DENSITY,
    ModelFileError,
)
from riskcvar.models.onnx import onnx_session, run_onnx
from riskcvar.risk import project_onto_support
from riskcvar.unfamiliar import (
    INPUTS,
    FeatureDensity,
    bottleneck_features,
    checkpoint_density,
    input_features,
)

log = logging.getLogger("riskcvar.deploy")

MODEL_SUFFIXES = (".ckpt", ".onnx")


@dataclass
class Checkpoint:
    """What deployment needs from a training checkpoint: the network (eval mode, CPU), its
    model config and voxel spec, and the training data's mapping and cost configs (None if
    unrecorded)."""

    net: CostmapNet
    model: ModelConfig
    voxels: VoxelSpec
    mapping: MappingConfig | None
    path: Path
    density: FeatureDensity | None = None
    cost: CostConfig | None = None
    #: the validation split's alpha recalibration (``train.store_calibration``); None: none
    calibration: Calibration | None = None

    def mapping_for(self, override: MappingConfig | None = None) -> MappingConfig:
        """``override``, else the recorded mapping config; an error when there is neither, or
        when a voxel model would get voxels of another spec than it was built for."""
        if override is None and self.mapping is None:
            raise ModelFileError(
                f"{self.path}: the checkpoint records no mapping config (trained before it "
                "was recorded): pass one (--mapping)"
            )
        mapping = override or self.mapping
        if mapping.voxels != self.voxels and self.net.needs_voxels:
            raise ModelFileError(
                f"{self.path}: the mapping's voxels {mapping.voxels} differ from "
                f"the model's {self.voxels}"
            )
        return mapping


def load_checkpoint(path: str | Path) -> Checkpoint:
    """Rebuild the network of a ``CostmapModule`` checkpoint from its hyperparameters and
    state dict (no Lightning, no loss; ImageNet weights are not looked for: the state dict has
    the trained ones)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no checkpoint at {path}")
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # pickle / zip errors of a file that is not a checkpoint
        raise ModelFileError(f"{path}: not a readable checkpoint ({err})") from err
    hp = ckpt.get("hyper_parameters") if isinstance(ckpt, dict) else None
    if not hp or "model" not in hp or "state_dict" not in ckpt:
        raise ModelFileError(
            f"{path}: not a riskcvar CostmapModule checkpoint (no "
            "hyper_parameters.model or state_dict)"
        )
    verify_checkpoint(path, ckpt)
    model = to_dataclass(ModelConfig, hp["model"])
    model = replace(model, linknet_voxel=replace(model.linknet_voxel, pretrained=None))
    voxels = to_dataclass(VoxelSpec, hp.get("voxels"))
    mapping = to_dataclass(MappingConfig, hp["mapping"]) if hp.get("mapping") else None
    cost = to_dataclass(CostConfig, hp["cost"]) if hp.get("cost") else None
    if mapping is not None and mapping.voxels != voxels:
        raise ModelFileError(
            f"{path}: the model's voxels {voxels} differ from its mapping's {mapping.voxels}"
        )
    net = build_model(model, voxels)
    state = {k[len("net.") :]: v for k, v in ckpt["state_dict"].items() if k.startswith("net.")}
    broken = [k for k, v in state.items() if v.is_floating_point() and not v.isfinite().all()]
    if broken:
        raise ModelFileError(f"{path}: non-finite weights in {len(broken)} tensor(s), e.g. "
                             f"{broken[0]}: the training diverged")  # fmt: skip
    try:
        net.load_state_dict(state)
    except RuntimeError as err:
        raise ModelFileError(f"{path}: weights do not fit its model config: {err}") from err
    try:
        density = checkpoint_density(ckpt, str(path))
        stored = ckpt.get(CKPT_CALIBRATION)
        calibration = None if stored is None else Calibration.from_dict(stored, str(path))
    except ValueError as err:
        raise ModelFileError(str(err)) from None
    return Checkpoint(net.eval(), model, voxels, mapping, path, density, cost, calibration)


class Predictor:
    """VaR / CVaR of one grid of mapping features; see the module docstring."""

    mapping: MappingConfig
    needs_voxels: bool
    #: the model reads the handcrafted costmap's mu and sigma beside the features
    handcrafted_inputs: bool
    #: ... and its five component costs after them
    handcrafted_components: bool = False
    path: Path
    #: the monotone map target alpha -> the network's alpha; None runs the network at alpha
    calibration: Calibration | None = None
    #: the training feature density; None: the file carries none, no unfamiliar score
    density: FeatureDensity | None = None
    #: the robot the model's labels were made for; None: unrecorded (an older model)
    cost: CostConfig | None = None

    def var_cvar(
        self,
        features: np.ndarray,
        known: np.ndarray,
        alpha: np.ndarray,
        voxels: np.ndarray | None = None,
        handcrafted: tuple[np.ndarray, ...] | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """(VaR, CVaR), each (H, W) float32, of ``features`` (10, H, W), ``known`` (H, W),
        ``alpha`` (H, W), for voxel models ``voxels`` (C, Hv, Wv), and for models with
        ``handcrafted_inputs`` the handcrafted costmap's ``(mu, sigma)`` (H, W) each, or
        ``(mu, sigma, components)`` with ``CostMap.component_stack()`` (5, H, W), which
        models with ``handcrafted_components`` need."""
        if self.calibration is not None:
            alpha = self.calibration(np.asarray(alpha, np.float32))
        var, cvar = self._run(self._inputs(features, known, alpha, voxels, handcrafted))
        var, cvar = np.asarray(var, np.float32)[0, 0], np.asarray(cvar, np.float32)[0, 0]
        on = np.asarray(known, bool)
        bad = int(
            np.count_nonzero(~np.isfinite(var[on])) + np.count_nonzero(~np.isfinite(cvar[on]))
        )
        if bad:  # a costmap is never NaN where the map is known: broken weights or inputs
            raise ModelFileError(f"{self.path}: the network gave {bad} non-finite VaR / CVaR "
                                 f"values on {int(on.sum())} known cells")  # fmt: skip
        return var, cvar

    def unfamiliar_score(
        self,
        features: np.ndarray,
        known: np.ndarray,
        voxels: np.ndarray | None = None,
        handcrafted: tuple[np.ndarray, ...] | None = None,
    ) -> float:
        """The scan's unfamiliar-terrain score (inputs as ``var_cvar``'s); NaN without
        ``density`` or known cells."""
        if self.density is None or not np.asarray(known).any():
            return float("nan")
        if self.density.features == INPUTS:
            x = input_features(features[None], np.asarray(known)[None])
        else:
            alpha = np.full(known.shape, self.density.alpha, np.float32)
            x = self._bottleneck(self._inputs(features, known, alpha, voxels, handcrafted))
        return float(self.density.score(x)[0])

    def _inputs(
        self,
        features: np.ndarray,
        known: np.ndarray,
        alpha: np.ndarray,
        voxels: np.ndarray | None,
        handcrafted: tuple[np.ndarray, ...] | None,
    ) -> list[np.ndarray]:
        """The network's batch-of-one inputs, checked against the grid."""
        if self.handcrafted_inputs:
            if handcrafted is None:
                raise ValueError(f"{self.path}: this model needs the handcrafted mu and sigma")
            mu, sigma, *rest = handcrafted
            components = None
            if self.handcrafted_components:
                if not rest:
                    raise ValueError(f"{self.path}: this model needs the handcrafted component "
                                     "costs (CostMap.component_stack())")  # fmt: skip
                components = rest[0]
            features = with_handcrafted(features, mu[None], sigma[None], components)
        shape = self.mapping.grid.shape
        if features.shape[1:] != shape or known.shape != shape or alpha.shape != shape:
            raise ValueError(
                f"{self.path}: inputs {features.shape} / {known.shape} / "
                f"{alpha.shape} do not fit its {shape} grid"
            )
        if self.needs_voxels and voxels is None:
            raise ValueError(f"{self.path}: this model needs the voxel grid")
        inputs = [  # no copies of float32 maps: the networks read their inputs, never write
            features[None].astype(np.float32, copy=False),
            known[None, None].astype(np.float32, copy=False),
            alpha[None, None].astype(np.float32, copy=False),
        ]
        if self.needs_voxels:
            inputs.append(voxels[None].astype(np.float32))
        return inputs

    def _run(self, inputs: list[np.ndarray]) -> tuple[Any, Any]:
        raise NotImplementedError

    def _bottleneck(self, inputs: list[np.ndarray]) -> np.ndarray:
        raise NotImplementedError


class TorchPredictor(Predictor):
    """A checkpoint's network in eager PyTorch (CPU)."""

    def __init__(self, ckpt: Checkpoint, mapping: MappingConfig) -> None:
        self.net, self.mapping, self.path = ckpt.net.eval(), mapping, ckpt.path
        self.needs_voxels = self.net.needs_voxels
        self.handcrafted_inputs = self.net.handcrafted_inputs
        self.handcrafted_components = self.net.handcrafted_components
        self.head = ckpt.model.head
        self.density = ckpt.density
        self.cost = ckpt.cost
        self.calibration = ckpt.calibration

    @torch.no_grad()
    def _run(self, inputs: list[np.ndarray]) -> tuple[Any, Any]:
        return tuple(t.numpy() for t in self.net.var_cvar(*map(torch.from_numpy, inputs)))

    def _bottleneck(self, inputs: list[np.ndarray]) -> np.ndarray:
        return bottleneck_features(self.net, *map(torch.from_numpy, inputs))


class OnnxPredictor(Predictor):
    """An exported model in onnxruntime; the head's maps go through the head's ``var_cvar``
    when the file returns maps (the gaussian head)."""

    def __init__(
        self, path: Path, mapping: MappingConfig | None = None, threads: int | None = None
    ) -> None:
        self.path = path
        try:
            self.session = onnx_session(path, threads)
        except Exception as err:  # onnxruntime's InvalidProtobuf / Fail
            raise ModelFileError(f"{path}: not a readable ONNX model ({err})") from err
        meta = self.session.get_modelmeta().custom_metadata_map
        verify_onnx(path, meta)
        names = [o.name for o in self.session.get_outputs()]
        self.scored = names[-1:] == ["bottleneck"]  # a bottleneck density's features
        names = names[:-1] if self.scored else names
        inputs = [i.name for i in self.session.get_inputs()]
        self.needs_voxels = "voxels" in inputs
        self.outputs = meta.get("riskcvar.outputs") or (
            "var_cvar" if names == ["var", "cvar"] else "maps"
        )
        self.head = meta.get("riskcvar.head") or _head_of(names)
        if self.outputs == "maps":
            if self.head not in HEADS:
                raise ModelFileError(f"{path}: outputs {names} match no head ({sorted(HEADS)})")
            self.head_module = build_head(self.head)
        model = json.loads(meta.get("riskcvar.model", "{}"))
        support = model.get("support")
        self.handcrafted_inputs = bool(model.get("handcrafted_inputs", False))
        self.handcrafted_components = bool(model.get("handcrafted_components", False))
        self.support = None if support is None else tuple(support)
        self.atom_snap = float(model.get("atom_snap", 0.0))
        if mapping is None:
            if "riskcvar.mapping" not in meta:
                raise ModelFileError(
                    f"{path}: no mapping config in its metadata (not written "
                    "by riskcvar-export): pass one (--mapping)"
                )
            mapping = to_dataclass(MappingConfig, json.loads(meta["riskcvar.mapping"]))
        self.mapping = mapping
        if "riskcvar.cost" in meta:
            self.cost = to_dataclass(CostConfig, json.loads(meta["riskcvar.cost"]))
        if ONNX_CALIBRATION in meta:
            try:
                self.calibration = Calibration.from_dict(
                    json.loads(meta[ONNX_CALIBRATION]), str(path)
                )
            except json.JSONDecodeError as err:
                raise CalibrationFileError(
                    f"{path}: its {ONNX_CALIBRATION} is not JSON ({err})"
                ) from None
        if ONNX_DENSITY in meta:
            try:
                density = FeatureDensity.from_dict(json.loads(meta[ONNX_DENSITY]), str(path))
            except ValueError as err:  # JSONDecodeError is one
                raise ModelFileError(f"{path}: its {ONNX_DENSITY}: {err}") from None
            if density.features == INPUTS or self.scored:  # else: no features to score
                self.density = density
        h, w = self.session.get_inputs()[0].shape[2:]
        if (h, w) != mapping.grid.shape:
            raise ModelFileError(
                f"{path}: exported for a {h} x {w} grid, the mapping config's "
                f"is {mapping.grid.shape}: export it again for this grid "
                "(riskcvar-export --grid-size)"
            )

    def _run(self, inputs: list[np.ndarray]) -> tuple[Any, Any]:
        out = run_onnx(self.session, inputs)
        if self.scored:
            out = out[:-1]
        if self.outputs == "var_cvar":
            return out[0], out[1]
        maps = {k: torch.from_numpy(v) for k, v in zip(self.head_module.keys, out, strict=True)}
        var, cvar = project_onto_support(
            *self.head_module.var_cvar(maps, torch.from_numpy(inputs[2])), self.support,
            self.atom_snap,
        )  # fmt: skip
        return var.numpy(), cvar.numpy()

    def _bottleneck(self, inputs: list[np.ndarray]) -> np.ndarray:
        return run_onnx(self.session, inputs)[-1].astype(np.float64)


def _head_of(output_names: list[str]) -> str:
    return next((name for name, cls in HEADS.items() if list(cls.keys) == output_names), "?")


def load_predictor(
    path: str | Path | None = None,
    mapping: MappingConfig | None = None,
    threads: int | None = None,
) -> Predictor:
    """A ``.ckpt`` or ``.onnx`` model (by suffix), or with ``path`` None the shipped default
    (``riskcvar.shipped``: its export for ``mapping``'s grid if there is one); ``mapping``
    overrides the recorded config."""
    if path is None:
        path = shipped.default_model(None if mapping is None else mapping.grid)
        log.info("no --model given: %s", shipped.describe())
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no model file at {path}")
    suffix = path.suffix.lower()
    if suffix == ".onnx":
        pred: Predictor = OnnxPredictor(path, mapping, threads)
    elif suffix == ".ckpt":
        ckpt = load_checkpoint(path)
        pred = TorchPredictor(ckpt, ckpt.mapping_for(mapping))
    else:
        raise ModelFileError(f"{path}: unknown model format {suffix!r} (use {MODEL_SUFFIXES})")
    g = pred.mapping.grid
    log.info(
        "model %s (%s head): %d x %d grid at %g m", path, pred.head, g.size, g.size, g.resolution
    )
    if pred.calibration is not None:
        log.info(
            "alpha calibrated by the file's own calibration (%s)",
            pred.calibration.source or "no source",
        )
    if pred.density is None:
        log.info("no training feature density in %s: no unfamiliar-terrain score", path)
    return pred


def onnx_metadata(ckpt: Checkpoint, mapping: MappingConfig, outputs: str) -> dict[str, str]:
    """The metadata ``riskcvar-export`` writes into an ONNX file (``ONNX_CONFIGS``; no
    ``riskcvar.cost`` for a checkpoint that records no robot)."""
    values = (
        to_dict(mapping),
        to_dict(ckpt.model),
        to_dict(ckpt.voxels),
        outputs,
        ckpt.model.head,
        ckpt.path.name,
        None if ckpt.cost is None else to_dict(ckpt.cost),
    )
    return {
        k: v if isinstance(v, str) else json.dumps(v)
        for k, v in zip(ONNX_CONFIGS, values, strict=True)
        if v is not None
    }
