"""The dataset on disk: one ``.npz`` file per sample, a manifest, the dataset's config.

Layout under ``root``::

    dataset.yaml              the full config the data was generated with (mapping, cost, sim)
    manifest.csv              one row per sample (pandas): environment, sample, world, world
                              seed, time, true pose, file, sha256, bytes
    manifest.journal.jsonl    rows appended as samples are written (what a resume reads)
    samples/<ENV>/<ENV>_w<world>_<index>.npz

Why this shape: a sample file is written whole to a temporary name and moved into place
(``os.replace`` is atomic), so a crash leaves either the old file or the new one, never half
of one; its checksum goes to the journal only after the move, so the journal lists exactly the
samples that are complete. ``manifest.csv`` is rebuilt from the journal at the end of a run.
Files hold plain numeric arrays: ``np.load(..., allow_pickle=False)`` reads them.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import zipfile
from collections import OrderedDict
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from omegaconf import OmegaConf

from riskcvar.io.files import atomic_write_bytes

MANIFEST = "manifest.csv"
JOURNAL = "manifest.journal.jsonl"
CONFIG = "dataset.yaml"
SAMPLES = "samples"
#: Manifest columns, in order (pose: the robot's true body pose in the world frame).
COLUMNS = (
    "environment", "sample", "world", "world_seed", "time",
    "x", "y", "z", "roll", "pitch", "yaw", "file", "sha256", "bytes",
)  # fmt: skip
_F16_MAX = float(np.finfo(np.float16).max)


class ChecksumError(ValueError):
    """A sample file's content does not match the checksum in the manifest."""


class DatasetError(ValueError):
    """A dataset directory is missing, incomplete or inconsistent."""


def sample_path(environment: str, world: int, index: int) -> str:
    """Path of a sample file relative to the dataset root."""
    return f"{SAMPLES}/{environment}/{environment}_w{world:03d}_{index:05d}.npz"


def as_float16(name: str, a: np.ndarray) -> np.ndarray:
    """``a`` as float16, refusing values float16 cannot hold (|x| > 65504 would become inf)."""
    a = np.asarray(a)
    finite = np.isfinite(a)
    if finite.any() and float(np.max(np.abs(a[finite]))) > _F16_MAX:
        raise ValueError(f"array {name!r} holds values beyond float16's range (65504)")
    return a.astype(np.float16)


def encode(arrays: Mapping[str, np.ndarray]) -> bytes:
    """The ``.npz`` bytes of numeric arrays: what ``np.savez_compressed`` writes, but with a
    fixed timestamp on every member, so the same arrays always give the same bytes (and the
    same checksum: a regenerated dataset can be compared file by file)."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as zf:
        for k, v in arrays.items():
            v = np.asarray(v)
            if v.dtype.hasobject or v.dtype.kind not in "biufc":
                raise ValueError(f"array {k!r} has dtype {v.dtype}: only numeric arrays are stored")
            info = zipfile.ZipInfo(f"{k}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            with zf.open(info, "w", force_zip64=True) as f:
                np.lib.format.write_array(f, np.ascontiguousarray(v), allow_pickle=False)
    return buf.getvalue()


def sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def write_sample(root: str | Path, rel: str, arrays: Mapping[str, np.ndarray]) -> dict[str, Any]:
    """Atomically write one sample; returns its ``file``, ``sha256`` and ``bytes`` entries."""
    data = encode(arrays)
    atomic_write_bytes(Path(root) / rel, data)
    return {"file": rel, "sha256": sha256(data), "bytes": len(data)}


def read_verified(root: str | Path, row: Mapping[str, Any]) -> bytes:
    """A sample file's bytes, checked against the manifest row's size and sha256."""
    path = Path(root) / str(row["file"])
    if not path.is_file():
        raise DatasetError(f"sample file missing: {path}")
    data = path.read_bytes()
    if len(data) != int(row["bytes"]) or sha256(data) != str(row["sha256"]):
        raise ChecksumError(f"{path}: content does not match its manifest checksum (corrupted)")
    return data


def load_sample(
    root: str | Path, row: Mapping[str, Any], verify: bool = True
) -> dict[str, np.ndarray]:
    """The arrays of one sample (a manifest row), its checksum verified unless ``verify`` is
    False. Raises ChecksumError naming the file when it is corrupted."""
    data = read_verified(root, row) if verify else (Path(root) / str(row["file"])).read_bytes()
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except Exception as e:  # a file that passes no checksum check but does not parse
        raise DatasetError(f"{Path(root) / str(row['file'])}: not a readable sample ({e})") from e


def append_journal(root: str | Path, row: Mapping[str, Any]) -> None:
    """Append one complete sample's row to the journal (flushed to disk)."""
    path = Path(root) / JOURNAL
    with open(path, "a", encoding="utf-8") as f:
        f.write(json.dumps(dict(row), sort_keys=True) + "\n")
        f.flush()
        os.fsync(f.fileno())


