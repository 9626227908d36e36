"""The U-Net configuration benchmark runs end to end (slow: it exports U-Nets at 400 x 400)."""

import importlib.util
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "experiments" / "bench_unet_configs.py"


@pytest.mark.slow
def test_bench_unet_configs_prints_the_table(capsys, monkeypatch):
    monkeypatch.syspath_prepend(str(SCRIPT.parent))  # it imports bench_models from its folder
    spec = importlib.util.spec_from_file_location("bench_unet_configs", SCRIPT)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    bench.main(["pconv_unet_half", "--repeats", "1"])
    out = capsys.readouterr().out
    assert "pconv_unet_half" in out and "onnxruntime ms" in out and "20,722" in out
