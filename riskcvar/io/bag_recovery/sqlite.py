"""ROS 2 SQLite (``.db3``) bags read row by row, up to the first row a cut reaches."""

from __future__ import annotations

import struct
from pathlib import Path
from typing import Any

from riskcvar.io.bag_recovery.framing import (
    Damaged,
    Scan,
    storage,
)

#: SQLite's header size.
_SQLITE_HEADER = 100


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
    for db in storage(path)[0] if path.is_dir() else [path]:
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


def scan_sqlite(path: Path, with_data: bool) -> Scan:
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
        raise Damaged(f"not a readable database ({err})") from None
    try:
        try:
            db.execute("PRAGMA writable_schema=ON")  # a database shorter than its header: open
            connections = _sqlite_connections(db)
        except apsw.Error:
            if cut:
                return f"{detail}, inside its table of topics"
            raise Damaged("its table of topics cannot be read") from None
        except (ReaderError, KeyError, ValueError) as err:
            raise Damaged(f"its table of topics is malformed ({err})") from None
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
