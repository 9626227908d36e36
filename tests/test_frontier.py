"""The accuracy-latency frontier on a real (tiny) run: accuracy from its test, latency timed
beside the handcrafted costmap at 400 x 400; and the mu-reproduction diagnostic's reading."""

import numpy as np
import pandas as pd
import pytest

from experiments import mu_floor
from riskcvar.commands.report import main as report_main
from riskcvar.report import frontier


def test_frontier_table_and_figure(bag_run, tmp_path):
    _, run_dir = bag_run
    report_main(["--frontier", str(run_dir), "--repeats", "2", "--out", str(tmp_path)])
    table = pd.read_csv(tmp_path / "frontier.csv")
    assert list(table["method"]) == [run_dir.name, "handcrafted"]
    model = table.iloc[0]
    assert model["onnx_ms"] > 0 and model["handcrafted_ms"] > 0 and model["parameters"] > 0
    assert model["speed_bar"] == (model["onnx_ms"] <= 0.25 * model["handcrafted_ms"])
    assert np.isfinite(model["id/var_oracle_mae"]) and np.isfinite(table.iloc[1]["id/fz_skill"])
    assert (tmp_path / "frontier.png").stat().st_size > 5_000
    assert "handcrafted" in (tmp_path / "frontier.md").read_text()
    alphas = frontier.per_alpha(run_dir, "id")
    np.testing.assert_allclose(alphas["alpha"], np.arange(1, 10) / 10)
    assert np.isfinite(alphas["VaR error model"]).all()
    assert np.isfinite(alphas["CVaR error handcrafted"]).all()
    assert alphas["VaR error model"].mean() == pytest.approx(model["id/var_oracle_mae"])
    assert f"{run_dir.name}, id:" in (tmp_path / "per_alpha.md").read_text()
    quick = tmp_path / "quick"  # no timing: the same accuracy, no latency columns
    frontier.write_frontier([run_dir], quick, None)
    again = pd.read_csv(quick / "frontier.csv")
    assert "onnx_ms" not in again and again.iloc[0]["id/fz_skill"] == model["id/fz_skill"]


def test_mu_floor_is_twice_the_pinball_at_one_half(tmp_path):
    floor = mu_floor
    rows = pd.DataFrame({"method": ["model", "model", "handcrafted"], "split": ["id"] * 3,
                         "alpha": [0.5, 0.9, 0.5], "var_r2_num": [3.0, 9.0, 0.0],
                         "n_known": [100.0, 100.0, 100.0]})  # fmt: skip
    rows.to_parquet(tmp_path / "metrics.parquet")
    assert floor.mu_error(tmp_path) == {"id": 0.06}
