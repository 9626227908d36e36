"""Issue 15 beyond the readers: weights checksums, output checks, the commands' one error
contract, output paths, the manifest against the journal, config checks before generation."""

import json
import shutil
import subprocess
import sys
import warnings

import numpy as np
import pytest
import torch

from riskcvar.calibrate import Calibration
from riskcvar.checks import check_costmap
from riskcvar.cli import check_output, check_output_dir
from riskcvar.commands.costmap import main as costmap_main
from riskcvar.commands.export import main as export_main
from riskcvar.data.datamodule import CostmapDataModule
from riskcvar.data.store import MANIFEST, Dataset, DatasetError, rebuild_manifest
from riskcvar.deploy.onnx_file import export_checkpoint
from riskcvar.deploy.predictor import load_predictor
from riskcvar.losses import CVaRLoss
from riskcvar.models.checksum import (
    WeightsChecksumError,
    checkpoint_sha256,
    onnx_graph_sha256,
    verify_checkpoint,
)
from riskcvar.models.metadata import CKPT_CHECKSUM, ONNX_CALIBRATION, ONNX_CHECKSUM, ModelFileError
from tests.conftest import tiny_train_config
from tests.helpers.onnx_metadata import onnx_props, with_onnx_props

SCAN = np.random.default_rng(0).uniform(-6, 6, (4000, 3)).astype(np.float32)
SCAN[:, 2] = np.abs(SCAN[:, 2]) * 0.05 - 0.6  # a floor 0.6 m below the sensor


def _exit(capsys, main, *argv) -> str:
    """Run a command that must fail: exit status 2 and one line on stderr (no traceback)."""
    capsys.readouterr()
    with pytest.raises(SystemExit) as exc:
        main([str(a) for a in argv])
    assert exc.value.code == 2
    lines = [ln for ln in capsys.readouterr().err.splitlines() if "error:" in ln]
    assert len(lines) == 1, lines
    return lines[0]


@pytest.fixture
def scan(tmp_path):
    path = tmp_path / "scan.npz"
    np.savez(path, points=SCAN)
    return path


def _edit_checkpoint(src, dst, edit, rehash: bool) -> None:
    ckpt = torch.load(src, map_location="cpu", weights_only=True)
    edit(ckpt["state_dict"])
    if rehash:
        ckpt[CKPT_CHECKSUM] = checkpoint_sha256(ckpt)
    torch.save(ckpt, dst)


def _first_weight(state):
    return next(k for k, v in state.items() if k.startswith("net.") and v.is_floating_point())


def test_checkpoint_checksum_catches_a_flipped_bit(checkpoint, tmp_path):
    ckpt = torch.load(checkpoint, map_location="cpu", weights_only=True)
    assert ckpt[CKPT_CHECKSUM] == checkpoint_sha256(ckpt)  # written at save
    verify_checkpoint(checkpoint, ckpt)

    def flip(state):  # one exponent bit of one weight
        w = state[_first_weight(state)]
        w.view(torch.int32).view(-1)[0] ^= 1 << 29

    bad = tmp_path / "flipped.ckpt"
    _edit_checkpoint(checkpoint, bad, flip, rehash=False)
    with pytest.raises(
        WeightsChecksumError, match=r"flipped\.ckpt: the weights or configs do not match"
    ):
        load_predictor(bad)

    def poison(state):
        state[_first_weight(state)].view(-1)[0] = float("nan")

    nan = tmp_path / "nan.ckpt"
    _edit_checkpoint(checkpoint, nan, poison, rehash=True)
    with pytest.raises(ModelFileError, match=r"nan\.ckpt: non-finite weights"):
        load_predictor(nan)


def test_onnx_checksum_catches_copied_metadata(checkpoint, tmp_path):
    import onnx

    good, _ = export_checkpoint(checkpoint, tmp_path / "good.onnx", check=False)
    props = {p.key: p.value for p in onnx.load(str(good)).metadata_props}
    assert ONNX_CHECKSUM in props
    load_predictor(good)  # verifies

    other = tmp_path / "other.ckpt"
    _edit_checkpoint(checkpoint, other, lambda s: s[_first_weight(s)].mul_(4), rehash=True)
    foreign, _ = export_checkpoint(other, tmp_path / "foreign.onnx", check=False)
    model = onnx.load(str(foreign))
    onnx.helper.set_model_props(model, props)  # metadata copied from another model
    onnx.save(model, str(foreign))
    with pytest.raises(
        WeightsChecksumError, match=r"foreign\.onnx: the checksum .* does not match the graph and"
    ):
        load_predictor(foreign)


def _loads_quietly(path):
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)
        return load_predictor(path)


CAL = Calibration((0.3, 0.9), (0.1, 0.5), n_samples=5, source="test")


