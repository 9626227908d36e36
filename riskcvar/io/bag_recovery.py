"""Reading a truncated bag: the messages that are whole before the cut, in file order.

A bag cut short (a recorder killed, a disk full, a copy interrupted) cannot be opened by
``rosbags``: a ROS 1 ``.bag`` needs the index at its end, an MCAP file its footer, and SQLite
refuses a database shorter than its header says. ``RecoveredBag`` reads such a file from the
start instead, record by record, and stops at the first record the cut reaches; it looks to
``AnyReader`` like one of ``rosbags``' readers (``connections``, ``topics``, ``messages``), so
messages are still deserialised by ``rosbags``' typestore, built from the bag's own message
definitions as for a whole bag. ``recover`` opens one; ``sqlite_cut`` tells a truncated SQLite
database before ``rosbags`` reads it (SQLite reads the missing part of a partly written last
page as zeros, not as an error). The record framing is parsed here because ``rosbags`` reads
only through the index (ROS 1), or raises one error for a short read and for bad data alike
(MCAP): a recovery must tell the cut, which ends the read, from damage, which refuses the
bag. ``rosbags`` still decodes what it can: ROS 1 record headers (``Header``), MCAP schemas
and QoS (``get_msgdef``, ``get_qos``), ROS 2 QoS (``parse_qos``).

What counts as before the cut: a ROS 1 or MCAP message whose record lies whole in the file,
also in a chunk that is cut (a compressed chunk is decompressed as far as its bytes go); a
SQLite row whose pages all lie before the cut, in the order the rows were written, up to the
first row that does not.
"""

from __future__ import annotations

import bz2
import os
import struct
import zlib
from collections import Counter
from collections.abc import Callable, Collection, Generator, Iterator
from contextlib import suppress
from dataclasses import dataclass
from io import BytesIO
from pathlib import Path, PurePath
from typing import Any

from riskcvar.io.ros_messages import BagError

#: The first bytes of a ROS 1 bag, of an MCAP file; SQLite's header size.
_ROS1_MAGIC, _MCAP_MAGIC, _SQLITE_HEADER = b"#ROSBAG V2.0\n", b"\x89MCAP0\r\n", 100
#: Larger record headers (ROS 1) and records (MCAP) are read as damage, not as a cut: a header
#: holds a few fields and message definitions; an MCAP record is at most a chunk or a message.
_MAX_ROS1_HEADER, _MAX_MCAP_RECORD = 1 << 24, 1 << 40
#: ROS 1 record ops; MCAP ops.
_MSGDATA, _BAGHEADER, _CHUNK, _CONNECTION = 2, 3, 5, 7
_M_FOOTER, _M_SCHEMA, _M_CHANNEL, _M_MESSAGE, _M_CHUNK, _M_DATA_END = 2, 3, 4, 5, 6, 15

Event = tuple[str, Any, Any, Any]
"""What a scan yields: ("connection", key, Connection, None) or ("message", key, time_ns, data)."""
Scan = Generator[Event, None, "str | None"]
"""A scan of one file: its events, returning why it stopped early (None: it did not)."""


class TruncatedBag(BagError):
    """A bag cut short: its ``messages`` complete messages before the cut were read."""

    def __init__(self, message: str, path: Path, messages: int) -> None:
        super().__init__(message)
        self.path, self.messages = path, messages


class _Damaged(Exception):
    """Bad data before the end of the file: no cut, a damaged bag."""


class _Cut(Exception):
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


def _inside(size: int) -> str:
    return f"the file ends inside a record at byte {size:,}"


# --- ROS 1 -----------------------------------------------------------------------------------


def _ros1_header(raw: bytes) -> Any:
    """A whole ROS 1 record header's fields (``rosbags``' parser); malformed ones are damage."""
    from rosbags.rosbag1.reader import Header, ReaderError

    try:
        return Header.read(BytesIO(struct.pack("<I", len(raw)) + raw))
    except ReaderError as err:
        raise _Damaged(f"a record header is malformed ({err})") from None


def _ros1_record(src: BytesIO | Any, end: int) -> tuple[Any, int]:
    """The next record's header and its data length, ``src`` left at its data; ``_Cut`` where
    ``end`` (the bytes there are) comes first."""
    pos = src.tell()
    if end - pos < 4:
        raise _Cut
    (size,) = struct.unpack("<I", src.read(4))
    if size > _MAX_ROS1_HEADER:
        raise _Damaged(f"a record header of {size:,} bytes at byte {pos:,}")
    if end - pos - 4 < size + 4:
        raise _Cut
    header = _ros1_header(src.read(size))
    (data_len,) = struct.unpack("<I", src.read(4))
    return header, data_len


