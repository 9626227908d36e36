"""What the per-format scans of a truncated bag share (``riskcvar.io.bag_recovery``):
the events they yield, how they tell a cut from damage, and chunk decompression."""

from __future__ import annotations

import bz2
from collections.abc import Generator
from contextlib import suppress
from dataclasses import dataclass
from pathlib import Path, PurePath
from typing import Any

from riskcvar.io.ros_messages import BagError

#: The storage files a recovery reads: ROS 1, MCAP, SQLite.
SUFFIXES = (".bag", ".mcap", ".db3")

Event = tuple[str, Any, Any, Any]
"""What a scan yields: ("connection", key, Connection, None) or ("message", key, time_ns, data)."""
Scan = Generator[Event, None, "str | None"]
"""A scan of one file: its events, returning why it stopped early (None: it did not)."""


class TruncatedBag(BagError):
    """A bag cut short: its ``messages`` complete messages before the cut were read."""

    def __init__(self, message: str, path: Path, messages: int) -> None:
        super().__init__(message)
        self.path, self.messages = path, messages


class Damaged(Exception):
    """Bad data before the end of the file: no cut, a damaged bag."""


class ShortRead(Exception):
    """The end of the bytes there are (of the file, of a cut chunk) inside a record."""


@dataclass
class Cut:
    """Where a recovered read stopped: ``messages`` whole messages before the cut, ``detail``
    says where (e.g. "the file ends inside a record at byte 1,234")."""

    path: Path
    messages: int
    detail: str

    @property
    def summary(self) -> str:
        """The cut in words: truncated after N complete messages, and where."""
        s = "" if self.messages == 1 else "s"
        return f"truncated after {self.messages} complete message{s}: {self.detail}"

    def error(self) -> TruncatedBag:
        return TruncatedBag(f"{self.path}: {self.summary}", self.path, self.messages)


def inside_record(size: int) -> str:
    return f"the file ends inside a record at byte {size:,}"


def decompress(raw: bytes, compression: str, whole: bool, size: int) -> bytes:
    """A chunk's records: all of them (``whole``, checked against ``size``), or of a cut chunk
    as many bytes as its compressed prefix gives."""
    import lz4.frame

    try:
        if compression in ("", "none"):
            out = raw
        elif compression == "bz2":
            out = bz2.decompress(raw) if whole else bz2.BZ2Decompressor().decompress(raw)
        elif compression == "lz4":
            out = (
                lz4.frame.decompress(raw)
                if whole
                else lz4.frame.LZ4FrameDecompressor().decompress(raw)
            )
        elif compression == "zstd":
            out = zstd().decompress(raw) if whole else zstd().ZstdDecompressor().decompress(raw)
        else:
            raise Damaged(f"unknown chunk compression {compression!r}")
    except (OSError, ValueError, RuntimeError, EOFError) as err:
        if whole:
            raise Damaged(f"a {compression} chunk does not decompress ({err})") from None
        return b""
    if whole and len(out) != size:
        raise Damaged(f"a chunk decompresses to {len(out):,} bytes, not {size:,}")
    return out


def zstd() -> Any:
    try:
        from compression import zstd  # type: ignore[import-not-found]
    except ImportError:
        from backports import zstd  # type: ignore[import-not-found,no-redef]
    return zstd


def storage(root: Path) -> tuple[list[Path], bool]:
    """A bag's files, in order, and whether its messages are zstd-compressed one by one (a ROS
    2 bag's ``compression_mode: message``): the file itself, or a ROS 2 directory's storage files
    (as its ``metadata.yaml`` lists them, else by name). A directory compressed as whole files
    gives none: those cannot be read up to a cut."""
    if not root.is_dir():
        return [root], False
    info: Any = None
    with suppress(Exception):
        import yaml

        info = yaml.safe_load((root / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    if isinstance(info, dict):
        mode = str(info.get("compression_mode", "") or "").lower()
        if mode == "file":
            return [], False
        names = info.get("relative_file_paths") or []
        files = [root / PurePath(str(n)).name for n in names if isinstance(n, str)]
        files = [f for f in files if f.is_file() and f.suffix in SUFFIXES]
        if files:
            return files, mode == "message"
    return sorted(p for p in root.iterdir() if p.suffix in (".db3", ".mcap")), False
