"""Point cloud files, valid and malformed, of the classes that crashed or fooled the old readers
(issue 15), each with what reading it must give: the points (``Case.points`` / ``intensity``:
what the file really holds) or an error whose message matches ``Case.error``.

The writers here are independent of ``riskcvar.io`` (they format headers and payloads by hand
from the PCD / PLY specifications), so a reader that agrees with them reads the file's content,
not its own idea of it. ``cases(rng)`` draws one case of every class; ``random_case(rng)`` one
case of a random class (the fuzz run draws >= 1,000 of them).
"""

from __future__ import annotations

import io
import struct
import zipfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import lzf
import numpy as np


@dataclass
class Case:
    """A file's name and bytes and what reading it must give: ``points`` (N, 3) float32 and
    ``intensity`` (N,) or None (a valid file), or a regex ``error`` the message must match.
    ``name`` is the class (the reproducer it stands for)."""

    name: str
    suffix: str
    data: bytes
    points: np.ndarray | None = None
    intensity: np.ndarray | None = None
    error: str | None = None
    age: np.ndarray | None = None
    ranges: np.ndarray | None = None

    def write(self, folder: Path, stem: str | None = None) -> Path:
        path = Path(folder) / f"{stem or self.name}{self.suffix}"
        path.write_bytes(self.data)
        return path


