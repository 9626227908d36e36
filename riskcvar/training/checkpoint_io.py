"""Checkpoints written atomically: Lightning's ``TorchCheckpointIO`` writes the file in place,
so a full disk or a kill mid-write leaves a truncated ``last.ckpt`` that neither resumes nor
deploys. Here it writes a temporary file beside it, then renames it (``riskcvar.io.files``)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch
from lightning.pytorch.plugins.io import TorchCheckpointIO

from riskcvar.io.files import atomic_path


class AtomicCheckpointIO(TorchCheckpointIO):
    """``TorchCheckpointIO`` whose save leaves the previous checkpoint or the new one, whole."""

    def save_checkpoint(
        self, checkpoint: dict[str, Any], path: str | Path, storage_options: Any = None
    ) -> None:
        if storage_options is not None:
            raise TypeError("AtomicCheckpointIO takes no storage_options (a local file system)")
        with atomic_path(path) as tmp, open(tmp, "wb") as f:  # a failed write is an OSError
            torch.save(checkpoint, f)
