import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from riskcvar.channels import HANDCRAFTED_COMPONENTS, KNOWN, N_FEATURES
from riskcvar.conf_schemas import compose_config
from riskcvar.data.generate import data_config, generate, per_environment
from riskcvar.data.store import JOURNAL, ChecksumError, Dataset, DatasetError, completed
from riskcvar.data.writer import SAMPLE_ARRAYS
from tests.conftest import tiny_data_config


def tiny(root, **over):
    cfg = data_config(tiny_data_config(root))
    for k, v in over.items():
        setattr(cfg, k, v)
    return cfg


@pytest.fixture(scope="module")
def full(tmp_path_factory):
    root = tmp_path_factory.mktemp("tiny")
    t = time.perf_counter()
    manifest = generate(tiny(root), progress=False)
    return root, manifest, time.perf_counter() - t


def test_tiny_generates_in_seconds(full):
    root, manifest, seconds = full
    assert seconds < 120  # 18 samples: ~10 s on two quiet cores, a guard against a pathology
    assert len(manifest) == 12 + 6  # and one sample of a held-out world per environment
    assert set(manifest.environment) == {"SA", "SO", "LM", "LC", "TA", "TB"}
    ds = Dataset(root)
    assert ds.check() == [] and ds.config["grid"] == {"size": 32, "resolution": 0.25}
    s = ds[0]
    assert set(s) == set(SAMPLE_ARRAYS)
    for name, (dtype, _, _) in SAMPLE_ARRAYS.items():
        assert s[name].dtype == np.dtype(dtype), name
    assert s["features"].shape == (N_FEATURES, 32, 32) and s["labels"].shape == (4, 32, 32)
    assert np.array_equal(s["known"], s["features"][KNOWN] > 0)
    # the handcrafted component costs: unknown where mu is, in [0, 1], and mu their noisy-or
    c = s["components"].astype(np.float32)
    assert c.shape == (len(HANDCRAFTED_COMPONENTS), 32, 32)
    assert np.array_equal(np.isnan(c).any(0), np.isnan(s["mu"])) and s["known"].any()
    k = s["known"]
    assert ((c[:, k] >= 0) & (c[:, k] <= 1)).all()
    np.testing.assert_allclose(1 - np.prod(1 - c[:, k], axis=0), s["mu"][k], atol=2e-3)
    table = per_environment(ds.manifest)
    assert list(table.index) == ["SA", "SO", "LM", "LC", "TA", "TB"]
    assert (table.samples == 2).all() and (table.heldout_world_samples == 1).all()
    held = ds.manifest[ds.manifest["heldout_world"]]
    assert (held["world"] >= 900).all() and set(held["world_seed"]) == {900}
    assert ds[int(held.index[0])]["labels"].shape == (6, 32, 32)  # their own K
    assert not set(held["sample"]) & set(ds.manifest[~ds.manifest["heldout_world"]]["sample"])


def test_labels_are_stochastic_and_truth_is_known(full):
    root, _, _ = full
    ds = Dataset(root)
    differ = 0
    for i in range(len(ds)):
        s = ds[i]
        lab = np.nan_to_num(s["labels"][:, s["known"]].astype(np.float32), nan=-1.0)
        differ += int((lab.max(0) - np.where(lab < 0, 2.0, lab).min(0) > 0.05).sum())
        assert np.isfinite(s["truth"]).all() and ((s["truth"] >= 0) & (s["truth"] <= 1)).all()
        assert np.isnan(s["mu"][~s["known"]]).all()
    assert differ > 50


def _same(part, manifest):
    """Rows of ``part`` have the checksums of the same samples in ``manifest``."""
    ref = manifest.set_index("file").sha256
    assert len(part) and list(part.sha256) == list(ref[part.file])


def test_fixed_seed_is_deterministic_whatever_the_workers(full, tmp_path):
    _, manifest, _ = full
    again = generate(tiny(tmp_path, workers=2, environments={"LM": 2}), progress=False)
    _same(again, manifest)