def read_journal(root: str | Path) -> list[dict[str, Any]]:
    """Rows of the journal; a last line cut short by a crash is ignored, later rows win."""
    path = Path(root) / JOURNAL
    if not path.is_file():
        return []
    rows: dict[str, dict[str, Any]] = {}
    lines = path.read_text(encoding="utf-8").splitlines()
    for i, line in enumerate(lines):
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            if i == len(lines) - 1:
                break
            raise DatasetError(f"{path}: line {i + 1} is not JSON (damaged journal)") from None
        rows[row["file"]] = row
    return list(rows.values())


def repair_journal(root: str | Path) -> None:
    """Rewrite the journal without a last line that a crash cut short, so that appending to
    it again keeps every line whole."""
    path = Path(root) / JOURNAL
    if path.is_file() and not path.read_bytes().endswith(b"\n") and path.stat().st_size:
        rows = read_journal(root)
        atomic_write_bytes(
            path, "".join(json.dumps(r, sort_keys=True) + "\n" for r in rows).encode()
        )


def completed(root: str | Path, verify: bool = True) -> dict[str, dict[str, Any]]:
    """Journal rows whose files exist and (with ``verify``) match their checksums: what a
    resumed run does not write again."""
    out = {}
    for row in read_journal(root):
        path = Path(root) / row["file"]
        if not path.is_file():
            continue
        if verify:
            try:
                read_verified(root, row)
            except ChecksumError:
                continue
        out[row["file"]] = row
    return out


def upgrade_config(config: Mapping[str, Any]) -> dict[str, Any]:
    """A ``dataset.yaml`` of an older version in today's form: ``labels.pose_sigma`` (before
    the pose uncertainty was part of the mapping config) becomes ``mapping.pose_sigma``."""
    out = dict(config)
    labels, mapping = out.get("labels"), out.get("mapping")
    if isinstance(labels, Mapping) and "pose_sigma" in labels and isinstance(mapping, Mapping):
        labels = dict(labels)
        out["mapping"] = {**mapping, "pose_sigma": labels.pop("pose_sigma")}
        out["labels"] = labels
    return out


def read_config(root: str | Path) -> dict[str, Any]:
    """The config a dataset was made with (its ``dataset.yaml``, ``upgrade_config``d); empty
    when there is none."""
    path = Path(root) / CONFIG
    if not path.is_file():
        return {}
    return upgrade_config(OmegaConf.to_container(OmegaConf.load(path), resolve=True))


def prepare_root(
    root: str | Path,
    config: Mapping[str, Any],
    overwrite: bool = False,
    runtime_keys: Iterable[str] = (),
) -> None:
    """Make ``root`` ready for (more) samples made with ``config``: refuse a ``dataset.yaml``
    with other settings (keys in ``runtime_keys`` may differ) unless ``overwrite``, which
    deletes the old samples, journal and manifest; then write ``dataset.yaml``."""
    root = Path(root)
    mine = dict(config)
    path = root / CONFIG
    if path.is_file() and not overwrite:
        theirs = read_config(root)
        skip = set(runtime_keys)
        differ = sorted(
            k for k in set(mine) | set(theirs) if k not in skip and mine.get(k) != theirs.get(k)
        )
        if differ:
            raise DatasetError(
                f"{root} holds a dataset generated with other settings ({', '.join(differ)} "
                "differ): choose another root, or pass overwrite=true to start it afresh"
            )
    if overwrite:
        for f in (root / JOURNAL, root / MANIFEST):
            f.unlink(missing_ok=True)
        for f in sorted((root / SAMPLES).rglob("*.npz")) if (root / SAMPLES).is_dir() else []:
            f.unlink()
    atomic_write_bytes(path, OmegaConf.to_yaml(OmegaConf.create(mine)).encode())


