"""What the PCD and PLY readers share: the header, its numbers, and the columns they return.

A reader returns ``Columns``: one 1-D float64 array per scalar field, keyed by the field's
name in lower case (``x``, ``y``, ``z``, ``intensity``, ...), all of the same length.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

Columns = dict[str, np.ndarray]
#: A header longer than this is not a point cloud header: both formats' are a few hundred bytes,
#: but writers put whole provenance records in comments (tens of kB seen).
HEADER_LIMIT = 1 << 20
#: How much of a file is read at a time while its header's end is looked for.
HEADER_CHUNK = 1 << 16
#: Coordinates every reader needs, each exactly once.
XYZ = ("x", "y", "z")


class PointFileError(ValueError):
    """A point cloud file that cannot be read as it claims to be; the message names it."""

    def __init__(self, path: Path, message: str) -> None:
        super().__init__(f"{path}: {message}")


def read_header(path: Path, end: bytes) -> tuple[list[str], int]:
    """The header's lines (decoded, stripped) up to and including the first that starts with
    ``end``, and the header's length in bytes (where the payload starts)."""
    head = b""
    with path.open("rb") as f:
        while len(head) < HEADER_LIMIT:
            chunk = f.read(min(HEADER_CHUNK, HEADER_LIMIT - len(head)))
            head += chunk
            if not chunk or _has_line(head, end):
                break
    pieces = head.split(b"\n")
    if len(head) == HEADER_LIMIT:  # the last piece may be cut: not a complete line
        pieces = pieces[:-1]
    lines, offset = [], 0
    for raw in pieces:
        offset = min(offset + len(raw) + 1, len(head))
        line = raw.decode("ascii", errors="replace").strip()  # comments may hold UTF-8
        lines.append(line)
        if line.split()[:1] == [end.decode()]:
            return lines, offset
    raise PointFileError(
        path, f"malformed header (no '{end.decode()}' line in the first {len(head)} bytes)"
    )


def _has_line(head: bytes, end: bytes) -> bool:
    """Whether ``head`` holds a complete line starting with the keyword ``end``."""
    return any(line.strip().split(b" ")[:1] == [end] for line in head.split(b"\n")[:-1])


def count(path: Path, text: str, what: str) -> int:
    """A non-negative integer of the header (a point or element count)."""
    try:
        value = int(text)
    except ValueError:
        raise PointFileError(path, f"{what} must be a whole number, got {text!r}") from None
    if value < 0:
        raise PointFileError(path, f"{what} must not be negative, got {value}")
    return value


def check_names(path: Path, names: list[str]) -> None:
    """x, y and z present, and no field named twice (case-insensitive; PCD's padding ``_``
    may repeat)."""
    lower = [n.lower() for n in names if n != "_"]
    twice = sorted({n for n in lower if lower.count(n) > 1})
    if twice:
        raise PointFileError(path, f"field(s) {twice} appear more than once")
    missing = [c for c in XYZ if c not in lower]
    if missing:
        raise PointFileError(path, f"no {'/'.join(missing)} field (fields: {names})")


def data_lines(path: Path, payload: bytes) -> list[bytes]:
    """The non-blank lines of an ASCII payload, which must end with a newline: writers end
    every line with one, and a file cut inside its last number would read a wrong value."""
    body = payload.rstrip(b" \t\r\x00")
    if body.strip() and not body.endswith(b"\n"):
        raise PointFileError(path, "the last data line has no newline: the file is truncated")
    return [ln for ln in payload.split(b"\n") if ln.strip()]


def ascii_table(path: Path, lines: list[bytes], rows: int, cols: int, what: str) -> np.ndarray:
    """The first ``rows`` of ``lines``, exactly ``cols`` numbers each, as a (rows, cols)
    float64 array; too few lines, or a line of another width, is an error."""
    if len(lines) < rows:
        raise PointFileError(
            path, f"the header says {rows} {what}, the data has {len(lines)} lines"
        )
    table = lines[:rows]
    widths = np.fromiter((len(ln.split()) for ln in table), dtype=np.int64, count=rows)
    bad = np.flatnonzero(widths != cols)
    if len(bad):
        i = int(bad[0])
        raise PointFileError(
            path,
            f"data line {i + 1} has {widths[i]} values, the header's fields need {cols} "
            f"({table[i][:60].decode('ascii', 'replace')!r})",
        )
    tokens = b" ".join(table).split()
    try:
        values = np.array(tokens, dtype="S").astype(np.float64)
    except ValueError:
        values = np.array([_number(path, t) for t in tokens], np.float64)  # hex floats, ...
    return values.reshape(rows, cols)


def _number(path: Path, token: bytes) -> float:
    """One ASCII value, a hexadecimal float (C's ``%a``: ``0x1.8p+1``) included."""
    text = token.decode("ascii", "replace")
    try:
        return float.fromhex(text) if "0x" in text.lower() else float(text)
    except ValueError:
        raise PointFileError(
            path, f"the data holds a value that is not a number: {text!r}"
        ) from None


def integral(path: Path, values: np.ndarray, dtype: np.dtype, name: str) -> np.ndarray:
    """ASCII values of an integer field, refused when they are not whole numbers of its type
    (a float written under an integer type, or out of the type's range)."""
    info = np.iinfo(dtype)
    finite = np.isfinite(values)
    if not finite.all() or (values != np.round(values)).any():
        raise PointFileError(path, f"field {name!r} is declared {dtype} but holds non-integers")
    if (values < info.min).any() or (values > info.max).any():
        raise PointFileError(path, f"field {name!r} holds values outside {dtype}'s range")
    return values


#: Bytes of numbers written as text: a "binary" payload made only of these is ASCII data.
_TEXT_BYTES = np.zeros(256, bool)
_TEXT_BYTES[np.frombuffer(b"0123456789+-.eEnaifNAIF \t\r\n", np.uint8)] = True


def check_not_text(path: Path, payload: bytes) -> None:
    """Refuse a binary payload that is ASCII numbers (a header saying binary over ascii data:
    read as floats its bytes give small plausible garbage)."""
    if len(payload) >= 8 and _TEXT_BYTES[np.frombuffer(payload, np.uint8)].all():
        raise PointFileError(path, "the header says binary but the data is ASCII text")
