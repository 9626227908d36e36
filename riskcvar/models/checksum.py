"""Checksums of a model's weights, written when a checkpoint or ONNX file is saved and
verified when it is loaded: one flipped bit in a weight changes a costmap silently otherwise.

* Checkpoints: ``CKPT_CHECKSUM`` holds ``checkpoint_sha256(checkpoint)``: the names, dtypes,
  shapes and bytes of every tensor of the state dict, in name order, and the hyperparameters
  (the model and mapping configs that rebuild the network), and the training feature density
  (``CKPT_DENSITY``, ``riskcvar.unfamiliar``) and the validation split's alpha recalibration
  (``CKPT_CALIBRATION``, ``riskcvar.calibrate``) when the checkpoint has them;
  ``CostmapModule.on_save_checkpoint`` writes it.
* ONNX: metadata ``ONNX_CHECKSUM`` holds ``onnx_checksum(model, props)``, a JSON object of the
  SHA-256 of the serialized graph (its weights are the graph's initializers) and of every other
  metadata entry, by key, in key order. The metadata changes what the deployed model outputs
  (the alpha recalibration, the unfamiliar-terrain density and threshold, the mapping / model /
  robot configs), so an entry edited, copied from another model, added or removed is refused
  too. One digest per entry rather than one over all: the same coverage, and the error names
  the entry.
  Files exported before the metadata was covered hold the graph's hex digest alone. The stored
  value's form (a hex string, not a JSON object) tells them apart, not a second key: a marker
  key would be one more entry to drop or copy, with its own cases. Such a file loads with a
  warning that its metadata is not verified (its graph is); exporting it again covers it.
A file whose stored checksum disagrees is refused with ``WeightsChecksumError`` naming it; a
file without one (written before checksums) loads with a warning.
"""

from __future__ import annotations

import hashlib
import json
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch

from riskcvar.io.files import atomic_path
from riskcvar.models.metadata import CKPT_CALIBRATION, CKPT_CHECKSUM, CKPT_DENSITY, ONNX_CHECKSUM

#: Entries besides the weights and hyperparameters that the checksum covers when present, in
#: this order (a checkpoint without them hashes as before they were stored).
COVERED_KEYS = (CKPT_DENSITY, CKPT_CALIBRATION)


class WeightsChecksumError(ValueError):
    """A model file whose weights do not match the checksum stored in it."""


def weights_sha256(state: Mapping[str, Any]) -> str:
    """SHA-256 of a state dict's tensors (non-tensor entries are skipped)."""
    h = hashlib.sha256()
    for name in sorted(state):
        t = state[name]
        if not isinstance(t, torch.Tensor):
            continue
        t = t.detach().cpu().contiguous().reshape(-1)  # 0-d tensors cannot be viewed as bytes
        h.update(f"{name}|{t.dtype}|{tuple(state[name].shape)}|".encode())
        h.update(t.view(torch.uint8).numpy().tobytes() if t.numel() else b"")
    return h.hexdigest()


def checkpoint_sha256(checkpoint: Mapping[str, Any]) -> str:
    """SHA-256 of a checkpoint's weights (``weights_sha256``), hyperparameters and the
    ``COVERED_KEYS`` it has."""
    hp = json.dumps(checkpoint.get("hyper_parameters") or {}, sort_keys=True, default=repr)
    for key in COVERED_KEYS:
        if checkpoint.get(key) is not None:
            hp += json.dumps(checkpoint[key], sort_keys=True)
    return hashlib.sha256(
        (weights_sha256(checkpoint.get("state_dict", {})) + hp).encode()
    ).hexdigest()


def attach_to_checkpoint(
    path: str | Path, entries: Mapping[str, Any], out: str | Path | None = None
) -> Path:
    """Store ``entries`` (``COVERED_KEYS``) in the checkpoint at ``path`` (or a copy at
    ``out``), its checksum recomputed over them."""
    unknown = set(entries) - set(COVERED_KEYS)
    if unknown:
        raise ValueError(f"not a checkpoint entry the checksum covers: {sorted(unknown)}")
    path = Path(path)
    ckpt = torch.load(path, map_location="cpu", weights_only=True)
    ckpt.update(entries)
    ckpt[CKPT_CHECKSUM] = checkpoint_sha256(ckpt)
    out = Path(out) if out is not None else path
    out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(out) as tmp, open(tmp, "wb") as f:  # a failed write is an OSError
        torch.save(ckpt, f)
    return out


