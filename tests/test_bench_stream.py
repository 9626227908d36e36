"""experiments/bench_stream.py runs end to end on a small grid and prints the rate beside the
stage times for both runtimes."""

from benchmarks import stream as bench_stream


def test_bench_stream_prints_rate_and_stages(capsys):
    bench = bench_stream
    bench.main(["--n", "5", "--grid-size", "64", "--resolution", "0.25", "--npz", "--baseline"])
    out = capsys.readouterr().out
    for row in ("rate (Hz, steady state, wall)", "segmentation (ms)", "network (ms)",
                "handcrafted (ms)", "write (ms)", "mapping + costmap rate", "onnxruntime",
                "eager", "64 x 64 cells of 0.25 m", "target >= 10 Hz"):  # fmt: skip
        assert row in out, row
    rate_row = next(line for line in out.splitlines() if line.startswith("| rate"))
    assert all(float(v) > 0 for v in rate_row.split("|")[2:4])


def test_bench_stream_compares_alphas_mapped_once_with_a_pass_each(capsys):
    bench = bench_stream
    bench.main(["--n", "4", "--grid-size", "64", "--resolution", "0.25", "--alphas", "0.1", "0.9",
                "--density", "--runtimes", "onnxruntime"])  # fmt: skip
    out = capsys.readouterr().out
    for column in ("onnxruntime: alpha 0.1", "onnxruntime: 2 alphas, a pass each",
                   "onnxruntime: 2 alphas, mapped once", "unfamiliar score on"):  # fmt: skip
        assert column in out, column
    (ratio,) = [line for line in out.splitlines() if "mapped once / a pass each" in line]
    assert ratio.startswith("onnxruntime, 2 alphas") and "each alpha beyond the first" in ratio