def _decompress(raw: bytes, compression: str, whole: bool, size: int) -> bytes:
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
            out = _zstd().decompress(raw) if whole else _zstd().ZstdDecompressor().decompress(raw)
        else:
            raise _Damaged(f"unknown chunk compression {compression!r}")
    except (OSError, ValueError, RuntimeError, EOFError) as err:
        if whole:
            raise _Damaged(f"a {compression} chunk does not decompress ({err})") from None
        return b""
    if whole and len(out) != size:
        raise _Damaged(f"a chunk decompresses to {len(out):,} bytes, not {size:,}")
    return out


def _zstd() -> Any:
    try:
        from compression import zstd  # type: ignore[import-not-found]
    except ImportError:
        from backports import zstd  # type: ignore[import-not-found,no-redef]
    return zstd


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
        raise _Damaged(f"a connection record is malformed ({err})") from None


def _ros1_records(src: BytesIO, end: int, with_data: bool) -> Iterator[Event]:
    """The connection and message records of a chunk's ``end`` bytes (``_Cut`` at a cut one)."""
    from rosbags.rosbag1.reader import ReaderError

    while src.tell() < end:
        header, data_len = _ros1_record(src, end)
        if end - src.tell() < data_len:
            raise _Cut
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
            raise _Damaged(f"a record lacks a field ({err})") from None


def _scan_ros1(path: Path, with_data: bool) -> Scan:
    """A ROS 1 bag v2.0 read record by record from its start (module docstring)."""
    from rosbags.rosbag1.reader import ReaderError

    size = path.stat().st_size
    with path.open("rb") as f:
        if f.read(len(_ROS1_MAGIC)) != _ROS1_MAGIC:
            raise _Damaged("no ROS 1 bag v2.0 header")
        try:
            header, data_len = _ros1_record(f, size)
            if header.get_uint8("op") != _BAGHEADER:
                raise _Damaged("the first record is not the bag header")
            index_pos = header.get_uint64("index_pos")
        except ReaderError as err:
            raise _Damaged(f"the bag header is malformed ({err})") from None
        except _Cut:
            return f"{_inside(size)}, in the bag header"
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
            except _Cut:
                return _inside(size)
            except ReaderError as err:
                raise _Damaged(f"a record lacks a field ({err})") from None
            whole = size - f.tell() >= data_len
            if op == _CHUNK:
                data = _decompress(f.read(data_len), compression, whole, usize)
                try:
                    yield from _ros1_records(BytesIO(data), len(data), with_data)
                except _Cut:
                    if whole:
                        raise _Damaged("a record overruns its chunk") from None
            elif op in (_MSGDATA, _CONNECTION) and whole:  # outside chunks: an unchunked bag
                end = f.tell() + data_len
                f.seek(pos)
                yield from _ros1_records(f, end, with_data)
            else:
                f.seek(min(data_len, size - f.tell()), os.SEEK_CUR)
            if not whole:
                return _inside(size)


def _ros1_index_cut(f: Any, size: int) -> str | None:
    """Whether the index records after the chunks are cut (None: they are whole)."""
    while f.tell() < size:
        try:
            _, data_len = _ros1_record(f, size)
        except _Cut:
            return f"its index is cut off at byte {size:,}"
        if size - f.tell() < data_len:
            return f"its index is cut off at byte {size:,}"
        f.seek(data_len, os.SEEK_CUR)
    return None


# --- MCAP ------------------------------------------------------------------------------------


def _mcap_string(rec: BytesIO) -> bytes:
    (n,) = struct.unpack("<I", rec.read(4))
    out = rec.read(n)
    if len(out) != n:
        raise _Damaged("a string overruns its record")
    return out


def _mcap_record(src: Any, end: int) -> tuple[int, int]:
    """The next record's op and length, ``src`` at its body; ``_Cut`` where ``end`` comes first."""
    pos = src.tell()
    if end - pos < 9:
        raise _Cut
    op, length = struct.unpack("<BQ", src.read(9))
    if length > _MAX_MCAP_RECORD:
        raise _Damaged(f"a record of {length:,} bytes at byte {pos:,}")
    return op, length