def verify_checkpoint(path: str | Path, checkpoint: Mapping[str, Any]) -> None:
    """Refuse a checkpoint whose ``state_dict`` does not match its stored checksum."""
    stored = checkpoint.get(CKPT_CHECKSUM)
    if stored is None:
        warnings.warn(f"{path}: no weights checksum (written before checksums)", stacklevel=2)
        return
    actual = checkpoint_sha256(checkpoint)
    if actual != stored:
        raise WeightsChecksumError(
            f"{path}: the weights or configs do not match the checkpoint's checksum (stored "
            f"{str(stored)[:12]}..., computed {actual[:12]}...): the file is corrupt"
        )


def onnx_graph_sha256(model: Any) -> str:
    """SHA-256 of an ``onnx.ModelProto``'s serialized graph (structure and weights)."""
    return hashlib.sha256(model.graph.SerializeToString(deterministic=True)).hexdigest()


def _entry_digests(props: Mapping[str, str]) -> dict[str, str]:
    """SHA-256 of each metadata entry's value but the checksum's own, in key order."""
    return {
        k: hashlib.sha256(props[k].encode()).hexdigest()
        for k in sorted(props)
        if k != ONNX_CHECKSUM
    }


def _digests(model: Any, props: Mapping[str, str]) -> dict[str, Any]:
    """The checksum object: the graph's digest and the entries' digests by key."""
    return {"graph": onnx_graph_sha256(model), "metadata": _entry_digests(props)}


def onnx_checksum(model: Any, props: Mapping[str, str]) -> str:
    """The ``ONNX_CHECKSUM`` value for ``model`` carrying the metadata ``props``: the digests of its
    graph and of every entry of ``props`` (``ONNX_CHECKSUM`` itself excepted), as JSON."""
    return json.dumps(_digests(model, props))


def _stored_digests(path: str | Path, stored: str) -> dict[str, Any] | None:
    """The stored checksum as ``{"graph": ..., "metadata": {...}}``, or None for a file that
    holds the graph's hex digest alone (exported before the metadata was covered)."""
    if not stored.lstrip().startswith("{"):
        return None
    try:
        digests = json.loads(stored)
    except json.JSONDecodeError as err:
        raise WeightsChecksumError(f"{path}: its {ONNX_CHECKSUM} is not JSON ({err})") from None
    if (
        not isinstance(digests, dict)
        or not isinstance(digests.get("graph"), str)
        or not isinstance(digests.get("metadata"), dict)
    ):
        raise WeightsChecksumError(
            f"{path}: its {ONNX_CHECKSUM} is not a riskcvar checksum (wants an object of a "
            '"graph" digest and "metadata" digests by key)'
        )
    return digests


def _mismatches(stored: Mapping[str, Any], actual: Mapping[str, Any]) -> list[str]:
    """What of the graph and the metadata differs between two ``onnx_checksum`` objects."""
    out = ["the graph and weights"] if stored["graph"] != actual["graph"] else []
    was, now = stored["metadata"], actual["metadata"]
    for keys, why in (
        (sorted(k for k in now.keys() & was.keys() if now[k] != was[k]),
         "edited, or copied from another model"),
        (sorted(now.keys() - was.keys()), "added after export"),
        (sorted(was.keys() - now.keys()), "removed after export"),
    ):  # fmt: skip
        if keys:
            entries = "entry" if len(keys) == 1 else "entries"
            out.append(f"the metadata {entries} {', '.join(keys)} ({why})")
    return out


def verify_onnx(path: str | Path, metadata: Mapping[str, str]) -> None:
    """Refuse an ONNX file whose graph or ``metadata`` (every entry, as the loader reads it)
    does not match the checksum stored in it; warn for a file whose checksum predates the
    metadata's coverage or which has none."""
    stored = metadata.get(ONNX_CHECKSUM)
    if stored is None:
        warnings.warn(f"{path}: no weights checksum in its metadata", stacklevel=2)
        return
    import onnx

    model = onnx.load(str(path))
    digests = _stored_digests(path, stored)
    if digests is None:  # a graph-only checksum
        actual = onnx_graph_sha256(model)
        if actual != stored:
            raise WeightsChecksumError(
                f"{path}: the graph and weights do not match the checksum in its metadata "
                f"(stored {stored[:12]}..., computed {actual[:12]}...): corrupt, or metadata "
                "copied from another model"
            )
        warnings.warn(
            f"{path}: its checksum covers the graph only (exported before riskcvar covered "
            "the metadata): its calibration, density and configs are not verified; export "
            "it again to cover them",
            stacklevel=2,
        )
        return
    wrong = "; ".join(_mismatches(digests, _digests(model, metadata)))
    if wrong:
        raise WeightsChecksumError(
            f"{path}: the checksum in its metadata ({ONNX_CHECKSUM}) does not match {wrong}"
        )
