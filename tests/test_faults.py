"""Faults on output: a full disk and a read-only target leave no partial file anywhere and the
previous output intact, and the error names the file being written (not the input read).

Where the test may mount (root, as in CI), a real tmpfs of a few kB is the full disk and a
remounted-read-only tmpfs the read-only one; elsewhere the same failures are faked where they
surface (``ENOSPC`` when the temporary file is synced, ``EROFS`` when it is renamed)."""

from __future__ import annotations

import errno
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest
import torch

import riskcvar.io.files as files
from riskcvar.calibrate import Calibration
from riskcvar.commands.costmap import main as costmap_main
from riskcvar.data.store import write_sample
from riskcvar.deploy.ros_out import CostmapBagWriter
from riskcvar.io.files import OutputError, atomic_path, atomic_write_text
from riskcvar.models.checksum import attach_to_checkpoint
from riskcvar.models.metadata import CKPT_CALIBRATION
from riskcvar.training.checkpoint_io import AtomicCheckpointIO

KITTI = Path(__file__).parent / "fixtures" / "kitti" / "000000.bin"
PREVIOUS = b"the previous output"


def _mount(folder: Path, size_kb: int) -> bool:
    folder.mkdir()
    return subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size_kb}k", "tmpfs",
                           str(folder)], capture_output=True).returncode == 0  # fmt: skip


def _fill(folder: Path) -> None:
    """Fill the filesystem of ``folder`` to the last byte."""
    fd = os.open(folder / "filler", os.O_WRONLY | os.O_CREAT)
    try:
        while os.write(fd, b"\0" * 512):
            pass
    except OSError as err:
        assert err.errno == errno.ENOSPC
    finally:
        os.close(fd)


@pytest.fixture(params=["full", "read-only"])
def broken(request, tmp_path, monkeypatch):
    """(folder, reason): a folder holding ``previous.out`` (``PREVIOUS``) where writing fails
    because the disk is full or the filesystem read-only."""
    folder = tmp_path / "target"
    mounted = _mount(folder, 64)
    (folder / "previous.out").write_bytes(PREVIOUS)
    if request.param == "full":
        if mounted:
            _fill(folder)
        else:

            def full(path):
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

            monkeypatch.setattr(files, "_fsync", full)
    elif mounted:
        subprocess.run(["mount", "-o", "remount,ro", str(folder)], check=True)
    else:
        real = os.replace

        def read_only(src, dst):
            if Path(dst).parent == folder:
                raise OSError(errno.EROFS, os.strerror(errno.EROFS))
            return real(src, dst)

        monkeypatch.setattr(os, "replace", read_only)
    yield folder, request.param
    if mounted:
        subprocess.run(["umount", "-l", str(folder)], check=False)  # lazy: even if a file is open


def _intact(folder: Path) -> None:
    """The previous output as it was, and nothing else but the filler."""
    assert (folder / "previous.out").read_bytes() == PREVIOUS
    assert sorted(p.name for p in folder.iterdir()) in (["previous.out"],
                                                        ["filler", "previous.out"])  # fmt: skip


def test_the_library_writers_leave_no_partial_file(broken):
    folder, _ = broken
    target = folder / "previous.out"
    writers = [
        lambda: atomic_write_text(target, "x" * 100_000),
        lambda: Calibration((0.1, 0.9), (0.2, 0.8), source="test").save(target),
        lambda: write_sample(folder, "previous.out", {"labels": np.zeros((4, 64, 64), np.float32)}),
    ]
    for write in writers:
        with pytest.raises(OutputError) as err:
            write()
        assert err.value.filename == str(target) and "cannot write" in str(err.value)
        _intact(folder)
    with pytest.raises(OutputError), atomic_path(target) as tmp, open(tmp, "wb") as f:
        np.savez(f, big=np.zeros(100_000, np.float32))
    _intact(folder)


def test_a_path_relative_to_the_working_directory_is_written_whole(tmp_path, monkeypatch):
    """``README.md`` as given on a command line: its directory is ``.``."""
    monkeypatch.chdir(tmp_path)
    Path("page.md").write_text("old")
    assert atomic_write_text(Path("page.md"), "new") == Path("page.md")
    assert Path("page.md").read_text() == "new"
    assert [p.name for p in tmp_path.iterdir()] == ["page.md"]  # no temporary file left


def test_checkpoints_are_written_whole(broken, checkpoint):
    folder, _ = broken
    target = folder / "previous.out"
    ckpt = torch.load(checkpoint, map_location="cpu", weights_only=True)
    with pytest.raises(OutputError, match=r"previous\.out"):
        AtomicCheckpointIO().save_checkpoint(ckpt, target)
    _intact(folder)
    cal = Calibration((0.1, 0.9), (0.2, 0.8), source="test").to_dict()
    with pytest.raises(OutputError, match=r"previous\.out"):
        attach_to_checkpoint(checkpoint, {CKPT_CALIBRATION: cal}, target)
    _intact(folder)


def test_an_output_bag_is_there_whole_or_not_at_all(broken, checkpoint, tmp_path):
    """A bag that cannot be made leaves nothing; one closed after a failed stream is complete."""
    folder, _ = broken
    for name in ("out.bag", "out_ros2"):
        with pytest.raises(OutputError, match=name):
            writer = CostmapBagWriter(folder / name)
            writer.close()
        _intact(folder)
    fine = tmp_path / "fine.bag"
    with pytest.raises(RuntimeError), CostmapBagWriter(fine):
        raise RuntimeError("the stream failed")
    assert not fine.exists() and not list(tmp_path.glob(".fine.bag*"))


def test_costmap_on_a_broken_target_names_the_output(broken, checkpoint, capsys):
    """riskcvar-costmap exits 2 with one line naming the output file, and the costmap that
    was there before stays as it was."""
    folder, reason = broken
    out = folder / "previous.out"
    with pytest.raises(SystemExit) as exit_:
        costmap_main([str(KITTI), "--kitti", "--model", str(checkpoint), "-o", str(out),
                      "--no-png", "-q"])  # fmt: skip
    assert exit_.value.code == 2
    line = capsys.readouterr().err.strip().splitlines()[-1]
    assert "previous.out" in line and "000000.bin" not in line, line
    assert ("No space left" in line) if reason == "full" else ("read-only" in line.lower()), line
    _intact(folder)