def _mcap_records(src: Any, end: int, with_data: bool, schemas: dict) -> Iterator[Event]:
    """The schema, channel and message records from ``src``'s position to ``end`` (a chunk's
    records, or one record of the file); ``_Cut`` at one that ``end`` cuts."""
    from rosbags.interfaces import Connection, ConnectionExtRosbag2
    from rosbags.rosbag2.errors import ReaderError
    from rosbags.rosbag2.storage_mcap import Schema, get_msgdef, get_qos

    while src.tell() < end:
        op, length = _mcap_record(src, end)
        if end - src.tell() < length:
            raise _Cut
        if op == _M_CHUNK:
            yield from _mcap_chunk(src.read(length), with_data, schemas, whole=True)
        elif op == _M_MESSAGE:
            if length < 22:
                raise _Damaged(f"a message record of {length} bytes")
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
                raise _Damaged(f"a schema or channel record is malformed ({err})") from None
        else:
            src.seek(length, os.SEEK_CUR)


def _mcap_chunk(body: bytes, with_data: bool, schemas: dict, whole: bool) -> Iterator[Event]:
    """The records of a chunk record's ``body`` (of a cut one: those its bytes hold whole)."""
    rec = BytesIO(body)
    try:
        _, _, usize, crc = struct.unpack("<QQQI", rec.read(28))
        compression = _mcap_string(rec).decode()
        (n,) = struct.unpack("<Q", rec.read(8))
    except (struct.error, UnicodeDecodeError, _Damaged):
        if whole:
            raise _Damaged("a chunk record is malformed") from None
        return
    raw = rec.read(n)
    if whole and len(raw) != n:
        raise _Damaged("a chunk's records overrun it")
    data = _decompress(raw, compression, whole, usize)
    if whole and crc and zlib.crc32(data) != crc:
        raise _Damaged("a chunk's checksum does not match")
    try:
        yield from _mcap_records(BytesIO(data), len(data), with_data, schemas)
    except _Cut:
        if whole:
            raise _Damaged("a record overruns its chunk") from None


def _scan_mcap(path: Path, with_data: bool) -> Scan:
    """An MCAP file read record by record from its start (module docstring)."""
    size, schemas = path.stat().st_size, {}
    with path.open("rb") as f:
        if f.read(len(_MCAP_MAGIC)) != _MCAP_MAGIC:
            raise _Damaged("no MCAP magic")
        while True:
            pos = f.tell()
            if pos >= size:
                return f"the file ends at byte {size:,}, before its summary"
            try:
                op, length = _mcap_record(f, size)
            except _Cut:
                return _inside(size)
            if op in (_M_DATA_END, _M_FOOTER):
                f.seek(pos)
                return _mcap_summary_cut(f, size)
            if size - f.tell() < length:
                if op == _M_CHUNK:
                    yield from _mcap_chunk(f.read(), with_data, schemas, whole=False)
                return _inside(size)
            end = f.tell() + length
            f.seek(pos)
            yield from _mcap_records(f, end, with_data, schemas)


def _mcap_summary_cut(f: Any, size: int) -> str | None:
    """Whether the summary and footer after the data are cut (None: they are whole)."""
    cut = f"its summary is cut off at byte {size:,}"
    while f.tell() < size:
        try:
            op, length = _mcap_record(f, size)
        except _Cut:
            return cut
        if size - f.tell() < length:
            return cut
        f.seek(length, os.SEEK_CUR)
        if op == _M_FOOTER:
            return None if f.read() == _MCAP_MAGIC else cut
    return cut


# --- SQLite ----------------------------------------------------------------------------------


def _sqlite_pages(path: Path) -> tuple[int, int, int]:
    """A SQLite file's page size, the pages its header says it has (0: not said) and its
    size in bytes."""
    with path.open("rb") as f:
        head = f.read(_SQLITE_HEADER)
    size = path.stat().st_size
    if len(head) < _SQLITE_HEADER:
        return 0, 0, size
    (page,) = struct.unpack(">H", head[16:18])
    page = 65536 if page == 1 else page
    (pages,) = struct.unpack(">I", head[28:32])
    valid = head[24:28] == head[92:96]  # SQLite's rule for the header's page count
    return page, pages if valid else 0, size


def sqlite_cut(path: Path) -> bool:
    """Whether a bag's SQLite storage (``.db3``, or those of a ROS 2 bag directory) is shorter
    than its header says, or not a whole number of pages: a truncated database."""
    for db in _storage(path)[0] if path.is_dir() else [path]:
        if db.suffix != ".db3" or not db.is_file():
            continue
        page, pages, size = _sqlite_pages(db)
        if page == 0 or size % page or (pages and size < page * pages):
            return True
    return False


_VFS: list[Any] = []


