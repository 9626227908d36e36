"""Planning on costmaps (riskcvar.plan): the planner on hand-made maps with a wall and a gap,
the scoring against a known truth, the goals from a traverse, and a tiny run end to end."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from riskcvar.commands.plan import main as plan_main
from riskcvar.commands.report import main as report_main
from riskcvar.conf_schemas import compose_config
from riskcvar.data.generate import generate
from riskcvar.data.store import DatasetError
from riskcvar.grid import GridSpec
from riskcvar.job import run
from riskcvar.plan import PlanConfig, lethal_zone, path_length, plan, plan_costs, score_path
from riskcvar.plan.goals import select_goals
from riskcvar.plan.planner import dilate
from riskcvar.plan.run import plan_run, plan_sample
from riskcvar.report.planning import planning_section
from tests.helpers.tiny_models import TINY_MODEL

RES = 0.25
START, GOAL = (5, 3), (5, 26)


def wall(gap_rows: tuple[int, ...] = (20, 21), size: int = 30) -> np.ndarray:
    """A free map with a lethal wall down column 15, open at ``gap_rows``."""
    cost = np.zeros((size, size))
    cost[:, 15] = 1.0
    cost[list(gap_rows), 15] = 0.0
    return cost


def test_planner_goes_through_the_gap_and_never_through_forbidden_cells():
    cost = wall()
    cost[8:12, 18:22] = 0.995  # above the lethal threshold, below 1: forbidden too
    known = np.ones_like(cost, bool)
    (path,) = plan(plan_costs(cost, known, PlanConfig(), RES), START, [GOAL])
    assert tuple(path[0]) == START and tuple(path[-1]) == GOAL
    assert (cost[path[:, 0], path[:, 1]] < PlanConfig().lethal).all()
    crossing = path[path[:, 1] == 15]
    assert len(crossing) and set(crossing[:, 0]) <= {20, 21}
    # a detour of ~2 x 15 rows, and more than the straight line
    assert path_length(path, RES) > (GOAL[1] - START[1]) * RES + 1.0


def test_a_closed_gap_leaves_the_goal_unreachable():
    known = np.ones((30, 30), bool)
    assert plan(plan_costs(wall(gap_rows=()), known, PlanConfig(), RES), START, [GOAL]) == [None]
    # an unknown gap: forbidden by default, passable at a fixed cost
    known[20:22, 15] = False
    assert plan(plan_costs(wall(), known, PlanConfig(), RES), START, [GOAL]) == [None]
    (path,) = plan(plan_costs(wall(), known, PlanConfig(unknown=0.5), RES), START, [GOAL])
    assert path is not None and not known[path[:, 0], path[:, 1]].all()


def test_cell_costs_and_the_footprint():
    cfg = PlanConfig(eps=0.2)
    cost = np.array([[0.0, 0.5, 0.99, np.nan]])
    got = plan_costs(cost, np.array([[True, True, True, False]]), cfg, RES)
    np.testing.assert_allclose(got, [[0.2, 0.7, np.inf, np.inf]])
    # a robot of one cell's radius: a one-cell gap closes, a three-cell gap stays open
    wide = PlanConfig(footprint_radius=RES)
    known = np.ones((30, 30), bool)
    assert plan(plan_costs(wall((20,)), known, wide, RES), START, [GOAL]) == [None]
    (path,) = plan(plan_costs(wall((19, 20, 21)), known, wide, RES), START, [GOAL])
    assert set(path[path[:, 1] == 15, 0]) == {20}
    # dilation spreads known costs only; unknown cells stay unknown
    d = dilate(np.array([[0.0, 0.8, np.nan, 0.1]]), 1.0)
    np.testing.assert_allclose(d, [[0.8, 0.8, np.nan, 0.1]])


def test_lengths_and_a_forbidden_start():
    assert path_length(np.array([[0, 0], [0, 1], [1, 2]]), 0.5) == pytest.approx(0.5 + 0.5 * 2**0.5)
    costs = plan_costs(np.zeros((5, 5)), np.ones((5, 5), bool), PlanConfig(), RES)
    costs[2, 2] = np.inf  # the robot stands on a cell its map forbids: it may still leave it
    (path,) = plan(costs, (2, 2), [(2, 4)])
    assert path.tolist() == [[2, 2], [2, 3], [2, 4]]


def test_scoring_counts_a_known_truth_crossing():
    cfg = PlanConfig(risk_alpha=0.5)
    truth = np.zeros((10, 10))
    truth[4, 5] = 1.0  # lethal
    truth[4, 0] = 1.0  # the robot's own cell: it stands there already
    path = np.array([[4, c] for c in range(9)])
    zone = lethal_zone(truth, cfg, RES)
    draws = np.stack([np.full((10, 10), v) for v in (0.0, 0.2, 0.4, 0.8)])
    draws[3, 4, 2] = np.nan  # a cell this draw did not see
    s = score_path(path, zone, truth, draws, cfg, RES)
    assert s["failure"] == 1.0 and s["crossings"] == 1.0
    assert s["length"] == pytest.approx(8 * RES)
    assert s["truth_max"] == 1.0
    # truth integral: half a step of cost 1 each side of cells 0 and 5
    assert s["truth_sum"] == pytest.approx(0.5 * RES + 2 * 0.5 * RES)
    # realised risk: CVaR_0.5 of the draws' path max (0, 0.2, 0.4, 0.8) is the upper half's mean
    assert s["risk_max"] == pytest.approx(0.6)
    # the sums: 8 steps of the draw's constant, less the unseen cell's two half-steps
    assert s["risk_sum"] == pytest.approx(np.mean([0.4 * 8 * RES, 0.8 * 7 * RES]))
    # a path beside the lethal cell passes, unless the robot is a cell wide
    beside = np.array([[5, c] for c in range(9)])
    assert score_path(beside, zone, truth, draws, cfg, RES)["failure"] == 0.0
    wide = PlanConfig(footprint_radius=RES)
    assert (
        score_path(beside, lethal_zone(truth, wide, RES), truth, draws, wide, RES)["failure"] == 1.0
    )


def test_goals_along_the_traverse_and_beside_it():
    grid = GridSpec(40, 0.5)  # 20 m; robot at the centre, cell (20, 20)
    eligible = np.ones(grid.shape, bool)
    ahead = np.array([[x, 0.05] for x in (0.5, 1.1, 3.1, 5.1, 7.1, 9.1, 12.1, 4.1)])
    goals = select_goals(ahead, eligible, grid, PlanConfig())
    assert [g.kind for g in goals] == ["ahead"] * 3 + ["lateral"] * 6
    # the traverse leaves the grid at 12.1 m: the last goal before it is at 9.1 m, none after
    assert [g.distance for g in goals[:3]] == pytest.approx([3.1, 7.1, 9.1], abs=0.01)
    assert [g.cell for g in goals[:3]] == [(20, 26), (20, 34), (20, 38)]
    # 2 m either side of each, across the traverse (it runs along +x)
    assert {g.cell for g in goals[3:]} == {(r, c) for r in (16, 24) for c in (26, 34, 38)}
    # an ineligible spot snaps to the nearest eligible cell within snap_radius, or is dropped
    eligible[24, 38] = False
    eligible[14:19, 36:40] = False
    goals = select_goals(ahead, eligible, grid, PlanConfig())
    assert [g.cell for g in goals if g.kind == "lateral" and g.col >= 36] == [(23, 38)]
    assert select_goals(ahead[:2], eligible, grid, PlanConfig()) == []  # all too close


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory) -> tuple[Path, Path]:
    """data=tiny with four LM and two SA samples, one epoch of a tiny U-Net, SA held out (so
    both SA samples, the first of them with a traverse ahead, are tested): (run, data root).
    Composed without ``@hydra.main``, the run has no ``.hydra/config.yaml`` naming its data."""
    root = tmp_path_factory.mktemp("data") / "tiny"
    out = tmp_path_factory.mktemp("run")
    common = ["data=tiny", f"data.root={root}", "data.samples_per_world=4",
              "data.environments={SA: 2, LM: 4, LC: 0, SO: 0, TA: 0, TB: 0}"]  # fmt: skip
    generate(compose_config("generate", common).data, progress=False)
    cfg = compose_config("train", [
        *common, "data.holdout=SA", f"paths.output_dir={out}", "run_name=plan",
        "trainer.max_epochs=1", "trainer.enable_progress_bar=false",
        "~callbacks.progress_bar", "logger=none", *TINY_MODEL,
    ])  # fmt: skip
    run(cfg)
    return out, root


def test_plan_run_end_to_end(tiny_run, tmp_path):
    tiny_run, root = tiny_run
    # data=tiny has no depth cameras: the VLP-16 sees no ground within ~2 m of the robot
    cfg = PlanConfig(min_goal_distance=1.0, lateral_offsets=(-1.0, 1.0), start_clearance=2.5)
    with pytest.raises(FileNotFoundError, match="--data-root"):
        plan_run(tiny_run, cfg, progress=False)
    rows = plan_run(tiny_run, cfg, data_root=root, progress=False)
    assert (tiny_run / "planning.parquet").is_file()
    assert len(rows) and set(rows["split"]) <= {"id", "ood"}
    oracle = rows[rows["method"] == "oracle"]
    assert oracle["reached"].all() and (oracle["failure"] == 0).all()
    np.testing.assert_allclose(oracle["rel_length"], 1.0)
    keys = rows[rows["method"] != "oracle"].groupby(["method", "pattern", "alpha"], dropna=False)
    assert len(keys) == 2 * (len(cfg.alphas) + 1)  # model and handcrafted, 3 alphas + radial
    for _, r in rows[rows["reached"]].iterrows():  # every path runs start -> its goal
        assert (r["path_rows"][-1], r["path_cols"][-1]) == (r["goal_row"], r["goal_col"])
    written, table = planning_section(tiny_run, tmp_path / "report")
    for path in written:
        assert path.stat().st_size > 500, path
    assert {"oracle", "handcrafted", "CVaR model (mean fit)"} <= set(table["method"])
    assert "Planned with one PlanConfig" in (tmp_path / "report" / "planning.md").read_text()
    # riskcvar.report.runs draws the planning section beside the paper's figures
    report_main([str(tiny_run), "--out", str(tmp_path / "full")])
    assert (tmp_path / "full" / "planning_tradeoff.png").stat().st_size > 500
    assert set(table.loc[table["method"] == "handcrafted", "alpha"]) == {"0.1", "0.5", "0.9",
                                                                         "radial"}  # fmt: skip
    # the command line gives the same plans
    assert plan_main([str(tiny_run), "--out", str(tmp_path / "cli"), "--no-progress",
                      "--data-root", str(root), "--min-goal-distance", "1",
                      "--lateral-offsets=-1,1", "--start-clearance", "2.5"]) == 0  # fmt: skip
    again = pd.read_parquet(tiny_run / "planning.parquet")
    pd.testing.assert_frame_equal(again.drop(columns=["path_rows", "path_cols"]),
                                  rows.drop(columns=["path_rows", "path_cols"]))  # fmt: skip


def test_planning_needs_the_truth(tmp_path):
    grid = GridSpec(8, 0.25)
    arrays = {"truth": np.full(grid.shape, np.nan), "known": np.ones(grid.shape, bool),
              "labels": np.zeros((2, *grid.shape))}  # fmt: skip
    with pytest.raises(DatasetError, match="no truth"):
        plan_sample(arrays, np.zeros((0, 2)), grid, PlanConfig(), iter(()))
    with pytest.raises(ValueError, match="eps"):
        PlanConfig(eps=0.0)
    with pytest.raises(SystemExit) as exit_:  # one line naming the directory, exit 2
        plan_main([str(tmp_path / "no-runs")])
    assert exit_.value.code == 2
