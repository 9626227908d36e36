"""``riskcvar-report DIR``: every run below a run or sweep directory collected into one table,
the paper's figures, the judge's tables and the planning section (``riskcvar.report.runs``).

    riskcvar-report logs/sweeps/ood                  # -> logs/sweeps/ood/report
    riskcvar-report --frontier logs/abl/*            # accuracy against 400 x 400 latency
    riskcvar-report --frontier logs/abl/* --accuracy-only
    riskcvar-report --docs logs/results/report compare=logs/sweeps/compare/report

``--docs`` fills the results blocks of README.md and docs/*.md (``riskcvar.report.docs``) with
the tables reports wrote (``REPORT/tables/NAME.md``; ``PREFIX=REPORT`` names them
``PREFIX-NAME``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from riskcvar.cli import check_output_dir, run_command
from riskcvar.report.docs import collect_tables, render
from riskcvar.report.frontier import write_frontier
from riskcvar.report.runs import report


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="riskcvar-report",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("dirs", nargs="+", type=Path,
                   help="a run or sweep directory (searched recursively); with --frontier, "
                        "run directories")  # fmt: skip
    p.add_argument("--out", type=Path, default=None,
                   help="default: DIR/report; with --frontier outputs/frontier")  # fmt: skip
    p.add_argument("--docs", action="store_true",
                   help="fill the docs' results blocks from these reports' tables")  # fmt: skip
    f = p.add_argument_group("the accuracy-latency frontier (riskcvar.report.frontier)")
    f.add_argument("--frontier", action="store_true",
                   help="one row per run: accuracy on the held-out worlds and the random split, "
                        "and 400 x 400 latency beside the handcrafted costmap's")  # fmt: skip
    f.add_argument("--repeats", type=int, default=20, help="timing rounds (default 20)")
    f.add_argument("--accuracy-only", action="store_true", help="no timing: the tables only")
    f.add_argument("--scans", type=Path, nargs="+",
                   help="KITTI .bin scans to time on (default: the checkout's two)")  # fmt: skip
    return p


def fill_docs(sources: list[str], root: Path = Path(".")) -> None:
    """The results blocks of ``root``'s README.md and docs/*.md filled from the reports."""
    tables: dict[str, str] = {}
    for source in sources:
        prefix, _, where = source.rpartition("=")
        if not Path(where).is_dir():
            print(f"  no report at {where} (yet): its blocks stay as they are")
            continue
        for name, table in collect_tables([Path(where)]).items():
            tables[f"{prefix}-{name}" if prefix else name] = table
    pages = [root / "README.md", *sorted((root / "docs").glob("*.md"))]
    filled, left = render([p for p in pages if p.is_file()], tables)
    print(f"{len(filled)} results block(s) filled from {len(tables)} table(s)")
    for block in left:
        print(f"  no table yet for {block}")


def main(argv: list[str] | None = None) -> int:
    p = parser()
    args = p.parse_args(argv)
    if args.frontier:
        out = args.out or Path("outputs/frontier")

        def work() -> object:
            check_output_dir(out, args.dirs, what="frontier")
            repeats = None if args.accuracy_only else args.repeats
            return write_frontier(args.dirs, out, repeats, args.scans)

        return run_command(p.prog, work, args.dirs)
    if args.docs:
        return run_command(p.prog, lambda: fill_docs([str(d) for d in args.dirs]), args.dirs)
    if len(args.dirs) != 1:
        p.error("give one run or sweep directory (several only with --frontier)")
    return run_command(p.prog, lambda: report(args.dirs[0], args.out), args.dirs)


if __name__ == "__main__":
    sys.exit(main())
