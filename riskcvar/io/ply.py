"""PLY files: ``ascii``, ``binary_little_endian`` and ``binary_big_endian``, vertices only.

The header is checked whole before the payload is parsed: the ``ply`` magic, one ``format``,
every ``element`` with a whole non-negative count, every property of a known scalar type,
x / y / z present once in the vertex element, and the payload long enough for the elements
up to and including the vertices (exactly as long when nothing follows them). numpy then reads
the vertices with a structured dtype of the declared types (mixed float / double included).
Elements before the vertices must have fixed-size rows in binary files (list properties there,
faces, are only allowed after the vertices); list properties of the vertex element itself are
refused. Property names are matched in lower case (``X`` is ``x``).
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

#: PLY scalar types -> numpy type code (without byte order).
TYPES = {
    **dict.fromkeys(("char", "int8"), "i1"),
    **dict.fromkeys(("uchar", "uint8"), "u1"),
    **dict.fromkeys(("short", "int16"), "i2"),
    **dict.fromkeys(("ushort", "uint16"), "u2"),
    **dict.fromkeys(("int", "int32"), "i4"),
    **dict.fromkeys(("uint", "uint32"), "u4"),
    **dict.fromkeys(("float", "float32"), "f4"),
    **dict.fromkeys(("double", "float64"), "f8"),
}
FORMATS = {"ascii": None, "binary_little_endian": "<", "binary_big_endian": ">"}


@dataclass(frozen=True)
class Element:
    """One ``element`` of the header: its name, row count, scalar properties (name, type
    code) and whether it has list properties (variable-size rows)."""

    name: str
    count: int
    properties: tuple[tuple[str, str], ...]
    has_lists: bool


@dataclass(frozen=True)
class PlyHeader:
    """A checked PLY header: the format, the elements in file order, the payload's offset."""

    format: str
    elements: tuple[Element, ...]
    offset: int

    @property
    def vertex_index(self) -> int:
        return next(i for i, e in enumerate(self.elements) if e.name == "vertex")


def read_ply_header(path: Path) -> PlyHeader:
    """The header of ``path``, checked (see the module docstring)."""
    lines, offset = read_header(path, b"end_header")
    if lines[0] != "ply":
        raise PointFileError(path, f"not a PLY file (first line {lines[0][:40]!r}, not 'ply')")
    fmt, elements, current = None, [], None
    for ln in lines[1:-1]:
        parts = ln.split()
        if not parts or parts[0] in ("comment", "obj_info"):
            continue
        if parts[0] == "format":
            if fmt is not None or len(parts) != 3 or parts[1] not in FORMATS:
                raise PointFileError(
                    path, f"bad PLY format line {ln!r} (use one of {list(FORMATS)})"
                )
            fmt = parts[1]
        elif parts[0] == "element":
            if len(parts) != 3:
                raise PointFileError(path, f"bad PLY element line {ln!r}")
            n = count(path, parts[2], f"element {parts[1]} count")
            current = {"name": parts[1], "count": n, "properties": [], "has_lists": False}
            elements.append(current)
        elif parts[0] == "property":
            if current is None:
                raise PointFileError(path, f"PLY property before any element: {ln!r}")
            if len(parts) == 5 and parts[1] == "list":
                if parts[2] not in TYPES or parts[3] not in TYPES:
                    raise PointFileError(path, f"unknown type in PLY list property {ln!r}")
                current["has_lists"] = True
            elif len(parts) == 3 and parts[1] in TYPES:
                current["properties"].append((parts[2], TYPES[parts[1]]))
            else:
                raise PointFileError(path, f"bad PLY property line {ln!r} (types: {sorted(TYPES)})")
        else:
            raise PointFileError(path, f"unknown PLY header line {ln!r}")
    if fmt is None:
        raise PointFileError(path, "PLY header has no format line")
    els = tuple(Element(e["name"], e["count"], tuple(e["properties"]), e["has_lists"])
                for e in elements)  # fmt: skip
    vertices = [e for e in els if e.name == "vertex"]
    if len(vertices) != 1:
        raise PointFileError(path, f"PLY header has {len(vertices)} vertex elements, not 1")
    vertex = vertices[0]
    if vertex.has_lists:
        raise PointFileError(path, "the PLY vertex element has list properties: not supported")
    check_names(path, [n for n, _ in vertex.properties])
    return PlyHeader(fmt, els, offset)


def read_ply(path: str | Path) -> Columns:
    """The vertex properties of a PLY file (lower-case names -> float64 arrays)."""
    path = Path(path)
    head = read_ply_header(path)
    with path.open("rb") as f:
        f.seek(head.offset)
        payload = f.read()
    i = head.vertex_index
    vertex = head.elements[i]
    names = [n.lower() for n, _ in vertex.properties]
    if head.format == "ascii":
        lines = data_lines(path, payload)
        before = sum(e.count for e in head.elements[:i])
        total = sum(e.count for e in head.elements)
        if len(lines) < total or (i == len(head.elements) - 1 and len(lines) != total):
            raise PointFileError(
                path, f"the header's elements need {total} data lines, the file has {len(lines)}"
            )
        table = ascii_table(path, lines[before:], vertex.count, len(names), "vertices")
        out = {}
        for j, (name, code) in enumerate(
            zip(names, (t for _, t in vertex.properties), strict=True)
        ):
            values = table[:, j]
            if np.dtype(code).kind in "iu":
                values = integral(path, values, np.dtype(code), name)
            out[name] = values
        return out
    order = FORMATS[head.format]
    start = 0
    for e in head.elements[:i]:
        if e.has_lists:
            raise PointFileError(
                path, f"binary PLY element {e.name!r} with list properties before the vertices"
            )
        start += e.count * sum(np.dtype(t).itemsize for _, t in e.properties)
    dtype = np.dtype(
        [
            (f"{n}#{j}", order + t)
            for j, (n, t) in enumerate(zip(names, (t for _, t in vertex.properties), strict=True))
        ]
    )
    need = start + vertex.count * dtype.itemsize
    last = i == len(head.elements) - 1
    if len(payload) < need or (last and len(payload) != need):
        raise PointFileError(
            path,
            f"binary PLY data is {len(payload)} bytes, the header's {vertex.count} vertices of "
            f"{dtype.itemsize} bytes{' (after the elements before them)' if start else ''} "
            f"need {need}",
        )
    check_not_text(path, payload[start:need])
    table = np.frombuffer(payload, dtype, count=vertex.count, offset=start)
    return {n: table[f"{n}#{j}"].astype(np.float64) for j, n in enumerate(names)}
