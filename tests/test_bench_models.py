"""The model benchmark runs end to end (slow: it builds and exports the default models)."""

import pytest

from benchmarks import models as bench_models


@pytest.mark.slow
def test_bench_models_prints_every_stage(capsys, tmp_path):
    bench_models.main(["--repeats", "2", "--size", "160", "--out", str(tmp_path)])
    out = capsys.readouterr().out
    assert "GFLOP/s" in (tmp_path / "tables" / "bench-models.md").read_text()
    for stage in ("matmul", "pconv_unet eager", "pconv_unet onnxruntime", "linknet_voxel eager"):
        assert stage in out
    assert "GFLOP/s" in out and "target <= 60 ms" in out
