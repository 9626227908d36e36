"""``riskcvar-fallback SWEEP -o rule.json``: fit the fallback rule that ``riskcvar-costmap
--fallback`` applies, on every finished leave-one-environment-out run of a sweep (``make
sweep``'s ``logs/sweeps/ood``): how far to lean on the handcrafted map as a scan's
unfamiliar-terrain score rises, and the Hedge rate of the online blend
(``riskcvar.studies.fallback_blend``, whose study reports the rule held out). ``make ship``
ships one beside the default model, which ``riskcvar-costmap`` applies unless told otherwise
(``riskcvar.deploy.deployed_rule.default_rule``)."""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from riskcvar.cli import check_output, configure_logging, run_command
from riskcvar.fallback import OBJECTIVES
from riskcvar.studies.fallback_blend import fit_deployed_rule

log = logging.getLogger("riskcvar.deploy")


def add_objective(p: argparse.ArgumentParser) -> None:
    """``--objective``: what a rule is fitted to minimise (``riskcvar.fallback.OBJECTIVES``)."""
    p.add_argument("--objective", choices=OBJECTIVES, default=OBJECTIVES[0],
                   help="what the rule is fitted to minimise: the joint (VaR, CVaR) score "
                   "(default) or the oracle CVaR error")  # fmt: skip


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="riskcvar-fallback", description=__doc__)
    p.add_argument("sweep", type=Path, help="a leave-one-environment-out sweep directory")
    p.add_argument("-o", "--out", type=Path, required=True, help="the rule .json")
    p.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    add_objective(p)
    p.add_argument("-q", "--quiet", action="store_true")
    return p


def main(argv: list[str] | None = None) -> int:
    p = parser()
    args = p.parse_args(argv)
    configure_logging(args.quiet, p.prog)

    def work() -> None:
        out = check_output(args.out, ".json", [args.sweep])
        rule = fit_deployed_rule(args.sweep, out, args.threads, args.objective)
        log.info("wrote %s (%s)", out, rule.source)

    return run_command(p.prog, work, [args.sweep])


if __name__ == "__main__":
    sys.exit(main())
