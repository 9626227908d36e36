"""Writing a dataset that can be resumed, for every producer (the simulator's generation and
the bag import): what a sample file holds, its manifest row, and the journal.

A producer opens its root with ``open_dataset`` (which refuses a dataset made with other
settings and says which samples are already complete), writes each new sample with
``write_entry`` (atomic, checksummed; safe in worker processes), appends the returned row to
the journal in one process,. An interrupted run started
again does only what is missing. ``store.write_manifest`` ends a run.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from riskcvar.data.store import as_float16, completed, prepare_root, repair_journal, write_sample
from riskcvar.frames import euler

#: What a sample file holds: name -> (dtype on disk, shape, meaning). K label draws, H x W grid.
SAMPLE_ARRAYS: dict[str, tuple[str, str, str]] = {
    "features": ("float16", "(10, H, W)", "network inputs, riskcvar.channels order"),
    "voxels": ("float16", "(C, H/v, W/v)", "LinkNet voxel grid (mean intensity, counts)"),
    "known": ("bool", "(H, W)", "input realisation's known mask"),
    "labels": ("float16", "(K, H, W)", "K label draws of mu, NaN where a draw is unknown"),
    "truth": ("float16", "(H, W)", "noise-free cost from the world geometry (all known)"),
    "truth_elevation": ("float16", "(H, W)", "true ground height, robot frame (m)"),
    "mu": ("float16", "(H, W)", "handcrafted mean cost of the input, NaN unknown"),
    "sigma": ("float16", "(H, W)", "handcrafted cost std of the input, NaN unknown"),
    "components": ("float16", "(5, H, W)", "handcrafted component costs of the input "
                   "(riskcvar.channels.HANDCRAFTED_COMPONENTS), NaN unknown"),
    "interaction": ("float32", "(K, 4)", "per draw: max_step, max_drop, max_slope_deg, "
                    "roughness_lethal"),
    "pose": ("float64", "(4, 4)", "true world_T_body"),
    "believed_pose": ("float64", "(4, 4)", "the input realisation's believed world_T_body"),
    "map_frame": ("float64", "(4, 4)", "true world_T_map: the grid's frame"),
}  # fmt: skip


def to_disk(arrays: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The arrays in their on-disk dtypes (``SAMPLE_ARRAYS``)."""
    out = {}
    for name, (dtype, _, _) in SAMPLE_ARRAYS.items():
        a = arrays[name]
        out[name] = as_float16(name, a) if dtype == "float16" else np.asarray(a, dtype=dtype)
    return out


def summary(arrays: Mapping[str, np.ndarray]) -> dict[str, float]:
    """Per-sample figures for the manifest: known share, mean handcrafted cost on known cells,
    share of known cells whose K draws differ by more than 0.05."""
    known = arrays["known"]
    lab = arrays["labels"][:, known].astype(np.float32)
    with warnings.catch_warnings():  # cells no draw knows
        warnings.simplefilter("ignore", RuntimeWarning)
        spread = np.nanmax(lab, axis=0) - np.nanmin(lab, axis=0) if lab.size else np.zeros(0)
    return {
        "known": float(known.mean()),
        "mu_mean": float(np.nanmean(arrays["mu"][known])) if known.any() else float("nan"),
        "label_spread": float(np.mean(np.nan_to_num(spread) > 0.05)) if known.any() else 0.0,
    }


def pose_columns(pose: np.ndarray) -> dict[str, float]:
    """Manifest columns x, y, z, roll, pitch, yaw of a 4 x 4 pose."""
    return dict(zip(("x", "y", "z", "roll", "pitch", "yaw"), map(float, euler(pose)), strict=True))


def open_dataset(
    root: str | Path,
    config: Mapping[str, Any],
    overwrite: bool = False,
    runtime_keys: Iterable[str] = (),
) -> dict[str, dict[str, Any]]:
    """Make ``root`` ready for samples made with ``config`` (``store.prepare_root``), repair an
    interrupted journal, and return the samples already complete (file -> manifest row)."""
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    prepare_root(root, config, overwrite, runtime_keys)
    repair_journal(root)
    return completed(root)


def write_entry(
    root: str | Path,
    rel: str,
    arrays: Mapping[str, np.ndarray],
    ids: Mapping[str, Any],
    started: float,
    extra: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """Write one sample (its arrays in their disk dtypes, atomically) and return its manifest
    row: ``ids`` (environment, sample, world, world seed, time), the pose, the file entry, the
    summary, the seconds since ``started`` (``time.perf_counter``), then ``extra``."""
    disk = to_disk(arrays)
    entry = write_sample(root, rel, disk)
    return {
        **ids,
        **pose_columns(arrays["pose"]),
        **entry,
        **summary(disk),
        "seconds": time.perf_counter() - started,
        **(extra or {}),
    }
