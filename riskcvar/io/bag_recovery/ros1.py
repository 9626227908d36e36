"""ROS 1 ``.bag`` files read record by record from the start, up to the cut."""

from __future__ import annotations

import os
import struct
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

#: The first bytes of a ROS 1 bag.
_ROS1_MAGIC = b"#ROSBAG V2.0\n"
#: Larger record headers are read as damage, not as a cut: a header holds a few fields and
#: message definitions.
_MAX_ROS1_HEADER = 1 << 24
#: ROS 1 record ops.
_MSGDATA, _BAGHEADER, _CHUNK, _CONNECTION = 2, 3, 5, 7


def _ros1_header(raw: bytes) -> Any:
    """A whole ROS 1 record header's fields (``rosbags``' parser); malformed ones are damage."""
    from rosbags.rosbag1.reader import Header, ReaderError

    try:
        return Header.read(BytesIO(struct.pack("<I", len(raw)) + raw))
    except ReaderError as err:
        raise Damaged(f"a record header is malformed ({err})") from None


def _ros1_record(src: BytesIO | Any, end: int) -> tuple[Any, int]:
    """The next record's header and its data length, ``src`` left at its data; ``ShortRead`` where
    ``end`` (the bytes there are) comes first."""
    pos = src.tell()
    if end - pos < 4:
        raise ShortRead
    (size,) = struct.unpack("<I", src.read(4))
    if size > _MAX_ROS1_HEADER:
        raise Damaged(f"a record header of {size:,} bytes at byte {pos:,}")
    if end - pos - 4 < size + 4:
        raise ShortRead
    header = _ros1_header(src.read(size))
    (data_len,) = struct.unpack("<I", src.read(4))
    return header, data_len


def _ros1_connection(header: Any, data: bytes) -> Any:
    from rosbags.interfaces import (
        Connection,
        ConnectionExtRosbag1,
        MessageDefinition,
        MessageDefinitionFormat,
    )
    from rosbags.rosbag1.reader import ReaderError, normalize
    from rosbags.typesys.msg import normalize_msgtype

    try:
        fields = _ros1_header(data)
        latching = fields.get_string("latching") if "latching" in fields else ""
        return Connection(
            header.get_uint32("conn"),
            normalize(header.get_string("topic")),
            normalize_msgtype(fields.get_string("type")),
            MessageDefinition(MessageDefinitionFormat.MSG, fields.get_string("message_definition")),
            fields.get_string("md5sum"),
            0,
            ConnectionExtRosbag1(
                fields.get_string("callerid") if "callerid" in fields else None,
                int(latching) if latching else None,
            ),
            None,
        )
    except (ReaderError, ValueError) as err:
        raise Damaged(f"a connection record is malformed ({err})") from None


def _ros1_records(src: BytesIO, end: int, with_data: bool) -> Iterator[Event]:
    """The connection and message records of a chunk's ``end`` bytes (``ShortRead`` at a cut
    one)."""
    from rosbags.rosbag1.reader import ReaderError

    while src.tell() < end:
        header, data_len = _ros1_record(src, end)
        if end - src.tell() < data_len:
            raise ShortRead
        try:
            op = header.get_uint8("op")
            if op == _CONNECTION:
                connection = _ros1_connection(header, src.read(data_len))
                yield "connection", connection.id, connection, None
            elif op == _MSGDATA:
                conn, time = header.get_uint32("conn"), header.get_time("time")
                data = src.read(data_len) if with_data else src.seek(data_len, os.SEEK_CUR)
                yield "message", conn, time, data if with_data else None
            else:
                src.seek(data_len, os.SEEK_CUR)
        except ReaderError as err:
            raise Damaged(f"a record lacks a field ({err})") from None


def scan_ros1(path: Path, with_data: bool) -> Scan:
    """A ROS 1 bag v2.0 read record by record from its start (module docstring)."""
    from rosbags.rosbag1.reader import ReaderError

    size = path.stat().st_size
    with path.open("rb") as f:
        if f.read(len(_ROS1_MAGIC)) != _ROS1_MAGIC:
            raise Damaged("no ROS 1 bag v2.0 header")
        try:
            header, data_len = _ros1_record(f, size)
            if header.get_uint8("op") != _BAGHEADER:
                raise Damaged("the first record is not the bag header")
            index_pos = header.get_uint64("index_pos")
        except ReaderError as err:
            raise Damaged(f"the bag header is malformed ({err})") from None
        except ShortRead:
            return f"{inside_record(size)}, in the bag header"
        f.seek(data_len, os.SEEK_CUR)
        while True:
            pos = f.tell()
            if index_pos and pos >= index_pos:  # the index: no messages after it
                return _ros1_index_cut(f, size)
            if pos >= size:
                return ("its index is missing (the recording did not finish)" if not index_pos
                        else f"the file ends at byte {size:,}, before its index")  # fmt: skip
            try:
                header, data_len = _ros1_record(f, size)
                op = header.get_uint8("op")
                compression = header.get_string("compression") if op == _CHUNK else ""
                usize = header.get_uint32("size") if op == _CHUNK else 0
            except ShortRead:
                return inside_record(size)
            except ReaderError as err:
                raise Damaged(f"a record lacks a field ({err})") from None
            whole = size - f.tell() >= data_len
            if op == _CHUNK:
                data = decompress(f.read(data_len), compression, whole, usize)
                try:
                    yield from _ros1_records(BytesIO(data), len(data), with_data)
                except ShortRead:
                    if whole:
                        raise Damaged("a record overruns its chunk") from None
            elif op in (_MSGDATA, _CONNECTION) and whole:  # outside chunks: an unchunked bag
                end = f.tell() + data_len
                f.seek(pos)
                yield from _ros1_records(f, end, with_data)
            else:
                f.seek(min(data_len, size - f.tell()), os.SEEK_CUR)
            if not whole:
                return inside_record(size)


def _ros1_index_cut(f: Any, size: int) -> str | None:
    """Whether the index records after the chunks are cut (None: they are whole)."""
    while f.tell() < size:
        try:
            _, data_len = _ros1_record(f, size)
        except ShortRead:
            return f"its index is cut off at byte {size:,}"
        if size - f.tell() < data_len:
            return f"its index is cut off at byte {size:,}"
        f.seek(data_len, os.SEEK_CUR)
    return None