def _cloud(rng: np.random.Generator, n: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    n = int(rng.integers(1, 40)) if n is None else n
    xyz = rng.uniform(-50, 50, (n, 3)).astype(np.float32)
    return xyz, rng.uniform(0, 1, n).astype(np.float32)


def _text(values: np.ndarray) -> str:
    """Numbers as text that parse back exactly (float32 through repr of float64)."""
    return " ".join(repr(float(v)) for v in values)


# --- PCD ---------------------------------------------------------------------------------------

_PCD_TYPES = {"<f4": ("F", 4), "<f8": ("F", 8), "u1": ("U", 1), "<u2": ("U", 2),
              "<i4": ("I", 4), "<i2": ("I", 2)}  # fmt: skip


def pcd_header(fields, n: int, data: str, *, points: int | None = None, extra: str = "") -> str:
    """A PCD v0.7 header; ``fields`` are (name, numpy type, count)."""
    names = " ".join(f for f, _, _ in fields)
    sizes = " ".join(str(_PCD_TYPES[t][1]) for _, t, _ in fields)
    types = " ".join(_PCD_TYPES[t][0] for _, t, _ in fields)
    counts = " ".join(str(c) for _, _, c in fields)
    p = n if points is None else points
    return (f"# .PCD v0.7\nVERSION 0.7\nFIELDS {names}\nSIZE {sizes}\nTYPE {types}\n"
            f"COUNT {counts}\n{extra}WIDTH {p}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\n"
            f"POINTS {p}\nDATA {data}\n")  # fmt: skip


def _pcd_columns(rng, xyz, intensity):
    """Fields in a random order with random extras: (name, type, count, values (n, count))."""
    n = len(xyz)
    cols = [("x", "<f4", 1, xyz[:, :1]), ("y", "<f4", 1, xyz[:, 1:2]), ("z", "<f4", 1, xyz[:, 2:])]
    if rng.random() < 0.3:  # coordinates in double
        cols = [(c, "<f8", 1, v.astype(np.float64)) for c, _, _, v in cols]
    if intensity is not None:
        cols.append(("intensity", "<f4", 1, intensity[:, None]))
    if rng.random() < 0.4:  # an integer field: ring
        cols.append(("ring", "<u2", 1, rng.integers(0, 16, (n, 1)).astype(np.uint16)))
    if rng.random() < 0.3:  # a descriptor of 3 values
        cols.append(("normal", "<f4", 3, rng.normal(size=(n, 3)).astype(np.float32)))
    order = rng.permutation(len(cols))
    return [cols[i] for i in order]


def _pcd_payload(cols, n: int, data: str) -> bytes:
    if data == "ascii":
        rows = []
        for i in range(n):
            cells = [
                _text(v[i]) if np.dtype(t).kind == "f" else " ".join(map(str, v[i].astype(int)))
                for _, t, _, v in cols
            ]
            rows.append(" ".join(cells))
        return "".join(r + "\n" for r in rows).encode()
    if data == "binary":
        dtype = np.dtype([(f"f{i}", t, (c,)) for i, (_, t, c, _) in enumerate(cols)])
        table = np.zeros(n, dtype)
        for i, (_, _, _, v) in enumerate(cols):
            table[f"f{i}"] = v
        return table.tobytes()
    raw = b"".join(np.ascontiguousarray(v.astype(t)).tobytes() for _, t, _, v in cols)
    packed = lzf.compress(raw) if raw else b""
    if raw and packed is None:  # incompressible: LZF cannot store it shorter
        packed = lzf.compress(raw, len(raw) * 2)
    return struct.pack("<II", len(packed or b""), len(raw)) + (packed or b"")


def pcd_valid(rng, data: str | None = None, with_intensity: bool | None = None) -> Case:
    data = data or str(rng.choice(["ascii", "binary", "binary_compressed"]))
    xyz, intensity = _cloud(rng)
    if with_intensity is False or (with_intensity is None and rng.random() < 0.3):
        intensity = None
    cols = _pcd_columns(rng, xyz, intensity)
    fields = [(c, t, k) for c, t, k, _ in cols]
    body = _pcd_payload(cols, len(xyz), data)
    return Case(f"pcd_valid_{data}", ".pcd", pcd_header(fields, len(xyz), data).encode() + body,
                xyz, intensity)  # fmt: skip


def _plain_pcd(rng, data="ascii"):
    xyz, intensity = _cloud(rng)
    cols = [("x", "<f4", 1, xyz[:, :1]), ("y", "<f4", 1, xyz[:, 1:2]), ("z", "<f4", 1, xyz[:, 2:]),
            ("intensity", "<f4", 1, intensity[:, None])]  # fmt: skip
    return xyz, intensity, cols, _pcd_payload(cols, len(xyz), data)


def _edited_pcd(rng, name: str, data: str, old: str, new: str, error: str) -> Case:
    """A plain PCD whose header line ``old`` became ``new``."""
    _, _, cols, body = _plain_pcd(rng, data)
    head = pcd_header([(c, t, k) for c, t, k, _ in cols], len(cols[0][3]), data)
    assert old in head
    return Case(name, ".pcd", head.replace(old, new).encode() + body, error=error)


def pcd_count_negative(rng) -> Case:
    """The segfault: an ascii PCD with ``COUNT -1 1 1 1``."""
    return _edited_pcd(rng, "pcd_count_negative", "ascii", "COUNT 1 1 1 1", "COUNT -1 1 1 1",
                       "COUNT of field 'x' must not be negative")  # fmt: skip


def pcd_count_two(rng) -> Case:
    """COUNT 2 on a coordinate: the row would be reinterpreted."""
    return _edited_pcd(rng, "pcd_count_two", "binary", "COUNT 1 1 1 1", "COUNT 1 1 2 1",
                       "field 'z' has COUNT 2: a coordinate needs 1")  # fmt: skip


def pcd_size_three(rng) -> Case:
    return _edited_pcd(rng, "pcd_size_three", "binary", "SIZE 4 4 4 4", "SIZE 4 4 3 4",
                       "field 'z' has TYPE F SIZE 3: not a PCD type")  # fmt: skip


def pcd_type_q(rng) -> Case:
    return _edited_pcd(rng, "pcd_type_q", "binary", "TYPE F F F F", "TYPE F Q F F",
                       "field 'y' has TYPE Q SIZE 4: not a PCD type")  # fmt: skip


def pcd_int_over_float(rng) -> Case:
    """TYPE I / U over float data: binary reads as huge integers, ascii as non-integers."""
    data = str(rng.choice(["ascii", "binary"]))
    kind = str(rng.choice(["I", "U"]))
    error = ("not coordinates in metres" if data == "binary" else
             "declared (int32|uint32) but holds non-integers")  # fmt: skip
    return _edited_pcd(rng, f"pcd_int_over_float_{data}", data, "TYPE F F F F",
                       f"TYPE {kind} {kind} {kind} F", error)  # fmt: skip


def pcd_binary_over_ascii(rng) -> Case:
    _, _, cols, body = _plain_pcd(rng, "ascii")
    head = pcd_header([(c, t, k) for c, t, k, _ in cols], len(cols[0][3]), "binary")
    return Case("pcd_binary_over_ascii", ".pcd", head.encode() + body,
                error="binary PCD data is .* bytes|data is ASCII text")  # fmt: skip


def pcd_points_mismatch_compressed(rng) -> Case:
    """POINTS disagreeing with a binary_compressed payload (and an absurd POINTS)."""
    _, _, cols, body = _plain_pcd(rng, "binary_compressed")
    n = len(cols[0][3])
    points = int(rng.choice([n + 1, max(n - 1, 0), 10**12]))
    head = pcd_header([(c, t, k) for c, t, k, _ in cols], n, "binary_compressed", points=points)
    return Case("pcd_points_mismatch_compressed", ".pcd", head.encode() + body,
                error="binary_compressed block holds .* bytes, the header's")  # fmt: skip


def pcd_ascii_missing_column(rng) -> Case:
    _xyz, _intensity, cols, body = _plain_pcd(rng)
    lines = body.decode().splitlines()
    i = int(rng.integers(len(lines)))
    lines[i] = " ".join(lines[i].split()[:-1])
    head = pcd_header([(c, t, k) for c, t, k, _ in cols], len(lines), "ascii")
    return Case("pcd_ascii_missing_column", ".pcd", (head + "\n".join(lines) + "\n").encode(),
                error=f"data line {i + 1} has 3 values, the header's fields need 4")  # fmt: skip


def pcd_ascii_commas(rng) -> Case:
    xyz, _intensity, cols, body = _plain_pcd(rng)
    text = body.decode().replace(" ", ",")
    head = pcd_header([(c, t, k) for c, t, k, _ in cols], len(xyz), "ascii")
    return Case("pcd_ascii_commas", ".pcd", (head + text).encode(),
                error="data line 1 has 1 values")  # fmt: skip


def pcd_long_comment(rng) -> Case:
    """A valid PCD whose header carries a 70 kB provenance comment (refused before as "no
    DATA line in the first 65536 bytes")."""
    data = str(rng.choice(["ascii", "binary"]))
    xyz, intensity, cols, body = _plain_pcd(rng, data)
    head = pcd_header([(c, t, k) for c, t, k, _ in cols], len(xyz), data)
    head = head.replace("VERSION", "# " + "provenance " * 6400 + "\nVERSION", 1)
    return Case("pcd_long_comment", ".pcd", head.encode() + body, xyz, intensity)


def pcd_nan_intensity(rng) -> Case:
    """Every intensity NaN (a driver that reports none) over valid xyz: every point read, its
    intensity NaN (refused before as "no finite points")."""
    data = str(rng.choice(["ascii", "binary"]))
    xyz, _ = _cloud(rng)
    nan = np.full(len(xyz), np.nan, np.float32)
    cols = [("x", "<f4", 1, xyz[:, :1]), ("y", "<f4", 1, xyz[:, 1:2]), ("z", "<f4", 1, xyz[:, 2:]),
            ("intensity", "<f4", 1, nan[:, None])]  # fmt: skip
    head = pcd_header([(c, t, k) for c, t, k, _ in cols], len(xyz), data)
    return Case("pcd_nan_intensity", ".pcd", head.encode() + _pcd_payload(cols, len(xyz), data),
                xyz, nan)  # fmt: skip


def pcd_hex_floats(rng) -> Case:
    """ASCII values written as C's hexadecimal floats (``%a``): read exactly."""
    xyz, intensity = _cloud(rng)
    fields = [("x", "<f4", 1), ("y", "<f4", 1), ("z", "<f4", 1), ("intensity", "<f4", 1)]
    rows = np.column_stack([xyz, intensity]).astype(np.float64)
    text = "".join(" ".join(float(v).hex() for v in row) + "\n" for row in rows)
    head = pcd_header(fields, len(xyz), "ascii")
    return Case("pcd_hex_floats", ".pcd", (head + text).encode(), xyz, intensity)


def pcd_missing_field(rng) -> Case:
    xyz, _intensity = _cloud(rng)
    cols = [("x", "<f4", 1, xyz[:, :1]), ("y", "<f4", 1, xyz[:, 1:2])]
    body = _pcd_payload(cols, len(xyz), "binary")
    head = pcd_header([(c, t, k) for c, t, k, _ in cols], len(xyz), "binary")
    return Case("pcd_missing_z", ".pcd", head.encode() + body, error="no z field")


def pcd_duplicate_field(rng) -> Case:
    xyz, _intensity = _cloud(rng)
    cols = [("x", "<f4", 1, xyz[:, :1]), ("y", "<f4", 1, xyz[:, 1:2]), ("z", "<f4", 1, xyz[:, 2:]),
            ("x", "<f4", 1, xyz[:, :1])]  # fmt: skip
    body = _pcd_payload(cols, len(xyz), "binary")
    head = pcd_header([(c, t, k) for c, t, k, _ in cols], len(xyz), "binary")
    return Case("pcd_duplicate_x", ".pcd", head.encode() + body,
                error=r"field\(s\) \['x'\] appear more than once")  # fmt: skip


def truncated(rng, make: Callable) -> Case:
    """A valid file cut short inside its payload."""
    case = make(rng)
    head_end = case.data.index(b"DATA" if case.suffix == ".pcd" else b"end_header")
    head_end = case.data.index(b"\n", head_end) + 1
    if len(case.data) - head_end < 2:
        case = make(rng)  # an empty payload cannot be cut
        head_end = case.data.index(b"\n", case.data.index(b"DATA" if case.suffix == ".pcd"
                                                          else b"end_header")) + 1  # fmt: skip
    cut = int(rng.integers(head_end + 1, len(case.data)))
    if case.data[cut - 1 : cut] == b"\n" and not case.data[cut:].strip():
        cut -= 1  # cutting trailing whitespace only would leave the file intact
    # the points stay what the file held: a reader may read them when the cut spares them
    # (faces after the vertices); otherwise it must refuse the file
    return Case(f"{case.name}_truncated", case.suffix, case.data[:cut], case.points,
                case.intensity, error="truncated|the header says|need|data lines|has .* values|"
                "LZF|holds|the file has|size block")  # fmt: skip


def garbage(rng) -> Case:
    suffix = str(rng.choice([".pcd", ".ply"]))
    data = rng.integers(0, 256, int(rng.integers(0, 400)), dtype=np.uint8).tobytes()
    if rng.random() < 0.5:  # a valid-looking first line, then noise
        data = (b"ply\n" if suffix == ".ply" else b"VERSION 0.7\n") + data
    return Case(f"garbage{suffix}", suffix, data, error="malformed header|not a PLY|PLY|PCD")


# --- PLY ---------------------------------------------------------------------------------------

_PLY_TYPES = {"f4": "float", "f8": "double", "u1": "uchar", "i2": "short", "u2": "ushort",
              "i4": "int"}  # fmt: skip


def ply_file(fmt: str, props, n: int, *, before=(), after_faces: int = 0) -> bytes:
    """A PLY file of vertex properties ``props`` ((name, numpy code, values (n,))); ``before``
    fixed-size elements (name, [(prop, code)], rows (m, k)) come first, then the vertices,
    then ``after_faces`` triangles."""
    order = {"binary_little_endian": "<", "binary_big_endian": ">"}.get(fmt)
    head = [f"ply\nformat {fmt} 1.0\ncomment made by tests/malformed.py"]
    for name, eprops, rows in before:
        head.append(f"element {name} {len(rows)}")
        head += [f"property {_PLY_TYPES[c]} {p}" for p, c in eprops]
    head.append(f"element vertex {n}")
    head += [f"property {_PLY_TYPES[c]} {nm}" for (nm, c, _) in props]
    if after_faces:
        head += [f"element face {after_faces}", "property list uchar int vertex_indices"]
    head.append("end_header\n")
    out = "\n".join(head).encode()
    if order is None:
        body = [
            " ".join(
                str(int(v)) if c[0] != "f" else repr(float(v))
                for v, (_, c) in zip(row, eprops, strict=True)
            )
            for _, eprops, rows in before
            for row in rows
        ]
        for i in range(n):
            body.append(" ".join(repr(float(v[i])) if c[0] == "f" else str(int(v[i]))
                                 for _, c, v in props))  # fmt: skip
        body += ["3 0 1 2"] * after_faces
        return out + "".join(b + "\n" for b in body).encode()
    for _, eprops, rows in before:
        dt = np.dtype([(p, order + c) for p, c in eprops])
        table = np.zeros(len(rows), dt)
        for j, (p, _) in enumerate(eprops):
            table[p] = rows[:, j]
        out += table.tobytes()
    dt = np.dtype([(f"p{j}", order + c) for j, (_, c, _) in enumerate(props)])
    table = np.zeros(n, dt)
    for j, (_, _, v) in enumerate(props):
        table[f"p{j}"] = v
    out += table.tobytes()
    face = struct.pack(order + "B3i", 3, 0, 1, 2)
    return out + face * after_faces


def ply_valid(rng, fmt: str | None = None, types=None, upper: bool = False) -> Case:
    fmt = fmt or str(rng.choice(["ascii", "binary_little_endian", "binary_big_endian"]))
    xyz, intensity = _cloud(rng)
    codes = types or [str(rng.choice(["f4", "f8"])) for _ in range(3)]
    names = ["X", "Y", "Z"] if upper else ["x", "y", "z"]
    props = [(nm, c, xyz[:, j]) for j, (nm, c) in enumerate(zip(names, codes, strict=True))]
    if rng.random() < 0.7:
        props.append(("intensity", "f4", intensity))
    else:
        intensity = None
    if rng.random() < 0.4:
        props.append(("red", "u1", rng.integers(0, 256, len(xyz))))
    props = [props[i] for i in rng.permutation(len(props))]
    before = ()
    if rng.random() < 0.3:
        before = (("camera", [("fx", "f4"), ("id", "i4")], np.array([[500.0, 3.0]])),)
    faces = int(rng.integers(0, 3)) if rng.random() < 0.3 else 0
    data = ply_file(fmt, props, len(xyz), before=before, after_faces=faces)
    return Case(f"ply_valid_{fmt}", ".ply", data, xyz, intensity)


def ply_mixed_types(rng) -> Case:
    """The heap corruption (``float x, float y, double z``) and the garbage (``double x``)."""
    types = [["f4", "f4", "f8"], ["f8", "f4", "f4"]][int(rng.integers(2))]
    case = ply_valid(rng, str(rng.choice(["binary_little_endian", "ascii"])), types)
    case.name = f"ply_mixed_{'_'.join(types)}"
    return case


def ply_upper_xyz(rng) -> Case:
    case = ply_valid(rng, upper=True)
    case.name = "ply_upper_xyz"
    return case


def ply_int_over_float(rng) -> Case:
    """A big-endian PLY declaring ``int z`` over float bytes: read as integers its z values are
    ~1e9 (garbage that once read as a map): refused as not metres."""
    xyz, _ = _cloud(rng, int(rng.integers(4, 40)))
    xyz[:, 2] = np.where(np.abs(xyz[:, 2]) < 1, 1.5, xyz[:, 2])  # no float whose bytes are ~0
    z_bytes = xyz[:, 2].astype(">f4").view(">i4").astype(np.int64)
    props = [("x", "f4", xyz[:, 0]), ("y", "f4", xyz[:, 1]), ("z", "i4", z_bytes)]
    data = ply_file("binary_big_endian", props, len(xyz))
    return Case("ply_int_over_float", ".ply", data, error="not coordinates in metres")


def ply_missing_z(rng) -> Case:
    xyz, _ = _cloud(rng)
    fmt = str(rng.choice(["ascii", "binary_little_endian"]))
    data = ply_file(fmt, [("x", "f4", xyz[:, 0]), ("y", "f4", xyz[:, 1])], len(xyz))
    return Case("ply_missing_z", ".ply", data, error="no z field")


def ply_negative_count(rng) -> Case:
    xyz, _ = _cloud(rng)
    data = ply_file("binary_little_endian", [(c, "f4", xyz[:, j]) for j, c in enumerate("xyz")],
                    len(xyz))  # fmt: skip
    data = data.replace(f"element vertex {len(xyz)}".encode(), b"element vertex -1")
    return Case("ply_vertex_minus_one", ".ply", data,
                error="element vertex count must not be negative, got -1")  # fmt: skip


def ply_ascii_missing_column(rng) -> Case:
    xyz, _ = _cloud(rng, int(rng.integers(2, 30)))
    data = ply_file("ascii", [(c, "f4", xyz[:, j]) for j, c in enumerate("xyz")], len(xyz))
    head, body = data.split(b"end_header\n")
    lines = body.decode().splitlines()
    i = int(rng.integers(len(lines)))
    lines[i] = " ".join(lines[i].split()[:2])
    return Case("ply_ascii_missing_column", ".ply",
                head + b"end_header\n" + ("\n".join(lines) + "\n").encode(),
                error=f"data line {i + 1} has 2 values, the header's fields need 3")  # fmt: skip


def ply_vertex_list(rng) -> Case:
    xyz, _ = _cloud(rng)
    data = ply_file("ascii", [(c, "f4", xyz[:, j]) for j, c in enumerate("xyz")], len(xyz))
    data = data.replace(b"property float z\n", b"property float z\nproperty list uchar int n\n")
    return Case("ply_vertex_list", ".ply", data, error="vertex element has list properties")


# --- KITTI .bin, npz, npy -----------------------------------------------------------------------


def bin_valid(rng) -> Case:
    xyz, intensity = _cloud(rng)
    data = np.column_stack([xyz, intensity]).astype("<f4").tobytes()
    return Case("bin_valid", ".bin", data, xyz, intensity)


def bin_n_by_3(rng) -> Case:
    """An N x 3 float32 file with N % 4 == 0: 16-byte rows, read as N x 4 before. The reader
    tells it by a negative "reflectance" (every 4th float); one is made sure here, since a file
    whose every 4th float is >= 0 reads as a valid N x 4 file (that ambiguity is the format's)."""
    xyz, _ = _cloud(rng, 4 * int(rng.integers(1, 10)))
    xyz[1, 0] = -abs(xyz[1, 0]) - 1.0  # the 4th float of the file
    return Case("bin_n_by_3", ".bin", xyz.astype("<f4").tobytes(),
                error="negative reflectance.*N x 3 float32 file")  # fmt: skip


def bin_bad_reflectance(rng) -> Case:
    """A KITTI file with one point of reflectance -0.01 (a sensor glitch) among >= 100: that
    point is dropped (counted), the rest read; the file is not refused as N x 3."""
    xyz, intensity = _cloud(rng, int(rng.integers(101, 300)))
    intensity[0] = -0.01
    data = np.column_stack([xyz, intensity]).astype("<f4").tobytes()
    return Case("bin_bad_reflectance", ".bin", data, xyz[1:], intensity[1:])


def _npz(arrays: dict[str, np.ndarray]) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


def npz_valid(rng) -> Case:
    xyz, intensity = _cloud(rng)
    arrays = {"points": np.column_stack([xyz, intensity])}
    age = ranges = None
    if rng.random() < 0.5:
        age = rng.uniform(0, 2, len(xyz)).astype(np.float32)
        ranges = np.linalg.norm(xyz, axis=1).astype(np.float32)
        arrays.update(age=age, ranges=ranges)
    return Case("npz_valid", ".npz", _npz(arrays), xyz, intensity, age=age, ranges=ranges)


def npz_out_of_bounds(rng) -> Case:
    """``age = -1e10``, ``ranges = 1e30`` or ``z = -1e30`` on part of the cloud: those points
    are dropped (counted), the rest read; most of the cloud so: refused."""
    xyz, intensity = _cloud(rng, int(rng.integers(4, 40)))
    age = rng.uniform(0, 2, len(xyz)).astype(np.float32)
    ranges = np.linalg.norm(xyz, axis=1).astype(np.float32)
    share = float(rng.choice([0.25, 0.9]))
    bad = rng.random(len(xyz)) < share
    which = str(rng.choice(["age", "ranges", "z"]))
    if which == "age":
        age[bad] = -1e10
    elif which == "ranges":
        ranges[bad] = 1e30
    else:
        xyz[bad, 2] = -1e30
    data = _npz({"points": xyz, "intensity": intensity, "age": age, "ranges": ranges})
    keep = ~bad
    if bad.sum() > 0.5 * len(xyz):  # z refused at reading, age and ranges when checked
        error = "not coordinates in metres" if which == "z" else "outside the physical bounds"
        return Case(f"npz_bad_{which}", ".npz", data, error=error)
    return Case(f"npz_bad_{which}", ".npz", data, xyz[keep], intensity[keep], age=age[keep],
                ranges=ranges[keep])  # fmt: skip


def npy_huge_header(rng) -> Case:
    """An npy header claiming 10^12 points (MemoryError before)."""
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(
        buf, {"descr": "<f4", "fortran_order": False, "shape": (10**12, 3)}
    )
    return Case("npy_huge_header", ".npy", buf.getvalue() + b"\0" * 48,
                error=r"claims shape \(1000000000000, 3\)")  # fmt: skip


def npz_text_member(rng) -> Case:
    """Text inside an npz where the points should be (AttributeError before)."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        zf.writestr("points", "1 2 3\n4 5 6\n")
    return Case("npz_text_member", ".npz", buf.getvalue(),
                error="member 'points' is not a .npy array")  # fmt: skip


#: Every class, by name: a function of a numpy Generator that returns a Case.
CLASSES: dict[str, Callable[[np.random.Generator], Case]] = {
    "pcd_valid": pcd_valid,
    "pcd_count_negative": pcd_count_negative,
    "pcd_count_two": pcd_count_two,
    "pcd_size_three": pcd_size_three,
    "pcd_type_q": pcd_type_q,
    "pcd_int_over_float": pcd_int_over_float,
    "pcd_binary_over_ascii": pcd_binary_over_ascii,
    "pcd_points_mismatch_compressed": pcd_points_mismatch_compressed,
    "pcd_ascii_missing_column": pcd_ascii_missing_column,
    "pcd_ascii_commas": pcd_ascii_commas,
    "pcd_missing_z": pcd_missing_field,
    "pcd_long_comment": pcd_long_comment,
    "pcd_nan_intensity": pcd_nan_intensity,
    "pcd_hex_floats": pcd_hex_floats,
    "pcd_duplicate_x": pcd_duplicate_field,
    "pcd_truncated": lambda rng: truncated(rng, pcd_valid),
    "garbage": garbage,
    "ply_valid": ply_valid,
    "ply_mixed_types": ply_mixed_types,
    "ply_upper_xyz": ply_upper_xyz,
    "ply_missing_z": ply_missing_z,
    "ply_int_over_float": ply_int_over_float,
    "ply_vertex_minus_one": ply_negative_count,
    "ply_ascii_missing_column": ply_ascii_missing_column,
    "ply_vertex_list": ply_vertex_list,
    "ply_truncated": lambda rng: truncated(rng, ply_valid),
    "bin_valid": bin_valid,
    "bin_n_by_3": bin_n_by_3,
    "bin_bad_reflectance": bin_bad_reflectance,
    "npz_valid": npz_valid,
    "npz_out_of_bounds": npz_out_of_bounds,
    "npy_huge_header": npy_huge_header,
    "npz_text_member": npz_text_member,
}


def random_case(rng: np.random.Generator) -> Case:
    """One case of a class drawn uniformly."""
    names = sorted(CLASSES)
    return CLASSES[names[int(rng.integers(len(names)))]](rng)


# --- judging what a reader made of a case --------------------------------------------------------

OUTCOMES = ("ok-correct", "clean-error", "rejected-valid", "wrong-points", "traceback",
            "crash-signal", "hang", "out-of-range")  # fmt: skip


def read_as_deployed(path: Path):
    """What ``riskcvar-costmap`` makes of a file before mapping: read, NaN / inf points
    dropped, points outside the physical bounds dropped (or the file refused)."""
    from riskcvar.io.bounds import check_cloud
    from riskcvar.io.pointcloud import drop_nonfinite
    from riskcvar.io.readers import read_points

    clean, _ = drop_nonfinite(read_points(path))
    return check_cloud(clean, source=str(path))


def same_points(case: Case, xyz: np.ndarray, intensity: np.ndarray | None) -> bool:
    """The points read are exactly the file's (float32), intensity too when it has one."""
    if case.points is None or xyz.shape != case.points.shape:
        return False
    if not np.array_equal(xyz, case.points.astype(np.float32)):
        return False
    if case.intensity is None:
        return True
    return intensity is not None and np.array_equal(
        intensity, case.intensity.astype(np.float32), equal_nan=True
    )


def judge_accepted(case: Case, xyz: np.ndarray, intensity: np.ndarray | None) -> str:
    """The outcome of a file read without error."""
    return "ok-correct" if same_points(case, xyz, intensity) else "wrong-points"


def judge_error(case: Case) -> str:
    """The outcome of a file refused with a clean one-line error."""
    return "clean-error" if case.error is not None else "rejected-valid"


#: The alpha the API path asks for: the handcrafted baseline's and the model's.
API_ALPHA = 0.9
#: The per-cell outputs the API path stores and judges (finite, in [0, 1] on known cells).
API_MAPS = ("var", "cvar", "mu", "sigma", "handcrafted_var", "handcrafted_cvar")
#: Exit status of the API path for an exception that is none of riskcvar's typed errors.
API_UNTYPED = 3


def api_outputs(path: Path, model: Path | None = None) -> dict[str, np.ndarray]:
    """What a library caller makes of a file through the public API, no command involved:
    ``read_points`` -> ``to_robot_frame`` (a level sensor at the robot's sensor height) ->
    ``build_map`` -> the handcrafted ``costmap`` -> ``handcrafted_var_cvar`` on the cost's
    support, and with ``model`` its ``load_predictor(model).var_cvar`` on the same map. Also
    the points as read (NaN dropped, physical bounds: what ``build_map`` maps) to judge them
    against the file."""
    from riskcvar.io.bounds import check_cloud
    from riskcvar.io.pointcloud import drop_nonfinite, to_robot_frame
    from riskcvar.io.readers import read_points
    from riskcvar.mapping import MappingConfig, build_map

    predictor = None
    if model is not None:
        from riskcvar.deploy.predictor import load_predictor

        predictor = load_predictor(model)
    raw = read_points(path)
    # torch comes with the cost: imported after the reading, which refuses most inputs
    from riskcvar.cost import CostConfig, costmap
    from riskcvar.risk import handcrafted_var_cvar

    cost_cfg = (predictor.cost if predictor is not None else None) or CostConfig()
    mapping = predictor.mapping if predictor is not None else MappingConfig()
    robot = to_robot_frame(raw, base_height=cost_cfg.robot.sensor_height)
    products = build_map(robot, mapping, voxels=predictor is not None and predictor.needs_voxels)
    known = products.elevation.known
    cost = costmap(products.elevation, products.obstacles, cost_cfg)
    h_var, h_cvar = handcrafted_var_cvar(cost.mu, cost.sigma, API_ALPHA, support=(0.0, 1.0))
    arrays = {"known": known, "mu": cost.mu, "sigma": cost.sigma, "handcrafted_var": h_var,
              "handcrafted_cvar": h_cvar}  # fmt: skip
    if predictor is not None:
        handcrafted = None
        if predictor.handcrafted_inputs:
            stack = (cost.component_stack(),) if predictor.handcrafted_components else ()
            handcrafted = (cost.mu, cost.sigma, *stack)
        img = np.full(mapping.grid.shape, API_ALPHA, np.float32)
        arrays["var"], arrays["cvar"] = predictor.var_cvar(
            products.features, known, img, products.voxels, handcrafted
        )
    read = check_cloud(drop_nonfinite(raw)[0], source=str(path))
    arrays["xyz"] = read.xyz
    if read.intensity is not None:
        arrays["intensity"] = read.intensity
    return arrays


def api_main(path: Path, out: Path, model: Path | None) -> None:
    """``api_outputs`` into OUT (an npz); an exception is one line on stderr and exit 2 when it
    is one of riskcvar's typed errors (its class defined in riskcvar: ``InputError`` and the
    others), ``API_UNTYPED`` when not (a bare ``ValueError``, ``IndexError``, ``OSError``...)."""
    import sys

    try:
        arrays = api_outputs(path, model)
    except Exception as err:  # judged here: the API path runs under no error contract
        typed = type(err).__module__.split(".")[0] == "riskcvar"
        text = " ".join(str(err).split())
        kind = "error" if typed else "untyped"
        print(f"fuzz-api: {kind}: {type(err).__module__}.{type(err).__name__}: {text}",
              file=sys.stderr)  # fmt: skip
        raise SystemExit(2 if typed else API_UNTYPED) from None
    np.savez(out, **arrays)


def main() -> None:
    """``python -m tests.helpers.malformed FILE OUT``: read FILE as deployed and store the points in
    OUT (an npz), under the commands' error contract (what the fuzz run calls per input).
    ``python -m tests.helpers.malformed --api FILE OUT [MODEL]``: the library API's path
    (``api_main``), the model's VaR / CVaR too when MODEL is given."""
    import sys

    from riskcvar.cli import run_command

    if sys.argv[1] == "--api":
        model = Path(sys.argv[4]) if len(sys.argv) > 4 else None
        api_main(Path(sys.argv[2]), Path(sys.argv[3]), model)
        return
    path, out = Path(sys.argv[1]), Path(sys.argv[2])

    def work() -> None:
        cloud = read_as_deployed(path)
        arrays = {"xyz": cloud.xyz}
        if cloud.intensity is not None:
            arrays["intensity"] = cloud.intensity
        np.savez(out, **arrays)

    run_command("fuzz-read", work, [path])


if __name__ == "__main__":
    main()
