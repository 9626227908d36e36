"""The packaged default model: ``make train-full``'s seed-0 model, put here by ``make ship``
(``riskcvar.commands.ship``), so that a user maps a scan before training anything.

The directory holds the training checkpoint without its optimizer state (``default.ckpt``),
its ONNX exports for the grids in ``card.json`` (the model's own 160 x 160 cells of 0.25 m, and
the paper's 400 x 400 of 0.1 m for the stream), and ``card.json``: the files with their grids
and SHA-256, the weights' checksum, the command, data and seed that made it, and its per-alpha
judge tables (docs/model-card.md renders them). Each model file carries its own weights
checksum, verified when it is loaded (``riskcvar.models.checksum``).

``default_model(grid)`` picks the file a deployment loads: the ONNX export for that grid where
one is shipped (onnxruntime, fastest), else the checkpoint (eager PyTorch runs on any grid).
``RULE`` (``fallback.json``) is the fallback rule (``riskcvar.fallback``) that
``riskcvar-costmap`` and ``riskcvar-stream`` apply (``riskcvar.deploy.deployed_rule``) to any
model that carries its training feature density, unless ``--fallback RULE`` or
``--no-fallback``: fitted on the joint score over ``make sweep``'s six leave-one-environment-out
runs, so no held-out environment has to be labelled.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from riskcvar.errors import InputError
from riskcvar.grid import GridSpec

#: where the shipped files lie, and their names
SHIPPED = Path(__file__).resolve().parent
CARD, CHECKPOINT, RULE = "card.json", "default.ckpt", "fallback.json"


class NoShippedModel(InputError):
    """This installation has no shipped model (a checkout before ``make ship``)."""


def card(directory: Path = SHIPPED) -> dict[str, Any]:
    """The shipped model's card (``card.json``)."""
    path = directory / CARD
    if not path.is_file():
        raise NoShippedModel(
            f"no model is shipped in {directory} (no {CARD}): give --model FILE, or run "
            "make train-full and then make ship"
        )
    return json.loads(path.read_text())


def default_model(grid: GridSpec | None = None, directory: Path = SHIPPED) -> Path:
    """The shipped model file for ``grid`` (None: the model's own grid): the ONNX export made
    for that grid if there is one, else the checkpoint."""
    info = card(directory)
    want = info["grid"] if grid is None else {"size": grid.size, "resolution": grid.resolution}
    for name, g in info.get("onnx", {}).items():
        if g["size"] == want["size"] and abs(g["resolution"] - want["resolution"]) < 1e-9:
            return directory / name
    return directory / info.get("checkpoint", CHECKPOINT)


def describe(directory: Path = SHIPPED) -> str:
    """One line naming the shipped model, for the logs of the commands that use it."""
    info = card(directory)
    return (
        f"the shipped default model ({info['model']}, loss {info['loss']}, data={info['data']}, "
        f"seed {info['seed']}; docs/model-card.md)"
    )
