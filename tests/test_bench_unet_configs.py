"""The U-Net configuration benchmark runs end to end (slow: it exports U-Nets at 400 x 400)."""

import pytest

from benchmarks import unet_configs as bench_unet_configs


@pytest.mark.slow
def test_bench_unet_configs_prints_the_table(capsys):
    bench = bench_unet_configs
    bench.main(["ablation/pconv_unet_half", "--repeats", "1"])
    out = capsys.readouterr().out
    assert "pconv_unet_half" in out and "onnxruntime ms" in out and "20,722" in out
