"""The reader over a truncated bag's files (``RecoveredBag``) and ``recover``."""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Collection, Generator, Iterator
from pathlib import Path
from typing import Any

from riskcvar.io.bag_recovery.framing import (
    Cut,
    Damaged,
    Event,
    Scan,
    storage,
    zstd,
)
from riskcvar.io.bag_recovery.mcap import scan_mcap
from riskcvar.io.bag_recovery.ros1 import scan_ros1
from riskcvar.io.bag_recovery.sqlite import scan_sqlite
from riskcvar.io.ros_messages import BagError

_SCANS: dict[str, Callable[[Path, bool], Scan]] = {
    ".bag": scan_ros1,
    ".mcap": scan_mcap,
    ".db3": scan_sqlite,
}


class RecoveredBag:
    """The messages of a truncated bag before its cut, as a ``rosbags`` reader gives them to
    ``AnyReader``: ``open()`` reads the files once (connections, counts, and why the read
    stopped: ``detail``, None where nothing was cut), ``messages()`` reads them again each
    time, in file order, up to the messages the first read counted (a file still growing
    gives the same messages each time)."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self.files, self.compressed = storage(root)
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
                raise Damaged(f"a message of an unknown connection {key}")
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
                yield connection, time, zstd().decompress(data) if self.compressed else data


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
    except Damaged:
        return None
    if bag.detail is None:
        reader.close()
        return None
    if bag.count == 0:
        reader.close()
        raise BagError(f"{root}: cannot read the bag: it is truncated before its first complete "
                       f"message ({bag.detail})")  # fmt: skip
    return reader, Cut(root, bag.count, bag.detail)
