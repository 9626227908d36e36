import json

import numpy as np
import pytest

from riskcvar.data.store import (
    JOURNAL,
    ChecksumError,
    Dataset,
    DatasetError,
    append_journal,
    as_float16,
    completed,
    encode,
    load_sample,
    read_journal,
    sample_path,
    write_manifest,
    write_sample,
)


def _row(entry, **extra):
    row = dict(environment="SA", sample=0, world=0, world_seed=0, time=2.0, x=1.0, y=2.0,
               z=0.0, roll=0.0, pitch=0.0, yaw=0.5)  # fmt: skip
    row.update(extra)
    row.update(entry)
    return row


def test_round_trip_without_pickle(tmp_path):
    arrays = {"features": as_float16("f", np.arange(12.0).reshape(3, 4)),
              "known": np.ones((3, 4), bool), "pose": np.eye(4)}  # fmt: skip
    entry = write_sample(tmp_path, sample_path("SA", 0, 7), arrays)
    assert entry["file"] == "samples/SA/SA_w000_00007.npz"
    with np.load(tmp_path / entry["file"], allow_pickle=False) as z:
        assert z["features"].dtype == np.float16 and z["known"].dtype == bool
    out = load_sample(tmp_path, entry)
    assert set(out) == set(arrays) and np.array_equal(out["features"], arrays["features"])
    assert not list((tmp_path / "samples" / "SA").glob("*.tmp"))  # temporary file gone


def test_corrupted_file_is_caught(tmp_path):
    entry = write_sample(tmp_path, sample_path("LC", 1, 0), {"a": np.arange(100.0)})
    path = tmp_path / entry["file"]
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    path.write_bytes(bytes(data))
    with pytest.raises(ChecksumError, match="LC_w001_00000"):
        load_sample(tmp_path, entry)
    append_journal(tmp_path, _row(entry))
    assert completed(tmp_path) == {}  # a resume regenerates it
    write_manifest(tmp_path, [_row(entry)])
    assert Dataset(tmp_path).check() == [entry["file"]]


def test_bad_arrays_are_refused():
    with pytest.raises(ValueError, match="float16"):
        as_float16("counts", np.array([1e6]))
    with pytest.raises(ValueError, match="dtype object"):
        encode({"x": np.array([{"a": 1}], dtype=object)})
    assert np.isnan(as_float16("x", np.array([np.nan, 1.0]))[0])


def test_journal_survives_a_cut_last_line(tmp_path):
    e0 = write_sample(tmp_path, sample_path("SO", 0, 0), {"a": np.zeros(3)})
    e1 = write_sample(tmp_path, sample_path("SO", 0, 1), {"a": np.ones(3)})
    append_journal(tmp_path, _row(e0))
    append_journal(tmp_path, _row(e1, sample=1))
    with open(tmp_path / JOURNAL, "a") as f:
        f.write(json.dumps(_row(e1, sample=2))[:30])  # killed mid-write
    assert [r["sample"] for r in read_journal(tmp_path)] == [0, 1]
    assert set(completed(tmp_path)) == {e0["file"], e1["file"]}


def test_manifest_reads_with_pandas(tmp_path):
    entries = [
        write_sample(tmp_path, sample_path("TA", 0, i), {"a": np.full(2, i)}) for i in (1, 0)
    ]
    write_manifest(tmp_path, [_row(e, sample=i) for e, i in zip(entries, (1, 0), strict=True)])
    ds = Dataset(tmp_path)
    assert list(ds.manifest["sample"]) == [0, 1] and len(ds) == 2
    assert ds[1]["a"].tolist() == [1, 1] and ds.check() == []
    with pytest.raises(DatasetError, match="generate the data first"):
        Dataset(tmp_path / "nowhere")


def test_a_dataset_yaml_from_before_pose_sigma_moved_reads_as_today(tmp_path):
    """``labels.pose_sigma`` of older datasets is ``mapping.pose_sigma`` now: such a dataset
    still resumes (prepare_root sees the same settings) and reports its mapping's pose_sigma."""
    from omegaconf import OmegaConf

    from riskcvar.data.store import CONFIG, prepare_root, read_config

    today = {"mapping": {"grid": {"size": 8}, "pose_sigma": 0.2}, "labels": {"truth": 3}}
    old = {"mapping": {"grid": {"size": 8}}, "labels": {"truth": 3, "pose_sigma": 0.2}}
    (tmp_path / CONFIG).write_text(OmegaConf.to_yaml(OmegaConf.create(old)))
    assert read_config(tmp_path) == today
    prepare_root(tmp_path, today)  # no "generated with other settings"
    with pytest.raises(ValueError, match="mapping"):
        prepare_root(tmp_path, {**today, "mapping": {"grid": {"size": 8}, "pose_sigma": 0.3}})


def test_the_sample_cache_returns_the_files_arrays_read_only_within_its_bound(tiny_dataset):
    from riskcvar.data.store import Dataset

    plain = Dataset(tiny_dataset, verify=False)
    size = sum(a.nbytes for a in plain[0].values())
    cached = Dataset(tiny_dataset, verify=False, cache_bytes=2 * size + 1)
    for i in (0, 1, 2, 0, 1):  # three samples through room for two: the oldest goes first
        got, want = cached[i], plain[i]
        assert sorted(got) == sorted(want)
        for name in want:
            np.testing.assert_array_equal(got[name], want[name])
            assert not got[name].flags.writeable
        assert cached._cached <= cached.cache_bytes
    assert list(cached._cache) == [0, 1]
    with pytest.raises(ValueError, match="read-only"):
        cached[0]["labels"][...] = 0
