"""Bags cut mid-message (a recorder killed, a copy interrupted): ``BagLog`` reads, in file order,
exactly the messages whole before the cut (``riskcvar.io.bag_recovery``), then raises one error
that names the bag and says after how many messages it is cut; ``riskcvar-stream`` writes every
costmap before the cut and exits 2 with that one line, ``riskcvar-costmap`` maps a time before
it; a cut in the header or the first message is refused in one line."""

from __future__ import annotations

import shutil
import sqlite3
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from riskcvar.commands import costmap as costmap_cmd
from riskcvar.commands.stream import main as stream_main
from riskcvar.io.bag_recovery import Cut, TruncatedBag, recover
from riskcvar.io.ros_messages import BagError
from riskcvar.io.rosbag import BagLog, bag_root
from riskcvar.sim.bag import SimLog, write_bag

FORMATS = ("ros1", "sqlite3", "mcap")
PERIOD = 0.2  # windows at 2.0, 2.2, 2.4, 2.6 s of the small bag's 2.6 s


@pytest.fixture(scope="module")
def small_log(sim_log) -> SimLog:
    """The simulated log's first 2.6 s (27 scans), every 4th point: bags of ~1.6 MB."""
    first = min(s.time for s in sim_log.scans)
    scans = [replace(s, xyz=s.xyz[::4], intensity=s.intensity[::4], ranges=s.ranges[::4])
             for s in sim_log.scans if s.time <= first + 2.6 + 1e-6]  # fmt: skip
    return SimLog(scans, sim_log.mount, max(s.time for s in scans))


@pytest.fixture(scope="module")
def bags(small_log, tmp_path_factory) -> dict[str, Path]:
    """The small log as a bag of each format, named ``small`` (a ROS 2 bag: a directory)."""
    root = tmp_path_factory.mktemp("whole")
    return {fmt: write_bag(root / fmt / "small", small_log, fmt=fmt) for fmt in FORMATS}


def storage(bag: Path) -> Path:
    """The file of a ROS 1 bag, the storage file of a ROS 2 bag's directory."""
    return bag if bag.is_file() else next(p for p in bag.iterdir() if p.suffix in (".db3", ".mcap"))


def cut_copy(bag: Path, at: int, dest: Path) -> Path:
    """A copy of ``bag`` under ``dest`` (same name) whose storage file ends at byte ``at``."""
    dest.mkdir(parents=True, exist_ok=True)
    copy = dest / bag.name
    (shutil.copy if bag.is_file() else shutil.copytree)(bag, copy)
    with storage(copy).open("r+b") as f:
        f.truncate(at)
    return copy


def raw_messages(bag: Path) -> list[tuple[str, int, bytes]]:
    """Every message of a whole bag (rosbags' own reader): topic, time, serialised bytes."""
    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as r:
        return [(c.topic, t, bytes(raw)) for c, t, raw in r.messages()]


def in_file_order(bag: Path, fmt: str) -> list[tuple[tuple[str, int, bytes], int]]:
    """The whole bag's messages in the order they lie in the file, each with the byte its
    record ends at (ROS 1 and MCAP end a message record with its bytes, stored as they are;
    SQLite's rows in the order they were written, no byte)."""
    if fmt == "sqlite3":
        with sqlite3.connect(storage(bag)) as db:
            rows = db.execute("SELECT name, timestamp, data FROM messages JOIN topics ON "
                              "topics.id = topic_id ORDER BY messages.id").fetchall()  # fmt: skip
        return [((n, t, bytes(d)), -1) for n, t, d in rows]
    data = storage(bag).read_bytes()
    placed = []
    for msg in raw_messages(bag):
        pos = data.find(msg[2])
        assert pos > 0 and data.find(msg[2], pos + 1) < 0, "a message's bytes are not unique"
        placed.append((msg, pos + len(msg[2])))
    return sorted(placed, key=lambda m: m[1])


