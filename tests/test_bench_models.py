"""The model benchmark runs end to end (slow: it builds and exports the default models)."""

import importlib.util
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "experiments" / "bench_models.py"


@pytest.mark.slow
def test_bench_models_prints_every_stage(capsys):
    spec = importlib.util.spec_from_file_location("bench_models", SCRIPT)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    bench.main(["--repeats", "2", "--size", "160"])
    out = capsys.readouterr().out
    for stage in ("matmul", "pconv_unet eager", "pconv_unet onnxruntime", "linknet_voxel eager"):
        assert stage in out
    assert "GFLOP/s" in out and "target <= 60 ms" in out
