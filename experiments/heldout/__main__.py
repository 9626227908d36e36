"""``python -m experiments.heldout STEP ...``: one step of the held-out study (see the package's
docstring for the order), or ``all`` of them."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .common import WORK

# step -> (needs the sweep folder, what it does)
STEPS = {
    "cache": (True, "cache every run's samples: model / handcrafted maps, labels, inputs"),
    "check-cache": (True, "check the cached maps against the job's metrics (ood split)"),
    "cells": (False, "per cell and alpha: score difference, maps, oracle -> cells.parquet"),
    "features": (False, "cell inputs, unfamiliar scores -> features_by_env.npz, relative.parquet"),
    "diag": (True, "why the correction hurts where it does -> diagnostic_tables.md"),
    "grid": (False, "scores of the shrunk maps per sample and lambda -> grid.pkl"),
    "levers": (True, "judge the label-free levers -> lever_tables/, levers*.parquet"),
    "table": (False, "the levers' table and bars -> levers.md"),
    "robust": (True, "the never-worse margin over bootstrap seeds -> robust.md"),
    "id-check": (True, "the unfamiliar-score blend on the ID test splits -> id_check.md"),
}
ORDER = ("cache", "cells", "features", "diag", "grid", "levers", "table", "robust", "id-check")


def run_step(
    step: str, sweep: Path | None, work: Path, only: str | None = None, deploy: bool = False
) -> None:
    if step == "cache":
        from .cache import build

        build(sweep, work)
    elif step == "check-cache":
        from .check_cache import check

        check(sweep, work)
    elif step == "cells":
        from .cells import build

        build(work)
    elif step == "features":
        from .features import build

        build(work)
    elif step == "diag":
        from .diag import build

        build(sweep, work)
    elif step == "grid":
        from .grid import build

        build(work)
    elif step == "levers":
        from .levers import Levers

        study = Levers(sweep, work)
        if deploy:
            study.deploy_rules()
        else:
            study.run(only)
    elif step == "table":
        from .levers_table import build

        build(work)
    elif step == "robust":
        from .robust import build

        build(sweep, work)
    elif step == "id-check":
        from .id_check import build

        build(sweep, work)
    else:
        raise ValueError(step)


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m experiments.heldout",
        description=__doc__.split("\n\n")[0].replace("``", ""),
    )
    sub = p.add_subparsers(dest="step", required=True, metavar="STEP")
    for step, (needs_sweep, what) in {
        **STEPS,
        "all": (True, "every step but check-cache, in order: " + ", ".join(ORDER)),
    }.items():
        s = sub.add_parser(step, help=what, description=what)
        if needs_sweep:
            s.add_argument("sweep", type=Path, help="the sweep's folder, e.g. logs/sweeps/ood")
        s.add_argument(
            "work", type=Path, nargs="?", default=WORK, help=f"work folder (default {WORK})"
        )
        if step == "levers":
            s.add_argument(
                "--only",
                help="only the levers whose name starts with (ONLY, e.g. b1 (writes "
                "levers_ONLY.parquet and levers_chosen_ONLY.parquet)",
            )
            s.add_argument(
                "--deploy",
                action="store_true",
                help="instead: the rules fitted on all six runs -> deploy_rule_{fz,cvar}.json",
            )
    return p


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    sweep = getattr(args, "sweep", None)
    if args.step == "all":
        for step in ORDER:
            print(f"== {step}", flush=True)
            run_step(step, sweep, args.work)
        return 0
    only = getattr(args, "only", None)
    if only:
        only = "(" + only.lstrip("(")
    run_step(args.step, sweep, args.work, only, getattr(args, "deploy", False))
    return 0


if __name__ == "__main__":
    sys.exit(main())
