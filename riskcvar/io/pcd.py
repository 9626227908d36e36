"""PCD files (PCL's format, v0.6 / v0.7): ``ascii``, ``binary`` and ``binary_compressed``.

The header is checked whole before a byte of data is parsed: FIELDS, SIZE, TYPE and COUNT of
equal length, every (TYPE, SIZE) a real numeric type, x / y / z present once with COUNT 1,
POINTS (or WIDTH x HEIGHT) consistent, and the payload exactly as long as the header says
(``binary``), its line count and width matching (``ascii``), or its compressed block's sizes
matching the points (``binary_compressed``; LZF via ``python-lzf``, which checks its output
bound). numpy then reads the payload with a structured dtype. Fields of more than one value
(COUNT > 1: descriptors) and PCL's padding ``_`` are skipped.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from riskcvar.io.header import (
    Columns,
    PointFileError,
    ascii_table,
    check_names,
    check_not_text,
    count,
    data_lines,
    integral,
    read_header,
)

#: PCD TYPE letters and the SIZEs each allows -> numpy type code (PCD binary is little-endian).
TYPES = {"F": {4: "<f4", 8: "<f8"}, "I": {1: "i1", 2: "<i2", 4: "<i4", 8: "<i8"},
         "U": {1: "u1", 2: "<u2", 4: "<u4", 8: "<u8"}}  # fmt: skip
DATA_KINDS = ("ascii", "binary", "binary_compressed")
#: LZF expands at most ~88 x (a 3-byte back-reference of 264 bytes): a block claiming more
#: than this ratio is not LZF data of its size.
LZF_MAX_RATIO = 100


@dataclass(frozen=True)
class PcdHeader:
    """A checked PCD header: fields (name, numpy dtype, count), points, data kind, offset."""

    fields: tuple[tuple[str, str, int], ...]
    points: int
    data: str
    offset: int

    @property
    def point_size(self) -> int:
        return sum(np.dtype(t).itemsize * c for _, t, c in self.fields)

    def dtype(self) -> np.dtype:
        """One point of the ``binary`` layout (fields interleaved); padding gets unique names."""
        return np.dtype([(f"{n}#{i}", t, (c,)) for i, (n, t, c) in enumerate(self.fields)])


def read_pcd_header(path: Path) -> PcdHeader:
    """The header of ``path``, checked (see the module docstring)."""
    lines, offset = read_header(path, b"DATA")
    keys: dict[str, list[str]] = {}
    for ln in lines:
        if not ln or ln.startswith("#"):
            continue
        key, *values = ln.split()
        if key.upper() in keys:
            raise PointFileError(path, f"PCD header has {key.upper()} twice")
        keys[key.upper()] = values
    for key in ("FIELDS", "SIZE", "TYPE", "DATA"):
        if not keys.get(key):
            raise PointFileError(path, f"PCD header has no {key} line")
    names, sizes, types = keys["FIELDS"], keys["SIZE"], keys["TYPE"]
    counts = keys.get("COUNT") or ["1"] * len(names)
    if not len(names) == len(sizes) == len(types) == len(counts):
        raise PointFileError(
            path,
            f"PCD header lists {len(names)} FIELDS, {len(sizes)} SIZE, {len(types)} TYPE and "
            f"{len(counts)} COUNT values: they must match",
        )
    check_names(path, names)
    fields = []
    for name, size, kind, n in zip(names, sizes, types, counts, strict=True):
        size_ = count(path, size, f"SIZE of field {name!r}")
        dtype = TYPES.get(kind.upper(), {}).get(size_)
        if dtype is None:
            raise PointFileError(
                path, f"field {name!r} has TYPE {kind} SIZE {size}: not a PCD type"
            )
        n_ = count(path, n, f"COUNT of field {name!r}")
        if n_ == 0:
            raise PointFileError(path, f"field {name!r} has COUNT 0")
        if name.lower() in ("x", "y", "z") and n_ != 1:
            raise PointFileError(path, f"field {name!r} has COUNT {n_}: a coordinate needs 1")
        fields.append((name.lower(), dtype, n_))
    points = _points(path, keys)
    data = keys["DATA"][0].lower()
    if data not in DATA_KINDS:
        raise PointFileError(path, f"unknown PCD DATA type {keys['DATA'][0]!r} (use {DATA_KINDS})")
    return PcdHeader(tuple(fields), points, data, offset)


def _points(path: Path, keys: dict[str, list[str]]) -> int:
    """POINTS, checked against WIDTH x HEIGHT when both are given."""
    wh = None
    if keys.get("WIDTH") or keys.get("HEIGHT"):
        width = count(path, (keys.get("WIDTH") or ["1"])[0], "WIDTH")
        height = count(path, (keys.get("HEIGHT") or ["1"])[0], "HEIGHT")
        wh = width * height
    if keys.get("POINTS"):
        points = count(path, keys["POINTS"][0], "POINTS")
        if wh is not None and wh != points:
            raise PointFileError(path, f"POINTS {points} disagrees with WIDTH x HEIGHT = {wh}")
        return points
    if wh is None:
        raise PointFileError(path, "PCD header has neither POINTS nor WIDTH / HEIGHT")
    return wh


def read_pcd(path: str | Path) -> Columns:
    """The single-valued fields of a PCD file (lower-case names -> float64 arrays)."""
    path = Path(path)
    head = read_pcd_header(path)
    with path.open("rb") as f:
        f.seek(head.offset)
        payload = f.read()
    if head.data == "ascii":
        return _ascii(path, head, payload)
    if head.data == "binary":
        need = head.points * head.point_size
        if len(payload) != need:
            raise PointFileError(
                path,
                f"binary PCD data is {len(payload)} bytes, the header's {head.points} points of "
                f"{head.point_size} bytes need {need}",
            )
        check_not_text(path, payload)
        table = np.frombuffer(payload, head.dtype(), count=head.points)
        return {n: table[f"{n}#{i}"][:, 0].astype(np.float64)
                for i, (n, _, c) in enumerate(head.fields) if c == 1 and n != "_"}  # fmt: skip
    return _compressed(path, head, payload)


def _ascii(path: Path, head: PcdHeader, payload: bytes) -> Columns:
    width = sum(c for _, _, c in head.fields)
    lines = data_lines(path, payload)
    if len(lines) > head.points:
        raise PointFileError(
            path, f"the header says {head.points} points, the data has {len(lines)} lines"
        )
    table = ascii_table(path, lines, head.points, width, "points")
    out, col = {}, 0
    for name, dtype, n in head.fields:
        if n == 1 and name != "_":
            values = table[:, col]
            if np.dtype(dtype).kind in "iu":
                values = integral(path, values, np.dtype(dtype), name)
            out[name] = values
        col += n
    return out


def _compressed(path: Path, head: PcdHeader, payload: bytes) -> Columns:
    if len(payload) < 8:
        raise PointFileError(path, "binary_compressed PCD without its 8-byte size block")
    packed, unpacked = (int(v) for v in np.frombuffer(payload[:8], "<u4"))
    need = head.points * head.point_size
    if unpacked != need:
        raise PointFileError(
            path,
            f"binary_compressed block holds {unpacked} bytes, the header's {head.points} points "
            f"of {head.point_size} bytes need {need}",
        )
    if packed > len(payload) - 8:
        raise PointFileError(
            path, f"binary_compressed block of {packed} bytes, the file has {len(payload) - 8}"
        )
    if need == 0:
        return {n: np.zeros(0) for n, _, c in head.fields if c == 1 and n != "_"}
    if unpacked > LZF_MAX_RATIO * max(packed, 1):
        raise PointFileError(path, f"{packed} LZF bytes cannot hold {unpacked}: corrupt block")
    import lzf

    try:  # liblzf refuses a corrupt stream (it never writes past the stated size)
        raw = lzf.decompress(payload[8 : 8 + packed], unpacked)
    except ValueError as err:
        raise PointFileError(path, f"binary_compressed data is not valid LZF ({err})") from None
    if raw is None or len(raw) != unpacked:
        raise PointFileError(path, "binary_compressed data is not valid LZF of the stated size")
    out, start = {}, 0  # fields one after another (structure of arrays)
    for name, dtype, n in head.fields:
        size = head.points * n * np.dtype(dtype).itemsize
        if n == 1 and name != "_":
            out[name] = np.frombuffer(raw, dtype, count=head.points, offset=start).astype(
                np.float64
            )
        start += size
    return out