def write_manifest(root: str | Path, rows: Iterable[Mapping[str, Any]]) -> pd.DataFrame:
    """Write ``manifest.csv`` (sorted by environment, sample) atomically; returns it. Columns
    beyond ``COLUMNS`` (per-sample summaries) follow them."""
    df = pd.DataFrame(list(rows))
    missing = [c for c in COLUMNS if c not in df.columns]
    if len(df) and missing:
        raise DatasetError(f"manifest rows lack columns {missing}")
    df = df.reindex(columns=list(COLUMNS) + [c for c in df.columns if c not in COLUMNS])
    if len(df):
        df = df.sort_values(["environment", "sample"], kind="stable").reset_index(drop=True)
    atomic_write_bytes(Path(root) / MANIFEST, df.to_csv(index=False).encode())
    return df


def read_manifest(root: str | Path) -> pd.DataFrame:
    """The manifest of a finished dataset."""
    path = Path(root) / MANIFEST
    if not path.is_file():
        raise DatasetError(
            f"{path} not found: generate the data first (riskcvar-generate root={Path(root)})"
        )
    try:
        df = pd.read_csv(path, dtype={"environment": str, "file": str, "sha256": str})
    except pd.errors.EmptyDataError:
        df = pd.DataFrame(columns=list(COLUMNS))
    except (pd.errors.ParserError, UnicodeDecodeError) as err:
        raise DatasetError(f"{path}: damaged manifest ({err}): {REBUILD}") from None
    missing = [c for c in COLUMNS if c not in df.columns]
    if missing:
        raise DatasetError(f"{path}: damaged manifest (no columns {missing}): {REBUILD}")
    cross_check(root, df)
    return df


#: How to fix a manifest that disagrees with the journal (generation resumes and rewrites it).
REBUILD = "rebuild it with riskcvar.data.store.rebuild_manifest(root) or by generating again"


def cross_check(root: str | Path, manifest: pd.DataFrame) -> None:
    """Refuse a manifest that lists fewer samples than were completed: the journal's complete
    rows (their files present) and the sample files on disk must all be in it, so a manifest
    cut short or emptied is reported, never read as a smaller dataset."""
    root = Path(root)
    listed = set(manifest["file"].astype(str))
    journal = {r["file"] for r in read_journal(root) if (root / r["file"]).is_file()}
    on_disk = {p.relative_to(root).as_posix() for p in (root / SAMPLES).glob("*/*.npz")}
    for what, files in (("the journal's complete samples", journal), ("sample files", on_disk)):
        lost = files - listed
        if lost:
            raise DatasetError(
                f"{root / MANIFEST} lists {len(listed)} samples but misses {len(lost)} of "
                f"{len(files)} {what} (e.g. {sorted(lost)[0]}): truncated or emptied; {REBUILD}"
            )


def rebuild_manifest(root: str | Path) -> pd.DataFrame:
    """``manifest.csv`` written again from the journal's rows whose files are present."""
    return write_manifest(root, completed(root, verify=False).values())


class Dataset:
    """A generated dataset: ``manifest`` (DataFrame, one row per sample), ``config`` (the
    dict it was generated with, from ``dataset.yaml``), and checksum-verified samples.

    ``cache_bytes`` > 0 keeps up to that many bytes of decoded samples in memory (least
    recently used out first): training reads every sample once per epoch, and inflating and
    hashing its file again cost ~1/7 of a step. Cached arrays are read-only, so no reader can
    change what the next one gets."""

    def __init__(self, root: str | Path, verify: bool = True, cache_bytes: int = 0) -> None:
        self.root = Path(root)
        self.verify = verify
        self.manifest = read_manifest(self.root)
        self.config: dict[str, Any] = read_config(self.root)
        self.cache_bytes = int(cache_bytes)
        self._cache: OrderedDict[int, dict[str, np.ndarray]] = OrderedDict()
        self._cached = 0

    def __len__(self) -> int:
        return len(self.manifest)

    def __getitem__(self, i: int) -> dict[str, np.ndarray]:
        if i in self._cache:
            self._cache.move_to_end(i)
            return dict(self._cache[i])
        arrays = load_sample(self.root, self.manifest.iloc[i], self.verify)
        size = sum(a.nbytes for a in arrays.values())
        if 0 < size <= self.cache_bytes:
            for a in arrays.values():
                a.setflags(write=False)
            while self._cached + size > self.cache_bytes:
                _, old = self._cache.popitem(last=False)
                self._cached -= sum(a.nbytes for a in old.values())
            self._cache[i] = arrays
            self._cached += size
            return dict(arrays)
        return arrays

    def check(self) -> list[str]:
        """Files that are missing or fail their checksum (empty: the dataset is intact)."""
        bad = []
        for _, row in self.manifest.iterrows():
            try:
                read_verified(self.root, row)
            except (ChecksumError, DatasetError):
                bad.append(str(row["file"]))
        return bad