def _whole_pages_vfs() -> str:
    """A SQLite VFS (``apsw``, as ``rosbags`` uses) that shows a file as its whole pages and
    fails a read past them, where SQLite's own would give zeros for the missing bytes."""
    import apsw

    name = "riskcvar-whole-pages"
    if _VFS:
        return name

    class File(apsw.VFSFile):
        def __init__(self, vfs: str, filename: Any, flags: list[int]) -> None:
            super().__init__("", filename, flags)
            page, _, size = _sqlite_pages(Path(filename.filename()))
            self.size = size // page * page if page else 0

        def xFileSize(self) -> int:
            return self.size

        def xRead(self, amount: int, offset: int) -> bytes:
            if offset + amount > self.size:
                raise apsw.IOError("the read is past the cut")
            return super().xRead(amount, offset)

    class VFS(apsw.VFS):
        def __init__(self) -> None:
            super().__init__(name, "")

        def xOpen(self, filename: Any, flags: list[int]) -> apsw.VFSFile:
            return File(name, filename, flags)

    _VFS.append(VFS())
    return name


def _sqlite_connections(db: Any) -> list[Any]:
    """A ROS 2 database's topics as connections (its message definitions where it has them)."""
    from rosbags.interfaces import (
        Connection,
        ConnectionExtRosbag2,
        MessageDefinition,
        MessageDefinitionFormat,
    )
    from rosbags.rosbag2.metadata import parse_qos

    columns = {row[1] for row in db.execute("PRAGMA table_info(topics)")}
    tables = {row[0] for row in db.execute("SELECT name FROM sqlite_master")}
    defs, none = {}, MessageDefinition(MessageDefinitionFormat.NONE, "")
    if "message_definitions" in tables:
        fmts = {"ros2msg": MessageDefinitionFormat.MSG, "ros2idl": MessageDefinitionFormat.IDL}
        query = "SELECT topic_type, encoding, encoded_message_definition FROM message_definitions"
        defs = {t: MessageDefinition(fmts[e], d) for t, e, d in db.execute(query) if e in fmts}
    qos = "offered_qos_profiles" if "offered_qos_profiles" in columns else "''"
    digest = "type_description_hash" if "type_description_hash" in columns else "''"
    query = f"SELECT id, name, type, serialization_format, {qos}, {digest} FROM topics"
    return [
        Connection(cid, topic, msgtype, defs.get(msgtype, none), hash_ or "", 0,
                   ConnectionExtRosbag2(fmt, parse_qos(profiles)), None)
        for cid, topic, msgtype, fmt, profiles, hash_ in db.execute(query)
    ]  # fmt: skip


def _scan_sqlite(path: Path, with_data: bool) -> Scan:
    """A ROS 2 SQLite database's rows, in the order they were written, up to the first that
    reaches past the cut (module docstring)."""
    import apsw
    from rosbags.rosbag2.errors import ReaderError

    page, pages, size = _sqlite_pages(path)
    short = bool(pages) and size < page * pages
    cut = page == 0 or size % page != 0 or short
    detail = f"the database ends at byte {size:,}" + (
        f" of the {page * pages:,} its header gives" if short else ""
    )
    if page == 0:
        return f"{detail}, inside its header"
    try:
        db = apsw.Connection(f"file:{path}?immutable=1", vfs=_whole_pages_vfs(),
                             flags=apsw.SQLITE_OPEN_READONLY | apsw.SQLITE_OPEN_URI)  # fmt: skip
    except apsw.Error as err:
        if cut:
            return f"{detail}, inside its first page"
        raise _Damaged(f"not a readable database ({err})") from None
    try:
        try:
            db.execute("PRAGMA writable_schema=ON")  # a database shorter than its header: open
            connections = _sqlite_connections(db)
        except apsw.Error:
            if cut:
                return f"{detail}, inside its table of topics"
            raise _Damaged("its table of topics cannot be read") from None
        except (ReaderError, KeyError, ValueError) as err:
            raise _Damaged(f"its table of topics is malformed ({err})") from None
        for c in connections:
            yield "connection", c.id, c, None
        try:  # the data even to count: a row is whole when all its pages are there
            query = "SELECT topic_id, timestamp, data FROM messages ORDER BY id"
            for cid, time, blob in db.execute(query):
                yield "message", cid, time, blob if with_data else None
        except apsw.Error:
            return detail
        return detail if cut else None
    finally:
        db.close()


# --- the reader --------------------------------------------------------------------------------

_SCANS: dict[str, Callable[[Path, bool], Scan]] = {
    ".bag": _scan_ros1,
    ".mcap": _scan_mcap,
    ".db3": _scan_sqlite,
}


