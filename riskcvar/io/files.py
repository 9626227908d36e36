"""Every file riskcvar writes is written whole or not at all: into a temporary file beside the
target, flushed to disk (fsync), then renamed over the target in one atomic step. A failure --
a full disk, a read-only folder, an interrupt, a bug in the writer -- leaves the previous file
as it was and no partial one, and raises ``OutputError`` naming the file being written (not
the input the command read).

``atomic_path`` serves the writers that take a path (numpy, matplotlib, torch, onnx);
``atomic_write_bytes`` / ``atomic_write_text`` write data held in memory; ``atomic_dir`` a
directory (a ROS 2 bag), swapped in whole.
"""

from __future__ import annotations

import contextlib
import errno
import os
import shutil
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any


class OutputError(OSError):
    """A file riskcvar could not write; ``filename`` is the file, ``strerror`` why."""

    def __str__(self) -> str:
        return f"cannot write {self.filename}: {self.strerror}"


def named(err: OSError, path: Path) -> OutputError:
    """``err`` as an ``OutputError`` about ``path`` (its errno and reason kept)."""
    if isinstance(err, OutputError):
        return err
    reason = err.strerror or str(err) or type(err).__name__
    return OutputError(err.errno or errno.EIO, reason, str(path))


def _temporary(path: Path, directory: bool = False) -> Path:
    """A name beside ``path``, unique to this process and thread, ending like ``path`` (so
    writers that pick a format by the suffix, or append one, do the same as for ``path``). A
    directory's keeps ``path``'s own name inside a hidden folder beside it: writers name what
    they put in it after it (a ROS 2 bag's ``<name>.db3``)."""
    tag = f".{path.name}.{os.getpid()}-{threading.get_ident()}.tmp"
    return path.parent / tag / path.name if directory else path.with_name(f"{tag}{path.suffix}")


def _fsync(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _fsync_dir(path: Path) -> None:
    """Make a rename in ``path`` durable (not every filesystem can: ignored where not)."""
    with contextlib.suppress(OSError):
        _fsync(path)


def _remove(path: Path) -> None:
    with contextlib.suppress(OSError):
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path)
        else:
            path.unlink()


def _parent(path: Path) -> None:
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise named(err, path) from None


class Pending:
    """An output being written at ``tmp``, a temporary name beside ``path`` (a file, or with
    ``directory`` a directory such as a ROS 2 bag): ``commit`` syncs it and puts it in place of
    ``path`` (an existing one moved aside first and removed once the new one is in, so a crash
    between the two renames leaves the previous output under a ``.old`` name, never a partial
    one at ``path``); ``discard`` removes it. An ``OSError`` of either is an ``OutputError``
    naming ``path``."""

    def __init__(self, path: str | Path, directory: bool = False) -> None:
        self.path, self.directory = Path(path), directory
        _parent(self.path)
        self.tmp = _temporary(self.path, directory)
        if directory:
            try:
                self.tmp.parent.mkdir()
            except OSError as err:
                raise named(err, self.path) from None

    def commit(self) -> Path:
        # a directory's previous output waits under ``.old`` until the new one is in place
        hidden = self.tmp.parent
        old = hidden.with_name(hidden.name + ".old") if self.directory else None
        try:
            files = self.tmp.rglob("*") if self.directory else [self.tmp]
            for f in files:
                if f.is_file():
                    _fsync(f)
            if self.directory and (self.path.exists() or self.path.is_symlink()):
                os.replace(self.path, old)
            os.replace(self.tmp, self.path)
        except OSError as err:
            self.discard()
            if old is not None and old.exists() and not self.path.exists():
                os.replace(old, self.path)
            raise named(err, self.path) from None
        if old is not None:
            _remove(old)
        self.discard()  # the emptied hidden folder of a directory
        _fsync_dir(self.path.parent)
        return self.path

    def discard(self) -> None:
        _remove(self.tmp.parent if self.directory else self.tmp)


@contextlib.contextmanager
def _pending(path: str | Path, directory: bool) -> Iterator[Path]:
    out = Pending(path, directory)
    try:
        yield out.tmp
    except OSError as err:
        out.discard()
        raise named(err, out.path) from None
    except BaseException:
        out.discard()
        raise
    out.commit()


def atomic_path(path: str | Path) -> contextlib.AbstractContextManager[Path]:
    """A temporary path beside ``path`` to write to; when the block ends without an error it
    is synced and renamed over ``path``, else removed (an ``OSError`` comes out as an
    ``OutputError`` naming ``path``)."""
    return _pending(path, directory=False)


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    """``data`` as the whole content of ``path`` (see the module docstring); returns the path."""
    path = Path(path)
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        f.write(data)
    return path


def atomic_write_text(path: str | Path, text: str) -> Path:
    """``text`` (UTF-8) as the whole content of ``path``; returns the path."""
    return atomic_write_bytes(path, text.encode("utf-8"))


def atomic_dir(path: str | Path) -> contextlib.AbstractContextManager[Path]:
    """A temporary directory path beside ``path`` (not yet made) to fill; when the block ends
    without an error it replaces ``path`` (``Pending.commit``), else it is removed."""
    return _pending(path, directory=True)


def save_figure(fig: Any, path: str | Path, dpi: int = 110) -> Path:
    """A matplotlib figure as ``path`` (format by its suffix), written atomically."""
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=dpi)
    return Path(path)
