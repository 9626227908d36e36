"""``riskcvar-import-bag BAG ROOT``: a ROS bag's scan windows as a riskcvar dataset
(``riskcvar.data.bag_import``), then ``riskcvar-train data=bag data.root=ROOT``."""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

from riskcvar.cli import check_output_dir, configure_logging, run_command
from riskcvar.commands.bag_options import add_arguments as add_bag_arguments
from riskcvar.commands.bag_options import config_from_args as bag_config
from riskcvar.cost import CostConfig
from riskcvar.data.bag_import import BagImportConfig, import_bag
from riskcvar.mapping import MappingConfig
from riskcvar.models.metadata import load_section


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="riskcvar-import-bag", description="Import a ROS bag as riskcvar dataset samples."
    )
    p.add_argument("bag", type=Path, help="a .bag file or a ROS2 bag directory")
    p.add_argument("root", type=Path, help="the dataset directory to write (data/<name>)")
    p.add_argument(
        "--config",
        type=Path,
        help="a BagImportConfig YAML (conf/deploy/import_bag.yaml); the options below override it",
    )
    p.add_argument(
        "--mapping",
        type=Path,
        help="mapping config: conf/mapping/*.yaml, a "
        "dataset.yaml or a .ckpt (map as its training data; default "
        "conf/mapping/default.yaml)",
    )
    p.add_argument(
        "--cost",
        type=Path,
        help="cost config: conf/cost/*.yaml or a dataset.yaml (default conf/cost/spot.yaml)",
    )
    add_bag_arguments(p)
    p.add_argument("--period", type=float, help="seconds between samples (default 2)")
    p.add_argument("--label-draws", type=int, help="K (default 1: the paper's label, mu)")
    p.add_argument("--environment", help="the samples' environment name (default 'bag')")
    p.add_argument("--seed", type=int)
    p.add_argument(
        "--overwrite", action="store_true", help="replace a dataset made with other settings"
    )
    p.add_argument("-q", "--quiet", action="store_true")
    return p


def config_from_args(args: argparse.Namespace) -> BagImportConfig:
    """The import config: ``--config`` (or the defaults) with the options given on top."""
    cfg = load_section(BagImportConfig, args.config, "import") if args.config else None
    cfg = cfg or BagImportConfig()
    top = {
        k: v
        for k, v in (
            ("period_s", args.period),
            ("label_draws", args.label_draws),
            ("environment", args.environment),
            ("seed", args.seed),
        )
        if v is not None
    }
    return replace(cfg, bag=bag_config(args, cfg.bag), **top)


def main(argv: list[str] | None = None) -> int:
    p = parser()
    args = p.parse_args(argv)
    configure_logging(args.quiet, p.prog)

    def work() -> None:
        check_output_dir(args.root, [args.bag], what="dataset")
        cfg = config_from_args(args)
        mapping = load_section(MappingConfig, args.mapping, "mapping") if args.mapping else None
        cost = load_section(CostConfig, args.cost, "cost") if args.cost else None
        manifest = import_bag(
            args.bag,
            args.root,
            cfg,
            mapping,
            cost,
            overwrite=args.overwrite,
            progress=not args.quiet,
        )
        if not args.quiet:
            print(
                f"{len(manifest)} samples in {args.root}: known {manifest['known'].mean():.0%}, "
                f"mean cost {manifest['mu_mean'].mean():.3f}, label spread share "
                f"{manifest['label_spread'].mean():.3f}"
            )

    return run_command(p.prog, work, [args.bag, args.config, args.mapping, args.cost])


if __name__ == "__main__":
    sys.exit(main())
