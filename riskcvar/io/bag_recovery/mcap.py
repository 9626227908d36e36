"""MCAP files read record by record from the start, up to the cut."""

from __future__ import annotations

import os
import struct
import zlib
from collections.abc import Iterator
from io import BytesIO
from pathlib import Path
from typing import Any

from riskcvar.io.bag_recovery.framing import (
    Damaged,
    Event,
    Scan,
    ShortRead,
    decompress,
    inside_record,
)

#: The first bytes of an MCAP file.
_MCAP_MAGIC = b"\x89MCAP0\r\n"
#: Larger records are read as damage, not as a cut: a record is at most a chunk or a message.
_MAX_MCAP_RECORD = 1 << 40
#: MCAP ops.
_M_FOOTER, _M_SCHEMA, _M_CHANNEL, _M_MESSAGE, _M_CHUNK, _M_DATA_END = 2, 3, 4, 5, 6, 15


def _mcap_string(rec: BytesIO) -> bytes:
    (n,) = struct.unpack("<I", rec.read(4))
    out = rec.read(n)
    if len(out) != n:
        raise Damaged("a string overruns its record")
    return out


def _mcap_record(src: Any, end: int) -> tuple[int, int]:
    """The next record's op and length, ``src`` at its body; ``ShortRead`` where ``end``
    comes first."""
    pos = src.tell()
    if end - pos < 9:
        raise ShortRead
    op, length = struct.unpack("<BQ", src.read(9))
    if length > _MAX_MCAP_RECORD:
        raise Damaged(f"a record of {length:,} bytes at byte {pos:,}")
    return op, length


def _mcap_records(src: Any, end: int, with_data: bool, schemas: dict) -> Iterator[Event]:
    """The schema, channel and message records from ``src``'s position to ``end`` (a chunk's
    records, or one record of the file); ``ShortRead`` at one that ``end`` cuts."""
    from rosbags.interfaces import Connection, ConnectionExtRosbag2
    from rosbags.rosbag2.errors import ReaderError
    from rosbags.rosbag2.storage_mcap import Schema, get_msgdef, get_qos

    while src.tell() < end:
        op, length = _mcap_record(src, end)
        if end - src.tell() < length:
            raise ShortRead
        if op == _M_CHUNK:
            yield from _mcap_chunk(src.read(length), with_data, schemas, whole=True)
        elif op == _M_MESSAGE:
            if length < 22:
                raise Damaged(f"a message record of {length} bytes")
            channel, _, log_time, _ = struct.unpack("<HIQQ", src.read(22))
            data = src.read(length - 22) if with_data else src.seek(length - 22, os.SEEK_CUR)
            yield "message", channel, log_time, data if with_data else None
        elif op in (_M_SCHEMA, _M_CHANNEL):
            rec = BytesIO(src.read(length))
            try:
                (key,) = struct.unpack("<H", rec.read(2))
                if op == _M_SCHEMA:
                    name, encoding, data = (_mcap_string(rec) for _ in range(3))
                    schemas[key] = Schema(key, name.decode(), encoding.decode(), data.decode())
                    continue
                (schema_id,) = struct.unpack("<H", rec.read(2))
                topic, encoding, metadata = (_mcap_string(rec) for _ in range(3))
                schema = schemas.get(schema_id)
                yield "connection", key, Connection(
                    key, topic.decode(), schema.name if schema else "__schemaless__",
                    get_msgdef(schema), "", 0,
                    ConnectionExtRosbag2(encoding.decode(), get_qos(metadata)), None,
                ), None  # fmt: skip
            except (struct.error, UnicodeDecodeError, KeyError, ReaderError) as err:
                raise Damaged(f"a schema or channel record is malformed ({err})") from None
        else:
            src.seek(length, os.SEEK_CUR)


def _mcap_chunk(body: bytes, with_data: bool, schemas: dict, whole: bool) -> Iterator[Event]:
    """The records of a chunk record's ``body`` (of a cut one: those its bytes hold whole)."""
    rec = BytesIO(body)
    try:
        _, _, usize, crc = struct.unpack("<QQQI", rec.read(28))
        compression = _mcap_string(rec).decode()
        (n,) = struct.unpack("<Q", rec.read(8))
    except (struct.error, UnicodeDecodeError, Damaged):
        if whole:
            raise Damaged("a chunk record is malformed") from None
        return
    raw = rec.read(n)
    if whole and len(raw) != n:
        raise Damaged("a chunk's records overrun it")
    data = decompress(raw, compression, whole, usize)
    if whole and crc and zlib.crc32(data) != crc:
        raise Damaged("a chunk's checksum does not match")
    try:
        yield from _mcap_records(BytesIO(data), len(data), with_data, schemas)
    except ShortRead:
        if whole:
            raise Damaged("a record overruns its chunk") from None


def scan_mcap(path: Path, with_data: bool) -> Scan:
    """An MCAP file read record by record from its start (module docstring)."""
    size, schemas = path.stat().st_size, {}
    with path.open("rb") as f:
        if f.read(len(_MCAP_MAGIC)) != _MCAP_MAGIC:
            raise Damaged("no MCAP magic")
        while True:
            pos = f.tell()
            if pos >= size:
                return f"the file ends at byte {size:,}, before its summary"
            try:
                op, length = _mcap_record(f, size)
            except ShortRead:
                return inside_record(size)
            if op in (_M_DATA_END, _M_FOOTER):
                f.seek(pos)
                return _mcap_summary_cut(f, size)
            if size - f.tell() < length:
                if op == _M_CHUNK:
                    yield from _mcap_chunk(f.read(), with_data, schemas, whole=False)
                return inside_record(size)
            end = f.tell() + length
            f.seek(pos)
            yield from _mcap_records(f, end, with_data, schemas)


def _mcap_summary_cut(f: Any, size: int) -> str | None:
    """Whether the summary and footer after the data are cut (None: they are whole)."""
    cut = f"its summary is cut off at byte {size:,}"
    while f.tell() < size:
        try:
            op, length = _mcap_record(f, size)
        except ShortRead:
            return cut
        if size - f.tell() < length:
            return cut
        f.seek(length, os.SEEK_CUR)
        if op == _M_FOOTER:
            return None if f.read() == _MCAP_MAGIC else cut
    return cut