def _storage(root: Path) -> tuple[list[Path], bool]:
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
        files = [f for f in files if f.is_file() and f.suffix in _SCANS]
        if files:
            return files, mode == "message"
    return sorted(p for p in root.iterdir() if p.suffix in (".db3", ".mcap")), False


class RecoveredBag:
    """The messages of a truncated bag before its cut, as a ``rosbags`` reader gives them to
    ``AnyReader``: ``open()`` reads the files once (connections, counts, and why the read
    stopped: ``detail``, None where nothing was cut), ``messages()`` reads them again each
    time, in file order, up to the messages the first read counted (a file still growing
    gives the same messages each time)."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self.files, self.compressed = _storage(root)
        self.connections: list[Any] = []
        self.detail: str | None = None
        self.count = 0
        self._by_key: dict[tuple[int, Any], Any] = {}
        self._stop: str | None = None

    def _events(self, with_data: bool) -> Iterator[tuple[int, Event]]:
        """The events of every file, tagged with the file's index, up to the first cut (why:
        ``_stop``)."""
        self._stop = None
        for i, path in enumerate(self.files):
            self._stop = yield from _tagged(i, _SCANS[path.suffix](path, with_data))
            if self._stop is not None:
                return

    def open(self) -> None:
        from rosbags.interfaces import Connection

        self.connections, self._by_key, keys = [], {}, {}
        counts: Counter = Counter()
        for i, (kind, key, a, _) in self._events(with_data=False):
            if kind == "connection":
                ident = (a.topic, a.msgtype)
                if ident not in keys:
                    keys[ident] = Connection(len(keys) + 1, *a[1:5], 0, a.ext, self)
                self._by_key[i, key] = keys[ident]
            elif (i, key) not in self._by_key:
                raise _Damaged(f"a message of an unknown connection {key}")
            else:
                counts[self._by_key[i, key].id] += 1
        self.detail, self.count = self._stop, sum(counts.values())
        self.connections = [c._replace(msgcount=counts[c.id]) for c in keys.values()]
        self._by_key = {k: self.connections[c.id - 1] for k, c in self._by_key.items()}

    def close(self) -> None:
        self.connections = []

    def __enter__(self) -> RecoveredBag:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def topics(self) -> dict[str, Any]:
        from rosbags.interfaces import TopicInfo

        out = {}
        for c in self.connections:
            same = [x for x in self.connections if x.topic == c.topic]
            out[c.topic] = TopicInfo(c.msgtype, c.msgdef, sum(x.msgcount for x in same), same)
        return out

    @property
    def message_count(self) -> int:
        return self.count

    @property
    def start_time(self) -> int:
        return 0

    @property
    def end_time(self) -> int:
        return 0

    def messages(
        self, connections: Collection[Any] = (), start: int | None = None, stop: int | None = None
    ) -> Iterator[tuple[Any, int, bytes]]:
        """The messages of ``connections`` (all: empty) before the cut, in file order."""
        wanted = {c.id for c in connections} or {c.id for c in self.connections}
        seen = 0
        for i, (kind, key, time, data) in self._events(with_data=True):
            if kind != "message" or (i, key) not in self._by_key:
                continue
            seen += 1
            if seen > self.count:
                return
            connection = self._by_key[i, key]
            if (
                connection.id in wanted
                and (start is None or time >= start)
                and (stop is None or time < stop)
            ):
                yield connection, time, _zstd().decompress(data) if self.compressed else data


def _tagged(i: int, scan: Scan) -> Generator[tuple[int, Event], None, str | None]:
    """``scan``'s events as (i, event); returns what ``scan`` returns."""
    while True:
        try:
            event = next(scan)
        except StopIteration as stop:
            return stop.value
        yield i, event


def recover(root: Path, default_typestore: Any) -> tuple[Any, Cut] | None:
    """An open ``AnyReader`` over the messages of ``root`` (``bag_root``'s path) before its cut,
    and the cut; None where the files are read to their end (the bag is not truncated) or are
    damaged before it: the caller's error stands. A cut before the first whole message is a
    ``BagError``: nothing to read."""
    from rosbags.highlevel import AnyReader

    bag = RecoveredBag(root)
    if not bag.files:
        return None
    reader = AnyReader([root], default_typestore=default_typestore)
    reader.readers = [bag]  # type: ignore[list-item]  # a rosbags reader in all it uses
    try:
        reader.open()
    except _Damaged:
        return None
    if bag.detail is None:
        reader.close()
        return None
    if bag.count == 0:
        reader.close()
        raise BagError(f"{root}: cannot read the bag: it is truncated before its first complete "
                       f"message ({bag.detail})")  # fmt: skip
    return reader, Cut(root, bag.count, bag.detail)
