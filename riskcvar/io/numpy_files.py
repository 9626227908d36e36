"""``.npy`` / ``.npz`` arrays read only after their headers are checked against their sizes.

``np.load`` trusts a header: one claiming 10^12 points allocates before it reads (MemoryError),
and an npz member that is not an ``.npy`` file comes back as raw bytes. Here a header's shape x
itemsize must equal the bytes that follow it, its dtype must be plain numeric, and an npz
member must be an ``.npy`` file, before numpy reads it (``allow_pickle=False`` always).
"""

from __future__ import annotations

import zipfile
from collections.abc import Sequence
from pathlib import Path
from typing import IO

import numpy as np

from riskcvar.io.header import PointFileError


def _array(path: Path, f: IO[bytes], size: int, what: str) -> np.ndarray:
    """The array of an open ``.npy`` stream of ``size`` bytes, its header checked first."""
    fmt = np.lib.format
    try:
        version = fmt.read_magic(f)
        read = fmt.read_array_header_1_0 if version == (1, 0) else fmt.read_array_header_2_0
        shape, _fortran, dtype = read(f)  # read_array handles the order
    except ValueError as err:
        raise PointFileError(path, f"{what} is not a valid .npy array ({err})") from None
    if dtype.hasobject or dtype.kind not in "biuf" or dtype.fields is not None:
        raise PointFileError(path, f"{what} must be numeric, got dtype {dtype}")
    header = f.tell()
    need = int(np.prod(shape, dtype=np.float64)) * dtype.itemsize
    if need != size - header:
        raise PointFileError(
            path,
            f"{what} claims shape {shape} of {dtype} ({need:,} bytes), the file holds "
            f"{size - header:,}",
        )
    f.seek(0)  # read_array reads the (checked) header again
    return fmt.read_array(f, allow_pickle=False)


def read_npy(path: str | Path) -> np.ndarray:
    """The one array of a ``.npy`` file."""
    path = Path(path)
    with path.open("rb") as f:
        return _array(path, f, path.stat().st_size, "the array")


def read_npz(
    path: str | Path, required: str, optional: Sequence[str] = ()
) -> dict[str, np.ndarray]:
    """Array ``required`` and those of ``optional`` present in an ``.npz`` file."""
    path = Path(path)
    try:
        zf = zipfile.ZipFile(path)
    except (zipfile.BadZipFile, OSError) as err:
        raise PointFileError(path, f"not a readable npz (zip) file ({err})") from None
    with zf:
        members = {i.filename: i for i in zf.infolist()}
        for name in (required, *optional):
            if name in members and f"{name}.npy" not in members:
                raise PointFileError(path, f"member '{name}' is not a .npy array")
        if f"{required}.npy" not in members:
            names = sorted(n.removesuffix(".npy") for n in members)
            raise PointFileError(path, f"no array '{required}' (holds {names})")
        out = {}
        for name in (required, *optional):
            info = members.get(f"{name}.npy")
            if info is None:
                continue
            try:
                with zf.open(info) as f:
                    out[name] = _array(path, f, info.file_size, name)
            except (zipfile.BadZipFile, EOFError, OSError) as err:
                raise PointFileError(path, f"array '{name}' is corrupt ({err})") from None
    return out