def test_interrupted_run_resumes_to_the_same_dataset(full, tmp_path):
    _, manifest, _ = full
    cfg = tiny(tmp_path, environments={"SA": 2, "TB": 1})
    generate(cfg, progress=False, limit=1)  # "killed" after one sample
    # what a kill leaves behind: a half-written line in the journal and a temporary file
    with open(tmp_path / JOURNAL, "a") as f:
        f.write('{"environment": "TB", "sam')
    (tmp_path / "samples" / "TB").mkdir(parents=True, exist_ok=True)
    (tmp_path / "samples" / "TB" / ".TB_w000_00000.npz.123.tmp").write_bytes(b"partial")
    assert len(completed(tmp_path)) == 1
    resumed = generate(cfg, progress=False)
    assert len(resumed) == 3 + 2  # and each environment's held-out-world sample
    _same(resumed, manifest)


def test_corrupted_sample_is_caught_and_regenerated(full, tmp_path):
    _, manifest, _ = full
    cfg = tiny(tmp_path, environments={"SO": 1})
    generate(cfg, progress=False)
    row = Dataset(tmp_path).manifest.iloc[0]
    path = tmp_path / row.file
    data = bytearray(path.read_bytes())
    data[100] ^= 0x01
    path.write_bytes(bytes(data))
    with pytest.raises(ChecksumError, match=Path(row.file).name):
        Dataset(tmp_path)[0]
    assert Dataset(tmp_path).check() == [row.file]
    fixed = generate(cfg, progress=False)  # a rerun rewrites what fails its checksum
    _same(fixed, manifest)


def test_resume_refuses_other_settings(tmp_path):
    cfg = tiny(tmp_path, environments={"SA": 1})
    generate(cfg, progress=False)
    other = tiny(tmp_path, environments={"SA": 1}, label_draws=2)
    with pytest.raises(DatasetError, match="label_draws"):
        generate(other, progress=False)
    other.overwrite = True
    assert len(generate(other, progress=False)) == 1 + 1  # and its held-out-world sample
    assert json.loads((tmp_path / JOURNAL).read_text().splitlines()[0])["environment"] == "SA"


@pytest.mark.parametrize(
    ("name", "size", "counts"),
    [("small", 160, [79, 144, 47, 17, 43, 57]), ("paper", 400, [1585, 2883, 942, 331, 852, 1148])],
)
def test_configs_compose(name, size, counts):
    dc = data_config(compose_config("generate", [f"data={name}"]).data)
    assert dc.grid.size == size and dc.mapping.grid == dc.grid and dc.label_draws == 8
    assert list(dc.environments.values()) == counts
    cfg = compose_config("generate", [f"data={name}", "data.batch_size=8"])
    assert data_config(cfg.data).grid.size == size  # foreign (DataModule) keys are ignored
    with pytest.raises(ValueError, match=r"mapping\.grid"):
        data_config({"grid": {"size": 64}, "mapping": {"grid": {"size": 32}}})


@pytest.mark.slow
def test_killed_generator_process_resumes(full, tmp_path):
    """The entry point itself, killed with SIGKILL mid-run, then run again."""
    _, manifest, _ = full
    cmd = [sys.executable, "-m", "riskcvar.commands.generate", "data=tiny", f"data.root={tmp_path}",
           f"hydra.run.dir={tmp_path / 'hydra'}"]  # fmt: skip
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    journal = tmp_path / JOURNAL
    deadline = time.time() + 120
    while time.time() < deadline and proc.poll() is None:
        if journal.is_file() and len(journal.read_text().splitlines()) >= 3:
            break
        time.sleep(0.05)
    proc.kill()
    proc.wait()
    assert 3 <= len(completed(tmp_path)) < 12
    assert not (tmp_path / "manifest.csv").exists()
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "LC" in done.stdout  # the per-environment summary
    _same(Dataset(tmp_path).manifest, manifest)


def test_the_loading_keys_are_the_datamodules_arguments():
    import inspect

    from riskcvar.data.datamodule import CostmapDataModule
    from riskcvar.data.loading import LOADING_KEYS

    params = inspect.signature(CostmapDataModule.__init__).parameters.values()
    named = {p.name for p in params if p.kind is p.POSITIONAL_OR_KEYWORD and p.name != "self"}
    assert set(LOADING_KEYS) == named
