"""``riskcvar-study STUDY SWEEP [--out OUT]``: one of ``make sweep``'s studies over the finished
leave-one-environment-out runs of a sweep directory (``riskcvar.studies``):

    riskcvar-study calibration logs/sweeps/ood   # alpha recalibrated on a new place's first samples
    riskcvar-study unfamiliar logs/sweeps/ood    # the unfamiliar-terrain score's AUROC
    riskcvar-study fallback logs/sweeps/ood      # the blend of learned and handcrafted maps

Each writes ``summary.md`` and its tables and figures to OUT (default ``outputs/<study>``);
``riskcvar-report`` adds the summaries it finds under ``REPORT/<study>`` to its own.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from riskcvar.calibrate import ACI_STEP, REFINEMENTS
from riskcvar.cli import run_command
from riskcvar.commands.fallback import add_objective
from riskcvar.studies import fallback_blend, heldout_calibration, unfamiliar_auroc


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="riskcvar-study", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    studies = p.add_subparsers(dest="study", required=True)
    cal = studies.add_parser("calibration", help=heldout_calibration.__doc__.split("\n")[0])
    cal.add_argument("--n", type=int, nargs="+", default=list(heldout_calibration.N_CALIBRATION),
                     help="calibration set sizes (default 5 10 20)")  # fmt: skip
    cal.add_argument("--refinements", type=int, default=REFINEMENTS,
                     help="rounds of refitting the calibrated model")  # fmt: skip
    cal.add_argument("--gamma", type=float, default=ACI_STEP, help="ACI step size")
    cal.add_argument("--reuse", action="store_true",
                     help="reuse an environment's results already under --out")  # fmt: skip
    cal.add_argument(
        "--in-sample-at",
        type=int,
        default=heldout_calibration.N_BAR,
        help="the n whose test samples also get a map fitted on themselves",
    )
    cal.add_argument(
        "--atom-snap",
        type=float,
        default=None,
        help="test the runs with this model.atom_snap instead of their own",
    )
    studies.add_parser("unfamiliar", help=unfamiliar_auroc.__doc__.split("\n")[0])
    fb = studies.add_parser("fallback", help=fallback_blend.__doc__.split("\n")[0])
    fb.add_argument("--per-cell", action="store_true",
                    help="score each grid cell (a density of the bottleneck cells, fitted here) "
                    "instead of each sample (the checkpoint's density)")  # fmt: skip
    fb.add_argument("--hedge-draws", type=int, default=None, metavar="K",
                    help="Hedge learns from the first K label draws of each passed sample "
                    "(default all; judged on all)")  # fmt: skip
    add_objective(fb)
    for sub in studies.choices.values():
        sub.add_argument("sweep", type=Path, help="a leave-one-environment-out sweep directory")
        sub.add_argument("--out", type=Path, help="default outputs/<study>")
        sub.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    return p


def run(args: argparse.Namespace) -> str:
    out = args.out or Path("outputs") / args.study
    if args.study == "calibration":
        return heldout_calibration.study(
            args.sweep, out, tuple(args.n), args.refinements, args.gamma, args.reuse,
            args.in_sample_at, args.threads, args.atom_snap,
        )  # fmt: skip
    if args.study == "unfamiliar":
        return unfamiliar_auroc.study(args.sweep, out, args.threads)
    return fallback_blend.study(
        args.sweep, out, args.per_cell, args.hedge_draws, args.threads, args.objective
    )


def main(argv: list[str] | None = None) -> int:
    p = parser()
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format=f"{p.prog}: %(message)s")
    return run_command(p.prog, lambda: print(run(args)), [args.sweep])


if __name__ == "__main__":
    sys.exit(main())