def recovered(bag: Path) -> tuple[list[tuple[str, int, bytes]], Cut]:
    """The messages ``bag_recovery`` reads of a cut bag, and where it says the cut is."""
    got = recover(bag_root(bag), get_typestore(Stores.ROS2_HUMBLE))
    assert got is not None
    reader, cut = got
    try:
        return [(c.topic, t, bytes(raw)) for c, t, raw in reader.messages()], cut
    finally:
        reader.close()


def one_error_line(err: str, prog: str) -> str:
    lines = [line for line in err.splitlines() if line.startswith(f"{prog}: error:")]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


# --- reading up to the cut ---------------------------------------------------------------------


@pytest.mark.parametrize("fmt", ["ros1", "mcap"])
def test_a_cut_gives_exactly_the_whole_messages_before_it(bags, fmt, tmp_path):
    """Cut in the middle of a message's bytes, or just after them: the messages before (and
    the one just ended), no more, no fewer, byte for byte, in file order."""
    placed = in_file_order(bags[fmt], fmt)
    ends = [end for _, end in placed]
    for k in (1, 2, 9, len(placed) // 2, len(placed) - 1):  # a pose, a cloud, ..., the last
        msg_len = len(placed[k][0][2])
        for at, whole in ((ends[k] - msg_len // 2, k), (ends[k], k + 1)):
            bag = cut_copy(bags[fmt], at, tmp_path / f"{k}_{at}")
            got, cut = recovered(bag)
            assert got == [m for m, _ in placed[:whole]], (k, at)
            assert cut.messages == whole
            s = "" if whole == 1 else "s"
            assert str(cut.error()).startswith(f"{bag}: truncated after {whole} complete "
                                               f"message{s}: the file ends ")  # fmt: skip
            assert f"inside a record at byte {at:,}" in cut.detail or k == len(placed) - 1


def test_sqlite_rows_before_the_cut(bags, tmp_path):
    """A cut SQLite database gives its rows in the order they were written, up to the first
    whose pages the cut reaches: more the later the cut, each byte for byte the whole bag's."""
    placed = [m for m, _ in in_file_order(bags["sqlite3"], "sqlite3")]
    size = storage(bags["sqlite3"]).stat().st_size
    counts = []
    for frac in (0.2, 0.45, 0.7, 0.95):
        for at in (int(size * frac) // 4096 * 4096, int(size * frac) + 1234):  # page, mid-page
            got, cut = recovered(cut_copy(bags["sqlite3"], at, tmp_path / str(at)))
            assert 0 < len(got) < len(placed) and got == placed[: len(got)], at
            assert cut.messages == len(got) and "the database ends at byte" in cut.detail
            counts.append(len(got))
    assert counts == sorted(counts) and counts[-1] > counts[0]


@pytest.mark.parametrize("fmt", ["ros1", "sqlite3", "mcap"])
def test_scans_and_windows_before_the_cut_then_one_error(bags, fmt, tmp_path):
    """The scans and windows of a cut bag are the whole bag's before the cut; then one
    ``TruncatedBag`` that names the bag."""
    size = storage(bags[fmt]).stat().st_size
    bag = cut_copy(bags[fmt], int(size * 0.8), tmp_path)
    with BagLog(bags[fmt]) as log:
        whole = list(log.scans())
        whole_windows = list(log.windows(np.arange(2.0, 2.61, PERIOD), strict=False))
    with BagLog(bag) as log, pytest.raises(TruncatedBag) as err:
        scans = []
        for scan in log.scans():
            scans.append(scan)
    assert str(bag) in str(err.value) and "\n" not in str(err.value)
    assert err.value.messages == log.cut.messages and 0 < len(scans) < len(whole)
    for a, b in zip(scans, whole, strict=False):
        assert a.time == b.time and np.array_equal(a.cloud.xyz, b.cloud.xyz)
    windows = []
    with BagLog(bag) as log, pytest.raises(TruncatedBag, match=r"truncated after \d+ complete"):
        for window in log.windows(np.arange(2.0, 2.61, PERIOD), strict=False):
            windows.append(window)
    assert len(windows) == sum(w.time <= scans[-1].time + 1e-9 for w in whole_windows) > 0
    for a, b in zip(windows, whole_windows, strict=False):
        assert a.time == b.time and np.array_equal(a.cloud().xyz, b.cloud().xyz)
    with BagLog(bag) as log:  # a window before the cut, asked for alone: no error
        assert log.window_at(2.0).relative_time == pytest.approx(2.0)
    with BagLog(bag) as log, pytest.raises(TruncatedBag):
        log.window_at()  # the last scan: after the cut, unknown


def _compressed_copy(bag: Path, fmt: str, kind: str, dest: Path) -> Path:
    """The bag rewritten with compressed chunks (ROS 1: bz2 or lz4; MCAP: zstd), its messages
    in the order of the original's file."""
    order = [m for m, _ in in_file_order(bag, fmt)]
    store = get_typestore(Stores.ROS2_HUMBLE)
    with AnyReader([bag], default_typestore=store) as r:
        cons = {c.topic: c for c in r.connections}
    if fmt == "ros1":
        from rosbags.rosbag1 import Writer

        writer = Writer(dest.with_suffix(".bag"))
        writer.set_compression(getattr(Writer.CompressionFormat, kind.upper()))
        with writer:
            out = {t: writer.add_connection(t, c.msgtype, msgdef=c.msgdef.data, md5sum=c.digest)
                   for t, c in cons.items()}  # fmt: skip
            for topic, t, raw in order:
                writer.write(out[topic], t, raw)
        return dest.with_suffix(".bag")
    from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer

    writer = Writer(dest, version=9, storage_plugin=StoragePlugin.MCAP)
    writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    with writer:
        out = {t: writer.add_connection(t, c.msgtype, typestore=store) for t, c in cons.items()}
        for topic, t, raw in order:
            writer.write(out[topic], t, raw)
    return dest


@pytest.mark.parametrize(("fmt", "kind"), [("ros1", "lz4"), ("ros1", "bz2"), ("mcap", "zstd")])
def test_compressed_chunks(bags, fmt, kind, tmp_path):
    """Compressed chunks: the messages before the cut are the whole bag's first ones (of a
    chunk the cut reaches, those its compressed bytes give)."""
    order = [m for m, _ in in_file_order(bags[fmt], fmt)]
    bag = _compressed_copy(bags[fmt], fmt, kind, tmp_path / "small")
    size = storage(bag).stat().st_size
    counts = []
    for frac in (0.3, 0.5, 0.7, 0.9):
        try:
            got, _ = recovered(cut_copy(bag, int(size * frac), tmp_path / str(frac)))
        except BagError as err:  # a cut in the first chunk's first block of compressed bytes
            assert "truncated before its first complete message" in str(err)
            got = []
        assert got == order[: len(got)], frac
        counts.append(len(got))
    assert counts == sorted(counts) and 0 < counts[-1] < len(order)


def test_a_bag_without_its_index(bags, tmp_path):
    """A ROS 1 bag whose recording did not finish (no index, ``index_pos`` 0): every message,
    then the error, which says the index is missing."""
    data = bytearray(storage(bags["ros1"]).read_bytes())
    at = data.index(b"index_pos=") + len(b"index_pos=")
    index_pos = int.from_bytes(data[at : at + 8], "little")
    data[at : at + 8] = bytes(8)
    bag = tmp_path / "small.bag"
    bag.write_bytes(bytes(data[:index_pos]))
    got, cut = recovered(bag)
    assert got == [m for m, _ in in_file_order(bags["ros1"], "ros1")]
    assert "its index is missing" in str(cut.error())


@pytest.mark.parametrize("fmt", ["ros1", "sqlite3", "mcap"])
def test_a_cut_in_the_header_or_first_message_is_refused(bags, fmt, tmp_path):
    first_end = 3000 if fmt == "sqlite3" else in_file_order(bags[fmt], fmt)[0][1]
    for at in (40, first_end - 20):
        bag = cut_copy(bags[fmt], at, tmp_path / str(at))
        with pytest.raises(BagError) as err:
            BagLog(bag)
        text = str(err.value)
        assert text.startswith(f"{bag}: cannot read the bag: it is truncated before its first "
                               "complete message") and "\n" not in text, text  # fmt: skip


def test_a_cut_before_any_cloud_names_the_cut(bags, tmp_path):
    """Whole messages, none of them a cloud: the topic error, and that the bag is cut."""
    placed = in_file_order(bags["ros1"], "ros1")
    bag = cut_copy(bags["ros1"], placed[2][1] - 10, tmp_path)  # tf, one pose
    with pytest.raises(
        BagError, match=r"no point cloud topic.*; the bag is truncated after 2 complete messages: "
    ):
        BagLog(bag)


# --- the commands ------------------------------------------------------------------------------


@pytest.mark.parametrize("fmt", ["ros1", "mcap"])
def test_stream_writes_the_costmaps_before_the_cut_and_exits_2(
    bags, fmt, checkpoint, tmp_path, capsys
):
    args = ["--model", str(checkpoint), "--period", str(PERIOD), "--no-baseline", "-q"]
    full = tmp_path / "full"
    assert stream_main([str(bags[fmt]), "-o", str(full), *args]) == 0
    names = sorted(p.name for p in full.glob("*.npz"))
    assert names == [f"small_t{t:.3f}.npz" for t in (2.0, 2.2, 2.4, 2.6)]
    capsys.readouterr()
    placed = in_file_order(bags[fmt], fmt)
    clouds = [end for (topic, _, _), end in placed if topic == "/velodyne_points"]
    bag = cut_copy(bags[fmt], clouds[23] - 100, tmp_path / "cut")  # mid scan 23 (2.3 s)
    out = tmp_path / "maps"
    with pytest.raises(SystemExit) as err:
        stream_main([str(bag), "-o", str(out), *args])
    line = one_error_line(capsys.readouterr().err, "riskcvar-stream")
    assert err.value.code == 2 and str(bag) in line
    assert f"truncated after {2 * 23 + 2} complete messages" in line  # tf, 24 poses, 23 clouds
    assert sorted(p.name for p in out.glob("*.npz")) == names[:2]  # 2.0, 2.2 s: before the cut
    for name in names[:2]:
        with np.load(out / name) as got, np.load(full / name) as want:
            assert sorted(got.files) == sorted(want.files)
            for key in set(want.files) - {"source"}:  # the input's path
                np.testing.assert_array_equal(got[key], want[key], err_msg=f"{name}: {key}")


def test_costmap_command_on_a_cut_bag(bags, checkpoint, tmp_path, capsys):
    """The last scan of a cut bag is unknown: one line, exit 2, nothing written; a time before
    the cut gives the whole bag's costmap there, with a warning that the bag is cut."""
    size = storage(bags["sqlite3"]).stat().st_size
    bag = cut_copy(bags["sqlite3"], int(size * 0.9), tmp_path / "cut")
    args = ["--model", str(checkpoint), "--alpha", "0.5", "--no-png"]
    out = tmp_path / "last.npz"
    with pytest.raises(SystemExit) as err:
        costmap_cmd.main([str(bag), *args, "--out", str(out)])
    line = one_error_line(capsys.readouterr().err, "riskcvar-costmap")
    assert err.value.code == 2 and str(bag) in line and "truncated after" in line
    assert not out.exists()
    costmap_cmd.main([str(bag), *args, "--time", "2.0", "--out", str(tmp_path / "cut.npz"), "-q"])
    assert f"{bag}: truncated after" in capsys.readouterr().err  # the warning
    costmap_cmd.main([str(bags["sqlite3"]), *args, "--time", "2.0", "--out",
                      str(tmp_path / "whole.npz"), "-q"])  # fmt: skip
    with np.load(tmp_path / "cut.npz") as got, np.load(tmp_path / "whole.npz") as want:
        np.testing.assert_array_equal(got["cvar"], want["cvar"])