def test_onnx_checksum_covers_the_metadata(checkpoint, tmp_path):
    cal = export_checkpoint(checkpoint, tmp_path / "cal.onnx", check=False, calibration=CAL)[0]
    assert _loads_quietly(cal).calibration == CAL  # unedited: verified, no warning
    props = onnx_props(cal)
    assert ONNX_CALIBRATION in json.loads(props[ONNX_CHECKSUM])["metadata"]

    edited = json.loads(props[ONNX_CALIBRATION])
    edited["model_alphas"] = [0.2, 0.6]  # still a valid calibration: it would load silently
    edited = {**props, ONNX_CALIBRATION: json.dumps(edited)}
    unchecked = with_onnx_props(cal, {k: v for k, v in edited.items() if k != ONNX_CHECKSUM},
                                tmp_path / "unchecked.onnx")  # fmt: skip
    with pytest.warns(UserWarning, match=r"unchecked\.onnx: no weights checksum"):
        assert load_predictor(unchecked).calibration.model_alphas == (0.2, 0.6)
    with pytest.raises(WeightsChecksumError, match=r"edited\.onnx: the checksum in its metadata "
                       r"\(riskcvar\.weights_sha256\) does not match the metadata entry "
                       r"riskcvar\.calibration \(edited, or copied"):  # fmt: skip
        load_predictor(with_onnx_props(cal, edited, tmp_path / "edited.onnx"))

    # entries copied from another exported model: its calibration, its checkpoint's name
    other = tmp_path / "other.ckpt"
    _edit_checkpoint(checkpoint, other, lambda s: s[_first_weight(s)].mul_(4), rehash=True)
    theirs = onnx_props(export_checkpoint(other, tmp_path / "o.onnx", check=False,
                        calibration=Calibration((0.5,), (0.2,), source="other"))[0])  # fmt: skip
    assert theirs[ONNX_CALIBRATION] != props[ONNX_CALIBRATION]
    for key in (ONNX_CALIBRATION, "riskcvar.checkpoint"):
        copied = with_onnx_props(cal, {**props, key: theirs[key]}, tmp_path / "copied.onnx")
        with pytest.raises(WeightsChecksumError, match=rf"copied\.onnx: .* entry {key} \(edited"):
            load_predictor(copied)
    plain = export_checkpoint(checkpoint, tmp_path / "plain.onnx", check=False)[0]
    mine = onnx_props(plain)
    added = with_onnx_props(plain, {**mine, ONNX_CALIBRATION: theirs[ONNX_CALIBRATION]},
                            tmp_path / "added.onnx")  # fmt: skip
    with pytest.raises(WeightsChecksumError, match=r"added\.onnx: .* riskcvar\.calibration "
                       r"\(added after export\)"):  # fmt: skip
        load_predictor(added)
    removed = with_onnx_props(cal, {k: v for k, v in props.items() if k != ONNX_CALIBRATION},
                              tmp_path / "removed.onnx")  # fmt: skip
    with pytest.raises(WeightsChecksumError, match=r"riskcvar\.calibration \(removed after"):
        load_predictor(removed)
    bad = with_onnx_props(cal, {**props, ONNX_CHECKSUM: '{"graph": 1}'}, tmp_path / "bad.onnx")
    with pytest.raises(WeightsChecksumError, match=r"bad\.onnx: .* is not a riskcvar checksum"):
        load_predictor(bad)


def test_onnx_graph_only_checksum_still_loads_with_a_warning(checkpoint, tmp_path):
    """A file exported before the metadata was covered: its checksum is the graph's digest."""
    import onnx

    cal = export_checkpoint(checkpoint, tmp_path / "cal.onnx", check=False, calibration=CAL)[0]
    graph_only = onnx_graph_sha256(onnx.load(str(cal)))
    old = with_onnx_props(
        cal, {**onnx_props(cal), ONNX_CHECKSUM: graph_only}, tmp_path / "old.onnx"
    )
    with pytest.warns(UserWarning, match=r"old\.onnx: its checksum covers the graph only"):
        assert load_predictor(old).calibration == CAL
    other = tmp_path / "other.ckpt"  # its graph is still verified
    _edit_checkpoint(checkpoint, other, lambda s: s[_first_weight(s)].mul_(4), rehash=True)
    foreign = export_checkpoint(other, tmp_path / "foreign.onnx", check=False)[0]
    foreign = with_onnx_props(foreign, onnx_props(old), foreign)
    with pytest.raises(WeightsChecksumError, match=r"foreign\.onnx: the graph and weights"):
        load_predictor(foreign)


def test_outputs_out_of_range_are_never_written(tmp_path):
    known = np.zeros((4, 4), bool)
    known[1:3, 1:3] = True
    ok = np.where(known, 0.5, np.nan)
    check_costmap({"var": ok, "cvar": ok}, known, target="m.npz")
    for var, cvar, why in ((np.where(known, 4.0, np.nan), ok, "var: 0 non-finite and 4 outside"),
                           (ok, np.where(known, np.nan, np.nan), "cvar: 4 non-finite"),
                           (np.full((4, 4), 0.5), ok, "var: values on unknown cells")):  # fmt: skip
        with pytest.raises(ValueError, match=f"refusing to write m.npz: {why}"):
            check_costmap({"var": var, "cvar": cvar}, known, target="m.npz")


