"""benchmarks/timing.py runs end to end (slow: it simulates a paper-sized cloud and exports the
default U-Net at 400 x 400)."""

import pytest

from benchmarks import timing


@pytest.mark.slow
def test_timing_prints_the_papers_table(capsys, tmp_path):
    timing.main(["--n", "2", "--clouds", "1", "--kitti", "--out", str(tmp_path)])
    out = capsys.readouterr().out
    assert "Handcrafted Costmap" in (tmp_path / "tables" / "timing.md").read_text()
    for row in ("Ground Segmentation", "Elevation Mapping", "Handcrafted Costmap",
                "CVaR-Learning Costmap, eager PyTorch", "CVaR-Learning Costmap, onnxruntime",
                "241.92", "48.94", "handcrafted / learned", "bound:"):  # fmt: skip
        assert row in out, row
