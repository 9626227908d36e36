"""``riskcvar-plan DIR``: plan on every method's costmap of every trained run below DIR and
judge the paths by the truth (``riskcvar.plan.run``), then the planning report
(``riskcvar.report.planning``) in ``DIR/report``. Every option is a field of
``riskcvar.plan.PlanConfig``, where the defaults live."""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
from pathlib import Path

import pandas as pd
import torch
from tqdm import tqdm

from riskcvar.cli import run_command
from riskcvar.plan.config import PlanConfig
from riskcvar.plan.run import CHECKPOINT, PLANNING, plan_run, run_dirs
from riskcvar.plan.run import __doc__ as run_doc
from riskcvar.report.planning import planning_section


def _unknown(text: str) -> float:
    """A fixed cost, or NaN for 'forbidden' (None would read as "not given")."""
    return math.nan if text.lower() in ("forbidden", "none") else float(text)


def _floats(text: str) -> tuple[float, ...]:
    return tuple(float(v) for v in text.split(",") if v.strip())


#: Command-line help of PlanConfig's fields (their defaults come from PlanConfig itself).
OPTION_HELP = {
    "lethal": "costs at or above it are forbidden; a path entering truth at or above it fails",
    "eps": "per-metre cost of free ground: a cell costs eps + cost",
    "unknown": "unknown cells: 'forbidden' or a fixed cost in [0, lethal)",
    "footprint_radius": "m: dilate every costmap and the truth's lethal cells by this disk",
    "start_clearance": "m: unknown cells this close to the robot count as free ground",
    "ahead_goals": "goals along the recorded traverse ahead",
    "min_goal_distance": "m: goals at least this far from the robot",
    "lateral_offsets": "m, comma-separated: goals beside each ahead (--lateral-offsets=-2,2)",
    "snap_radius": "m: a lateral goal snaps to the nearest allowed cell within it",
    "risk_alpha": "level of the realised risk (CVaR over the K label draws)",
    "alphas": "constant alphas to plan at, comma-separated",
    "radial": "also plan at the paper's radial alpha pattern",
}


def add_config_options(p: argparse.ArgumentParser) -> None:
    """One option per PlanConfig field (``--min-goal-distance``, ...), default PlanConfig's."""
    for f in dataclasses.fields(PlanConfig):
        default = getattr(PlanConfig(), f.name)
        flag = "--" + f.name.replace("_", "-")
        text = f"{OPTION_HELP[f.name]} (default {default})"
        if isinstance(default, bool):
            p.add_argument(flag, dest=f.name, action=argparse.BooleanOptionalAction,
                           default=None, help=text)  # fmt: skip
            continue
        kind = (_unknown if f.name == "unknown" else _floats if isinstance(default, tuple)
                else type(default))  # fmt: skip
        p.add_argument(flag, dest=f.name, type=kind, default=None, help=text)


def parse_config(args: argparse.Namespace) -> PlanConfig:
    """The PlanConfig of the options given (None: PlanConfig's default)."""
    given = {f.name: getattr(args, f.name) for f in dataclasses.fields(PlanConfig)}
    given = {k: v for k, v in given.items() if v is not None}
    if "unknown" in given and math.isnan(given["unknown"]):
        given["unknown"] = None
    return PlanConfig(**given)


def plan_all(args: argparse.Namespace) -> pd.DataFrame:
    """Plan on every run below ``args.dir``, then write the planning report."""
    cfg = parse_config(args)
    torch.set_num_threads(args.threads)
    runs = run_dirs(args.dir)
    if not runs:
        raise FileNotFoundError(
            f"no run with metrics.parquet and {CHECKPOINT} below {args.dir}: train one first "
            "(riskcvar-train)"
        )
    frames = []
    for run_dir in tqdm(runs, desc="runs", disable=args.no_progress or len(runs) == 1):
        frames.append(plan_run(run_dir, cfg, args.data_root, progress=not args.no_progress))
        print(f"{run_dir}: {len(frames[-1])} plans -> {run_dir / PLANNING}")
    out = args.out or args.dir / "report"
    written, table = planning_section(args.dir, out)
    print(table.to_markdown(index=False, floatfmt=".3f"))
    for path in written:
        print(f"  {path}")
    return pd.concat(frames, ignore_index=True)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="riskcvar-plan", description=run_doc,
                                formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    p.add_argument("dir", type=Path, help="a run or sweep directory (searched recursively)")
    p.add_argument("--out", type=Path, default=None, help="report directory (default DIR/report)")
    p.add_argument(
        "--data-root",
        type=Path,
        default=None,
        help="the runs' dataset (default: data.root of each run's Hydra config)",
    )
    add_config_options(p)
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads (default 1)")
    p.add_argument("--no-progress", action="store_true")
    args = p.parse_args(argv)
    return run_command(p.prog, lambda: plan_all(args), [args.dir])


if __name__ == "__main__":
    sys.exit(main())