def test_costmap_output_paths(checkpoint, scan, tmp_path, capsys):
    err = _exit(capsys, costmap_main, scan, "--model", checkpoint, "-o", scan.with_suffix(""))
    assert f"{scan} is the input" in err and np.array_equal(np.load(scan)["points"], SCAN)
    capsys.readouterr()
    costmap_main([str(scan), "--model", str(checkpoint), "-o", str(tmp_path / "map"), "--no-png"])
    assert (tmp_path / "map.npz").is_file() and not (tmp_path / "map").exists()
    assert f"wrote {tmp_path / 'map.npz'}" in capsys.readouterr().err
    z = np.load(tmp_path / "map.npz")
    for name in ("var", "cvar", "mu", "sigma", "handcrafted_var", "handcrafted_cvar"):
        on = z[name][z["known"]]
        assert np.isfinite(on).all() and on.min() >= 0 and on.max() <= 1, name
    (tmp_path / "file").write_text("x")
    err = _exit(capsys, costmap_main, scan, "--model", checkpoint, "-o", tmp_path / "file" / "m")
    assert "not a directory" in err


def test_commands_name_the_input(checkpoint, tmp_path, capsys):
    junk = tmp_path / "junk.ckpt"
    junk.write_bytes(b"\x80\x04random")
    err = _exit(capsys, export_main, checkpoint, "--mapping", junk, "-o", tmp_path / "m.onnx")
    assert f"{junk}: not a readable checkpoint" in err
    err = _exit(capsys, export_main, checkpoint, "--grid-size", "0", "-o", tmp_path / "m.onnx")
    assert "--grid-size: must be a finite number > 0" in err  # refused at parse time
    npz = tmp_path / "text.npz"
    np.savez(npz, points=np.array(["a", "b", "c"]))
    err = _exit(capsys, costmap_main, npz, "--model", checkpoint)
    assert f"{npz}: points must be numeric" in err
    assert check_output(tmp_path / "a.NPZ", ".npz") == tmp_path / "a.NPZ"
    bag = tmp_path / "run"
    bag.mkdir()
    with pytest.raises(ValueError, match=r"dataset directory .*run/data is \(inside\) the input"):
        check_output_dir(bag / "data", [bag], what="dataset")
    with pytest.raises(OSError, match="is a file"):  # an OutputError: it names the output
        check_output_dir(npz, [bag])
    assert check_output_dir(tmp_path / "new" / "data", [bag]) == tmp_path / "new" / "data"


def test_a_command_in_a_subprocess_prints_no_traceback(checkpoint, tmp_path):
    bad = tmp_path / "bad.pcd"
    bad.write_text("VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT -1 1 1\nPOINTS 1\n"
                   "DATA ascii\n1 2 3\n")  # fmt: skip
    cmd = [sys.executable, "-m", "riskcvar.commands.costmap", str(bad), "--model", str(checkpoint)]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert done.returncode == 2 and "Traceback" not in done.stderr
    assert done.stderr.strip().splitlines()[-1].startswith(f"riskcvar-costmap: error: {bad}:")


def test_truncated_or_emptied_manifest_is_reported_and_rebuilt(bag_dataset, tmp_path):
    root = tmp_path / "bag"
    shutil.copytree(bag_dataset, root)
    n = len(Dataset(root))
    text = (root / MANIFEST).read_text().splitlines()
    (root / MANIFEST).write_text("\n".join(text[: len(text) // 2 + 1]) + "\n")  # a row boundary
    with pytest.raises(DatasetError, match=r"lists \d+ samples but misses .*truncated or empt"):
        Dataset(root)
    (root / MANIFEST).write_text("")
    with pytest.raises(DatasetError, match="lists 0 samples but misses"):
        Dataset(root)
    rebuild_manifest(root)
    assert len(Dataset(root)) == n and not Dataset(root).check()


def test_config_values_checked_before_generation(tmp_path):
    with pytest.raises(ValueError, match="unknown CVaR fit 'median'"):
        CVaRLoss(fit="median")
    with pytest.raises(ValueError, match="batch_size must be >= 1"):
        CostmapDataModule(batch_size=0, root=str(tmp_path / "d"))
    with pytest.raises(ValueError, match=r"holdout='XX' is not among .*\['SA'\]"):
        CostmapDataModule(holdout="XX", root=str(tmp_path / "d"), environments={"SA": 1, "LC": 0})
    from riskcvar.job import run

    root = tmp_path / "never"
    cfg = tiny_train_config(
        root, tmp_path / "out", "loss.fit=median", "data.generate_if_missing=true"
    )
    with pytest.raises(Exception, match="unknown CVaR fit 'median'"):
        run(cfg)
    assert not root.exists()  # refused before any data was generated
